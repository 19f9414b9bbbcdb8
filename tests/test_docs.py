"""The docs name every flag of the command line, where a user of that command would look: each
flag of `autorl` (every sub-command) and of `autorl-worker` appears in a section of README.md or
docs/*.md that names its command, unless it is listed below with the reason it is not."""

from __future__ import annotations

import argparse
import re
from collections.abc import Iterator

from autorl.cli.main import build_parser
from autorl.worker.cli import build_parser as worker_parser
from helpers import ROOT

# (command, flag) pairs left out of the docs on purpose, each with its reason; "*" is any command.
UNDOCUMENTED = {
    ("*", "-h"): "argparse's own help",
    ("*", "--help"): "argparse's own help",
}


def commands() -> Iterator[tuple[str, list[str]]]:
    """Each command ("autorl study create", "autorl-worker") with its flags."""

    def walk(parser: argparse.ArgumentParser, name: str) -> Iterator[tuple[str, list[str]]]:
        yield name, [flag for action in parser._actions for flag in action.option_strings]
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub, subparser in action.choices.items():
                    yield from walk(subparser, f"{name} {sub}")

    yield from walk(build_parser(), "autorl")
    yield from walk(worker_parser(), "autorl-worker")


def sections() -> list[str]:
    """Every section (heading to heading) of README.md and docs/*.md."""
    out = []
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        out += re.split(r"^#{1,6} ", path.read_text(), flags=re.M)
    return out


def names(text: str, command: str) -> bool:
    return re.search(rf"{re.escape(command)}(?![\w-])", text) is not None


def mentions(text: str, flag: str) -> bool:
    return re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", text) is not None


def test_every_flag_is_documented_where_its_command_is() -> None:
    docs = sections()
    missing = []
    for command, flags in commands():
        about = [s for s in docs if names(s, command)]
        for flag in flags:
            if (command, flag) in UNDOCUMENTED or ("*", flag) in UNDOCUMENTED:
                continue
            if not any(mentions(s, flag) for s in about):
                missing.append(f"{command} {flag}")
    assert missing == [], (
        "document these flags in a section of README.md or docs/ that names their command "
        f"(or list them in UNDOCUMENTED with a reason): {missing}"
    )


def test_the_check_sees_a_missing_flag() -> None:
    docs = sections()
    about = [s for s in docs if names(s, "autorl-worker")]
    assert about and not any(mentions(s, "--no-such-flag") for s in about)
    assert mentions("`autorl run --retrain-seeds K`", "--retrain-seeds")
    assert not mentions("--retrain-seeds-x", "--retrain-seeds")
