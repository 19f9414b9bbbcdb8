"""Search spaces and their encoding into the unit cube.

Pure: no HTTP, no SQL. The server validates study definitions into these types, and the designers
work on the unit-cube encoding (log parameters in log space, categoricals one-hot).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

Scale = Literal["linear", "log"]
Goal = Literal["maximize", "minimize"]
Value = float | int | str | bool


class SpaceError(ValueError):
    """A parameter assignment or a definition that does not fit the space."""


@dataclass(frozen=True)
class FloatParam:
    name: str
    min: float
    max: float
    scale: Scale = "linear"


@dataclass(frozen=True)
class IntParam:
    name: str
    min: int
    max: int
    scale: Scale = "linear"


@dataclass(frozen=True)
class CategoricalParam:
    name: str
    values: tuple[Value, ...]


Parameter = FloatParam | IntParam | CategoricalParam


def _to_unit(p: FloatParam | IntParam, x: float) -> float:
    lo, hi, v = float(p.min), float(p.max), float(x)
    if p.scale == "log":
        lo, hi, v = math.log(lo), math.log(hi), math.log(v)
    return 0.0 if hi == lo else (v - lo) / (hi - lo)


def _from_unit(p: FloatParam | IntParam, u: float) -> float:
    u = min(max(float(u), 0.0), 1.0)
    lo, hi = float(p.min), float(p.max)
    if p.scale == "log":
        return math.exp(math.log(lo) + u * (math.log(hi) - math.log(lo)))
    return lo + u * (hi - lo)


@dataclass(frozen=True)
class SearchSpace:
    """An ordered set of parameters; `dim` is the width of the unit-cube encoding."""

    parameters: tuple[Parameter, ...]

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.parameters]

    @property
    def dim(self) -> int:
        return sum(len(p.values) if isinstance(p, CategoricalParam) else 1 for p in self.parameters)

    def check(self, assignment: Mapping[str, Any]) -> dict[str, Value]:
        """Return the assignment normalized to the space's types, or raise SpaceError."""
        missing = [n for n in self.names if n not in assignment]
        extra = sorted(set(assignment) - set(self.names))
        if missing or extra:
            raise SpaceError(
                f"parameters must be exactly {self.names}; missing {missing}, unknown {extra}"
            )
        out: dict[str, Value] = {}
        for p in self.parameters:
            v = assignment[p.name]
            if isinstance(p, CategoricalParam):
                if v not in p.values:
                    raise SpaceError(f"{p.name}={v!r} is not one of {list(p.values)}")
                out[p.name] = v
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise SpaceError(f"{p.name}={v!r} is not a finite number")
            if isinstance(p, IntParam) and float(v) != int(v):
                raise SpaceError(f"{p.name}={v!r} is not an integer")
            if not p.min <= v <= p.max:
                raise SpaceError(f"{p.name}={v!r} is outside [{p.min}, {p.max}]")
            out[p.name] = int(v) if isinstance(p, IntParam) else float(v)
        return out

    def encode(self, assignment: Mapping[str, Any]) -> np.ndarray:
        """Map one assignment to a point of [0, 1]^dim."""
        row: list[float] = []
        for p in self.parameters:
            if isinstance(p, CategoricalParam):
                row.extend(1.0 if assignment[p.name] == c else 0.0 for c in p.values)
            else:
                row.append(_to_unit(p, assignment[p.name]))
        return np.asarray(row, dtype=float)

    def decode(self, u: Sequence[float] | np.ndarray) -> dict[str, Value]:
        """Map a point of [0, 1]^dim back to an assignment inside the space.

        Integers are rounded in the parameter's own scale; a categorical takes the value of its
        largest one-hot coordinate.
        """
        out: dict[str, Value] = {}
        i = 0
        for p in self.parameters:
            if isinstance(p, CategoricalParam):
                block = np.asarray(u[i : i + len(p.values)], dtype=float)
                out[p.name] = p.values[int(np.argmax(block))]
                i += len(p.values)
                continue
            x = _from_unit(p, u[i])
            i += 1
            if isinstance(p, IntParam):
                out[p.name] = int(min(max(round(x), p.min), p.max))
            else:
                out[p.name] = float(min(max(x, p.min), p.max))
        return out
