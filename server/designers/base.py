"""The designer interface: completed and pending trials in, suggestions out.

A designer imports neither FastAPI nor SQLAlchemy and takes its random generator as an argument,
so the same history and the same generator give the same suggestions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .space import Value

# The algorithms (registry.py) whose suggestions depend on the study's history; the others'
# depend only on the seed and the trial count, so results call for no new ones and no history
# need be read for them. Here, not in registry.py, because that imports scipy.
USES_HISTORY = frozenset({"gp_bandit"})


@dataclass(frozen=True)
class Observation:
    """A finished trial. `value` is None for an infeasible one (it carries no objective)."""

    parameters: dict[str, Value]
    value: float | None


@dataclass
class DesignerStats:
    """Counters a designer keeps for the status endpoint."""

    fits: int = 0
    fit_failures: int = 0
    extra: dict[str, Any] = field(default_factory=dict)


class Designer(Protocol):
    stats: DesignerStats

    def suggest(
        self,
        completed: Sequence[Observation],
        pending: Sequence[dict[str, Value]],
        count: int,
        rng: np.random.Generator,
    ) -> list[dict[str, Value]]:
        """Return `count` new assignments inside the space.

        `completed` is in trial-number order; `pending` are the assignments of ACTIVE (and queued)
        trials, which the batch must spread away from.
        """
        ...
