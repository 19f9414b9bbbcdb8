"""Which designer a study's `algorithm` names. Apart from base.py, so the designers can import
the interface without an import circle."""

from __future__ import annotations

from .base import USES_HISTORY, Designer
from .gp_bandit import GPBanditDesigner
from .random_search import RandomDesigner
from .space import Goal, SearchSpace, SpaceError

ALGORITHMS = ("gp_bandit", "random")
assert set(ALGORITHMS) >= USES_HISTORY


# Each algorithm's designer class; `MAX_DIM` (if it has one) bounds the encoded width it takes.
_CLASSES: dict[str, type] = {"gp_bandit": GPBanditDesigner, "random": RandomDesigner}


def check_space(algorithm: str, space: SearchSpace) -> None:
    """SpaceError if the algorithm's designer cannot take this space (known at creation)."""
    limit = getattr(_CLASSES.get(algorithm), "MAX_DIM", None)
    if limit is not None and space.dim > limit:
        raise SpaceError(
            f"algorithm {algorithm!r} takes at most {limit} dimensions (a categorical counts one "
            f"per value); these parameters make {space.dim}: use fewer values, or algorithm "
            "'random'"
        )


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
