"""The GP-bandit designer: Sobol seeds first, then GP-UCB-PE over a Matérn-5/2 ARD GP.

The model: inputs are the space's unit-cube encoding (log parameters in log space, categoricals
one-hot), values are negated to minimize, half-rank warped (see `half_rank_warp`) and
standardized; the GP has a constant zero mean, a length scale per encoded dimension and a
fitted noise. The acquisition (GP-UCB-PE, a trust region for the first trials, candidates plus
L-BFGS-B) is in acquisition.py, the GP maths in gp.py.

Reproducibility with caches: every cached quantity is a function of the data it was computed
from, bit for bit, never of the call history, so a fresh designer and a long-lived one give the
same suggestions to the last bit, in any process that runs the same numpy, scipy and BLAS on
the same kind of processor with the same number of BLAS threads (the service runs designers
with one). Another processor or BLAS build rounds differently, and nothing is promised across
them: the acquisition's L-BFGS-B climb turns differences in the last bits into ones of about
1e-5 in the unit cube (2e-5 seen between two x86 processors), and where two candidates score
equally up to rounding, into another pick.

- Hyperparameters are refitted only when the number n of feasible completed trials reaches a
  point of a fixed schedule (every n up to `refit_every_until`, then geometrically with ratio
  `refit_growth`), on a deterministic subset (at most `max_fit_points`, evenly spaced in trial
  order) of the first `refit_size(n)` trials, and memoized on those bytes. Between refits they
  are reused.
- The Cholesky factor of the training covariance is extended by appended rows (FactorMemo),
  always from a head factored at once for the same leading trials, so that it does not depend
  on how many calls it took to get there.

Infeasible trials (value None, or a non-finite value) carry no objective, so the GP never sees
them; they are conditioned on like pending points (the most recent `MAX_CONDITIONING` of them),
so the designer does not propose the same infeasible point again.
"""

from __future__ import annotations

import hashlib
import math
import threading
from collections import OrderedDict
from collections.abc import Sequence

import numpy as np
import scipy.special
import scipy.stats
from scipy.stats import qmc

from .acquisition import (
    BatchAcquisition,
    Snapper,
    TrustRegion,
    make_candidates,
    select_batch,
)
from .base import DesignerStats, Observation
from .gp import FactorMemo, GPFitError, GPParams, Posterior, fit_params
from .space import Goal, SearchSpace, Value

# Conditioning on more pending or infeasible points than this costs more than it spreads.
MAX_CONDITIONING = 512
_MEMO_SIZE = 8


def refit_size(n: int, *, every_until: int = 16, growth: float = 1.15) -> int:
    """The largest point of the refit schedule that is <= n.

    The hyperparameters used with n feasible completed trials are those fitted on the first
    refit_size(n) of them, so the schedule is a pure function of n.
    """
    if n <= every_until:
        return n
    size = every_until
    while True:
        nxt = max(size + 1, math.ceil(size * growth))
        if nxt > n:
            return size
        size = nxt


def sobol_points(dim: int, seed: int, start: int, count: int) -> np.ndarray:
    """Points start..start+count-1 of the scrambled Sobol sequence fixed by `seed`.

    Indexed by position, so asking for n points at once or one at a time gives the same set.
    """
    if count <= 0:
        return np.zeros((0, dim))
    engine = qmc.Sobol(dim, scramble=True, rng=np.random.default_rng(seed))
    if start == 0:
        # Drawn as a power of two and cut: scipy warns about any other first draw.
        return engine.random_base2(max(math.ceil(math.log2(max(count, 1))), 0))[:count]
    engine.fast_forward(start)
    return engine.random(count)


def _candidate_budget(n: int) -> int:
    """Sobol (and as many local) candidates: 2048 up to 63 trials, down to 256 from 500.

    Scoring a candidate costs O(n^2), and with many trials the local candidates around the
    best ones matter more than covering the cube.
    """
    return int(np.clip(2 ** math.floor(math.log2(1.3e5 / max(n, 1))), 256, 2048))


def half_rank_warp(y: np.ndarray) -> np.ndarray:
    """Replace the worse half of the values by Gaussian quantiles of their ranks.

    Values to maximize; the better half is kept as it is. A few terrible trials (an objective
    that spans orders of magnitude, a diverged training run) would otherwise dominate the
    standardization, flatten the differences among the good trials and blow up the fitted
    signal variance. This is Vizier's half-rank output warping: the bad half becomes the lower
    tail of a normal whose spread is that of the good half around the median. Order-preserving.
    """
    if y.size < 3:
        return y
    median = float(np.median(y))
    good = y[y >= median]
    spread = math.sqrt(float(np.mean((good - median) ** 2)))
    bad = y < median
    if spread <= 0.0 or not bad.any():
        return y
    quantiles = (scipy.stats.rankdata(y)[bad] - 0.5) / y.size
    out = y.copy()
    out[bad] = median + spread * scipy.special.ndtri(quantiles)
    return out


def standardize(y: np.ndarray) -> np.ndarray:
    """Half-rank warp, then zero mean and unit variance (constant values become zeros).

    Divided by the largest magnitude first so values near the float limit cannot overflow.
    """
    scale = float(np.max(np.abs(y))) if y.size else 0.0
    if scale > 0.0:
        y = y / scale
    y = half_rank_warp(y)
    sd = float(np.std(y))
    return (y - float(np.mean(y))) / (sd if sd > 1e-12 else 1.0)


def fit_subset(n: int, limit: int) -> np.ndarray:
    """Indices of at most `limit` of the first n trials, evenly spaced in trial order."""
    if n <= limit:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, limit).round().astype(int))


class GPBanditDesigner:
    """Gaussian-process bandit (GP-UCB-PE) over the unit-cube encoding of a search space.

    The first `num_seed_trials` trials of a study (completed and pending ones count as used)
    are scrambled Sobol points fixed by `seed`. After that, the first pick of a call maximizes
    mean + ucb_coefficient * std (always when nothing is pending, with probability
    1 / (1 + pending) otherwise) and the others maximize the std in the region where the optimum
    may be; std is conditioned on pending trials and on the points already chosen in the batch,
    which spreads batches and parallel workers apart. Never raises on a failed fit: it falls
    back to earlier or default hyperparameters, or to the Sobol sequence, and counts it in
    `stats`. One instance per study is meant to live as long as the service: its caches make
    the next call cheap, and it may serve concurrent calls.
    """

    # The widest encoding it takes (registry.check_space refuses wider studies at creation):
    # its fit optimizes a length scale per dimension and its memory grows with the width; a
    # study of 21 categoricals of 1000 values (21000 wide) held the designer process for
    # seconds per batch at 2.7 GiB, and kept every other study's batches waiting.
    MAX_DIM = 100

    def __init__(
        self,
        space: SearchSpace,
        *,
        goal: Goal = "maximize",
        num_seed_trials: int = 4,
        seed: int = 0,
        ucb_coefficient: float = 1.8,
        max_fit_points: int = 256,
        refit_every_until: int = 16,
        refit_growth: float = 1.15,
    ):
        if goal not in ("maximize", "minimize"):
            raise ValueError(f"goal must be 'maximize' or 'minimize', got {goal!r}")
        self.space = space
        self.goal: Goal = goal
        self.num_seed_trials = max(int(num_seed_trials), 0)
        self.seed = int(seed)
        self.ucb_coefficient = float(ucb_coefficient)
        self.max_fit_points = int(max_fit_points)
        self.refit_every_until = int(refit_every_until)
        self.refit_growth = float(refit_growth)
        self.stats = DesignerStats(extra={"quasi_random_fallbacks": 0})
        self._snapper = Snapper(space)
        self._params_memo: OrderedDict[bytes, GPParams | None] = OrderedDict()
        self._lock = threading.Lock()  # guards the memo and the counters, not the fits
        self._factors = FactorMemo()

    def suggest(
        self,
        completed: Sequence[Observation],
        pending: Sequence[dict[str, Value]],
        count: int,
        rng: np.random.Generator,
    ) -> list[dict[str, Value]]:
        """Return `count` assignments; see the module docstring for what is cached and why."""
        if count <= 0:
            return []
        if self.space.dim == 0:
            return [{} for _ in range(count)]
        used = len(completed) + len(pending)
        num_seed = min(max(self.num_seed_trials - used, 0), count)
        picks = sobol_points(self.space.dim, self.seed, used, num_seed)
        if count > num_seed:
            more = self._model_picks(completed, pending, picks, count - num_seed, rng)
            picks = np.vstack([picks, more])
        return [self.space.decode(u) for u in picks]

    def _model_picks(
        self,
        completed: Sequence[Observation],
        pending: Sequence[dict[str, Value]],
        batch: np.ndarray,
        count: int,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """GP-UCB-PE picks, or the Sobol sequence continued when no GP can be built."""
        x, y, infeasible = self._training_data(completed)
        start = len(completed) + len(pending) + batch.shape[0]
        if x.shape[0] < 2:
            return self._quasi_random(start, count)
        params = self._params_for(x, y)
        try:
            post = Posterior(x, standardize(y), params, self._factors.factor(x, params))
        except np.linalg.LinAlgError:
            with self._lock:
                self.stats.fit_failures += 1
            return self._quasi_random(start, count)
        self.stats.extra["params"] = params.summary()
        self.stats.extra["factor_rows_reused"] = self._factors.reused_rows
        n = x.shape[0]
        budget = _candidate_budget(n)
        order = np.argsort(-y, kind="stable")[:10]
        candidates = make_candidates(
            self._snapper, x[order], rng, num_sobol=budget, num_local=budget
        )
        acq = BatchAcquisition(post, self.ucb_coefficient, candidates)
        acq.condition_on(self._conditioning(pending, infeasible, batch))
        region = TrustRegion(np.vstack([x, infeasible]), len(completed), self._snapper.ordered)
        return select_batch(
            acq,
            count,
            self._snapper,
            region,
            rng,
            num_pending=len(pending) + batch.shape[0],
            num_starts=5,
            # Past a few hundred trials each climb costs tens of solves with the whole
            # conditioning set, and the picks after the first are exploration picks for which
            # the dense candidate set is fine enough: a batch of 100 for 100 workers at 1000
            # trials took 1.1 s with four climbs and about half with one.
            maxiter=40 if n <= 300 else 15,
            refined=4 if n <= 300 else 1,
        )

    def _training_data(
        self, completed: Sequence[Observation]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Encoded feasible inputs, their values (negated to minimize), and infeasible inputs."""
        sign = -1.0 if self.goal == "minimize" else 1.0
        feasible, values, infeasible = [], [], []
        for obs in completed:
            u = self.space.encode(obs.parameters)
            value = obs.value
            if value is not None and math.isfinite(float(value)):
                feasible.append(u)
                values.append(sign * float(value))
            else:
                infeasible.append(u)
        dim = self.space.dim
        return (
            np.asarray(feasible, dtype=float).reshape(-1, dim),
            np.asarray(values, dtype=float),
            np.asarray(infeasible, dtype=float).reshape(-1, dim),
        )

    def _conditioning(
        self, pending: Sequence[dict[str, Value]], infeasible: np.ndarray, batch: np.ndarray
    ) -> np.ndarray:
        """The points the variance is conditioned on; infeasible ones are dropped first."""
        rows = np.asarray([self.space.encode(p) for p in pending]).reshape(-1, self.space.dim)
        return np.vstack([self._snapper(batch), rows, infeasible])[:MAX_CONDITIONING]

    def _quasi_random(self, start: int, count: int) -> np.ndarray:
        self.stats.extra["quasi_random_fallbacks"] += count
        return sobol_points(self.space.dim, self.seed, start, count)

    def _params_for(self, x: np.ndarray, y: np.ndarray) -> GPParams:
        """Hyperparameters for these data: the schedule's fit, else the one before, else default."""
        size = refit_size(x.shape[0], every_until=self.refit_every_until, growth=self.refit_growth)
        params = self._fitted(x[:size], y[:size])
        if params is None and size > 2:
            prev = refit_size(
                size - 1, every_until=self.refit_every_until, growth=self.refit_growth
            )
            params = self._fitted(x[:prev], y[:prev])
        return params if params is not None else GPParams.default(self.space.dim)

    def _fitted(self, x: np.ndarray, y: np.ndarray) -> GPParams | None:
        """Memoized fit on a deterministic subset; None when the fit failed."""
        idx = fit_subset(x.shape[0], self.max_fit_points)
        xs, ys = x[idx], standardize(y[idx])
        key = hashlib.sha1(xs.tobytes() + ys.tobytes()).digest()
        with self._lock:
            if key in self._params_memo:
                self._params_memo.move_to_end(key)
                return self._params_memo[key]
            self.stats.fits += 1
        try:
            params: GPParams | None = fit_params(xs, ys)
        except GPFitError:
            params = None
        with self._lock:
            if params is None:
                self.stats.fit_failures += 1
            self._params_memo[key] = params
            while len(self._params_memo) > _MEMO_SIZE:
                self._params_memo.popitem(last=False)
        return params
