"""How numbers and durations read in tables and logs, the same in the CLI, the experiment
runner's progress and reports, and the worker's logs. Plain Python: importable without torch."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

MISSING = "-"  # a value that is not there (no best trial yet, no ETA yet)
UNKNOWN = "?"  # a value that cannot be known (a rate of zero: no end in sight)


def _escape(char: str) -> str:
    code = ord(char)
    if code < 0x100:
        return f"\\x{code:02x}"
    return f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}"


def text(value: Any) -> str:
    """`value` as str, each character that is not printable written as its escape (`\\x1b`,
    `\\u202e`, `\\n`'s `\\x0a`): control characters (ESC starts colour, cursor and OSC 8
    hyperlink sequences), Unicode format characters (bidirectional overrides, zero-width ones:
    text that reads other than it is), line breaks and tabs. What a server sent can then never
    drive the terminal, hide what it says, or leave its line or column. For names, values and
    messages shown to a person (str.isprintable decides, as for repr)."""
    s = str(value)
    if s.isprintable():
        return s
    return "".join(c if c.isprintable() else _escape(c) for c in s)


def count(n: int, noun: str) -> str:
    """`n` and the noun, plural unless n is 1: "1 fresh seed", "3 fresh seeds"."""
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def number(value: Any, digits: int = 4) -> str:
    """A float to `digits` significant digits; None or a non-finite float as "-" (nothing to
    show); anything else (an int, a categorical value) as str() has it."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return MISSING
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def duration(seconds: float | None) -> str:
    """Seconds as "42s", "3m05s" or "2h07m"; None as "-", a non-finite one as "?"."""
    if seconds is None:
        return MISSING
    if not math.isfinite(seconds):
        return UNKNOWN
    whole = max(round(seconds), 0)
    if whole < 60:
        return f"{whole}s"
    if whole < 3600:
        return f"{whole // 60}m{whole % 60:02d}s"
    return f"{whole // 3600}h{whole % 3600 // 60:02d}m"


def metrics(values: Mapping[str, float], keys: Iterable[str] | None = None) -> str:
    """`k=v` pairs of `values` ("fitness=12.3 steps=1000"), those of `keys` only if given (in
    that order, skipping the missing ones)."""
    names = list(values) if keys is None else [k for k in keys if k in values]
    return " ".join(f"{k}={number(values[k])}" for k in names)
