"""What this worker can run, as it advertises it on POST /work (`capabilities`).

A study `requires` opaque strings; the server hands its trials only to a worker that advertises
all of them. This worker understands two kinds:

- `package:NAME`: it can import the top-level package NAME (a study's env needs it). Declared
  with `--gym-package` (imported at start), or found for the requirements of the studies it
  is offered: such a package is looked up with importlib's finder, which does not run it (the
  names come from the server, which is not trusted to make the worker run code; the import
  itself happens when a trial of the study is trained);
- `gpu`: torch sees a CUDA GPU and the worker may use it (`--device` not cpu).

Anything else it does not advertise, so a study that requires it waits for another worker.
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
import re
from collections.abc import Callable, Iterable, Sequence

log = logging.getLogger("autorl.worker")

__all__ = ["Capabilities"]

_TOP_LEVEL = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def importable(name: str) -> bool:
    """Whether a top-level package of this name is installed, without running it."""
    if not _TOP_LEVEL.match(name):
        return False
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def has_gpu() -> bool:
    import torch  # the worker's own dependency; imported here only when a study asks

    return bool(torch.cuda.is_available())


class Capabilities:
    """The requirements this worker has seen and whether it meets each (`advertised`).

    `declared` packages are imported now: a worker told it can run them that cannot is a
    broken install, refused at start (ImportError)."""

    def __init__(
        self,
        *,
        declared: Sequence[str] = (),
        probe: bool = True,
        device: str = "auto",
        gpu: Callable[[], bool] = has_gpu,
    ) -> None:
        self.probe = probe
        self.device = device
        self._gpu = gpu
        self._met: dict[str, bool] = {}
        for name in declared:
            importlib.import_module(name)
            self._met[f"package:{name.split('.')[0]}"] = True

    def advertised(self) -> list[str]:
        return sorted(r for r, met in self._met.items() if met)

    def can_run(self, requires: Iterable[str]) -> bool:
        return all(self._met.get(r, False) for r in requires)

    def consider(self, requirements: Iterable[str]) -> None:
        """Find out, once each, whether this worker meets requirements it has not seen."""
        for requirement in requirements:
            if requirement in self._met:
                continue
            met = self._meets(requirement)
            self._met[requirement] = met
            if not met:
                log.info(
                    "a running study requires %r, which this worker does not have: it takes "
                    "no trials of such studies",
                    requirement,
                )

    def _meets(self, requirement: str) -> bool:
        kind, _, name = requirement.partition(":")
        if kind == "package" and self.probe:
            return importable(name)
        if requirement == "gpu":
            return self.device != "cpu" and self._gpu()
        return False
