"""Uniform random search: the baseline every other designer has to beat."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .base import DesignerStats, Observation
from .space import SearchSpace, Value


class RandomDesigner:
    """Independent uniform points in the unit-cube encoding, decoded into the space.

    Log parameters are uniform in log space and categoricals uniform over their values, because
    that is what uniform in the encoding means. The draws come from the `rng` argument only, so
    the same generator gives the same suggestions; `seed` is kept so that every designer is
    built the same way by make_designer and the study's seed can be shown with the designer.
    """

    def __init__(self, space: SearchSpace, *, seed: int = 0):
        self.space = space
        self.seed = int(seed)
        self.stats = DesignerStats()

    def suggest(
        self,
        completed: Sequence[Observation],
        pending: Sequence[dict[str, Value]],
        count: int,
        rng: np.random.Generator,
    ) -> list[dict[str, Value]]:
        """Return `count` uniform assignments; the history is ignored."""
        if count <= 0:
            return []
        return [self.space.decode(u) for u in rng.random((count, self.space.dim))]
