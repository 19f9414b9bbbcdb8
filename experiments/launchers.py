"""Where an experiment's workers run: one small interface, one implementation per kind.

A launcher starts N `autorl-worker` processes against a server, keeps them going while the run
watches (`check`, called every poll), and stops what is left at the end or on an interrupt.
`local` (experiments/processes.py, the default) runs them on this machine; `slurm`
(experiments/slurm.py) submits them as one Slurm array job. Each kind adds its own flags to
`autorl run` and `autorl workers launch` and reads them back (`add_arguments`, `from_args`).
"""

from __future__ import annotations

import argparse
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar


@dataclass(frozen=True)
class WorkerSpec:
    """What every kind of launcher is told: the server, how many workers, the run folder (its
    logs/ and outbox/ are the workers'), and the token they need."""

    server_url: str
    count: int
    run_dir: Path
    token: str | None = None
    poll_max_s: float = 5.0
    # Each worker exits after this many trials (`autorl confirm --max-trials`: a chunk of a long
    # run that stops with nothing half trained); None: they run until stopped.
    max_trials: int | None = None


class Launcher(ABC):
    """N workers somewhere. Raises ProcessError (experiments/processes.py) from `start` or
    `check` when the workers cannot be started or keep dying."""

    name: ClassVar[str]
    # The workers run on other machines: the server must listen on an address they reach (and
    # so carry a token).
    remote: ClassVar[bool] = False

    @classmethod  # noqa: B027
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        """This kind's own flags (none by default: overriding it is optional)."""

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Any:
        """This kind's options from the parsed flags (passed to the constructor)."""
        return None

    @abstractmethod
    def __init__(self, spec: WorkerSpec, options: Any = None) -> None: ...

    @abstractmethod
    def start(self) -> None: ...

    @abstractmethod
    def check(self) -> None:
        """Called every poll: replace what died early where asked to."""

    @abstractmethod
    def alive(self) -> list[str]:
        """The worker ids of the workers running now."""

    @abstractmethod
    def stop(self) -> None:
        """Stop what is left (each worker gives its trial back); idempotent."""

    @abstractmethod
    def describe(self) -> str:
        """A few words for the progress view's title: `2 local workers`."""

    @property
    def done(self) -> bool:
        """Every worker has trained its `max_trials` and left (never, without a budget)."""
        return False


def launchers() -> dict[str, type[Launcher]]:
    """Every kind, by the name `--launcher` takes."""
    from .processes import WorkerPool
    from .slurm import SlurmLauncher

    return {kind.name: kind for kind in (WorkerPool, SlurmLauncher)}


def add_launcher_arguments(parser: argparse.ArgumentParser) -> None:
    """`--launcher` and each kind's own flags, in a group of their own."""
    kinds = launchers()
    parser.add_argument(
        "--launcher",
        choices=sorted(kinds),
        default="local",
        help="where the workers run: local processes (default), or a Slurm array job",
    )
    for kind in kinds.values():
        kind.add_arguments(parser)


def launcher_from_args(args: argparse.Namespace) -> tuple[type[Launcher], Any]:
    kind = launchers()[args.launcher]
    return kind, kind.from_args(args)
