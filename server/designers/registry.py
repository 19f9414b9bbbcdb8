"""Which designer a study's `algorithm` names. Apart from base.py, so the designers can import
the interface without an import circle."""

from __future__ import annotations

from .base import USES_HISTORY, Designer
from .gp_bandit import GPBanditDesigner
from .random_search import RandomDesigner
from .space import Goal, SearchSpace

ALGORITHMS = ("gp_bandit", "random")
assert set(ALGORITHMS) >= USES_HISTORY


def make_designer(
    algorithm: str, space: SearchSpace, *, goal: Goal, parallel_trials: int, seed: int
) -> Designer:
    """The designer for a study's `algorithm` ("gp_bandit" or "random").

    `seed` fixes the quasi-random sequence of the space-filling first suggestions, so that the
    study's first `parallel_trials` points are one low-discrepancy set across many calls.
    """
    if algorithm == "random":
        return RandomDesigner(space, seed=seed)
    if algorithm == "gp_bandit":
        return GPBanditDesigner(space, goal=goal, num_seed_trials=parallel_trials, seed=seed)
    raise ValueError(f"unknown algorithm {algorithm!r}; expected one of {ALGORITHMS}")
