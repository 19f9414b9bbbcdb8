"""The designer interface: completed and pending trials in, suggestions out.

A designer imports neither FastAPI nor SQLAlchemy and takes its random generator as an argument,
so the same history and the same generator give the same suggestions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .space import Goal, SearchSpace, Value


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


def make_designer(
    algorithm: str, space: SearchSpace, *, goal: Goal, parallel_trials: int, seed: int
) -> Designer:
    """The designer for a study's `algorithm` ("gp_bandit" or "random").

    `seed` fixes the quasi-random sequence of the space-filling first suggestions, so that the
    study's first `parallel_trials` points are one low-discrepancy set across many calls.
    """
    from .gp_bandit import GPBanditDesigner
    from .random_search import RandomDesigner

    if algorithm == "random":
        return RandomDesigner(space, seed=seed)
    if algorithm == "gp_bandit":
        return GPBanditDesigner(space, goal=goal, num_seed_trials=parallel_trials, seed=seed)
    raise ValueError(f"unknown algorithm {algorithm!r}; expected 'gp_bandit' or 'random'")
