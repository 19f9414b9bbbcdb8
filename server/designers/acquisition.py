"""GP-UCB-PE acquisition (Contal et al. 2013, as in Vizier's GP-UCB-PE designer).

Two scores share one posterior. The mean always comes from the completed trials only; the
"conditioned" standard deviation is that of the posterior given the completed trials and every
pending point (active trials, and the points already chosen earlier in the same batch), as if
those were about to be observed (the kriging-believer trick, for the variance alone).

- UCB = mean + beta * conditioned std: the exploit-and-explore pick.
- PE (pure exploration) = conditioned std: the most informative point. A point next to a
  pending one has no conditioned variance left, so PE picks spread a batch out, where UCB
  picks of a smooth model can pile up next to each other.

Both are maximized within the region where the optimum may be: where mean + 0.5 * std (std
given the completed trials only) reaches the best posterior mean at a completed point; outside
it the score drops linearly (Vizier's PE penalty). Vizier leaves its UCB pick unrestricted; we
restrict it too, because with beta = 1.8 and short length scales an unrestricted UCB pick goes
to a new corner of the cube in nearly every batch once the trust region below has grown (on
Branin, batches of 4, 40 evaluations, seeds 0-14: mean regret 0.006 unrestricted, 0.0001
restricted; Hartmann-6 over 40 seeds: 0.11 and 0.10).

The first pick of a call is UCB when nothing is pending; with p pending points it is UCB with
probability 1/(1 + p) and PE otherwise, so a study run one suggestion at a time by K workers
makes one UCB pick per K on average, like a batch of K (one UCB pick, then PE). Later picks of
the same call are PE.

While there are few trials, picks stay within a growing L-infinity radius of a completed one
(`TrustRegion`), which keeps the first rounds off the corners of the cube.

The optimizer scores a few thousand candidates (quasi-random points plus perturbations of the
best trials) with a vectorized posterior, then refines the best few with L-BFGS-B, stacked
into one problem so each posterior evaluation is one matrix solve for all starts.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import scipy.linalg
import scipy.linalg.lapack
import scipy.optimize
from scipy.stats import qmc

from .gp import SQRT5, Posterior, extend_cholesky, kernel, scaled_sq_dist
from .space import CategoricalParam, FloatParam, IntParam, SearchSpace

_MIN_VAR = 1e-12


class Snapper:
    """Projects unit-cube points onto points the space can represent.

    Integers are rounded in their own scale and categoricals become one-hot, so a candidate is
    scored where its decoded assignment really lies; only float dimensions stay continuous and
    are left to the gradient refinement.
    """

    def __init__(self, space: SearchSpace):
        self.dim = space.dim
        self.continuous = np.zeros(self.dim, dtype=bool)
        self._ints: list[tuple[int, IntParam]] = []
        self._fixed: list[int] = []
        self.ordered = np.ones(self.dim, dtype=bool)
        self.blocks: list[tuple[int, int]] = []
        i = 0
        for p in space.parameters:
            if isinstance(p, CategoricalParam):
                self.blocks.append((i, i + len(p.values)))
                self.ordered[i : i + len(p.values)] = False
                i += len(p.values)
                continue
            if isinstance(p, IntParam):
                self._ints.append((i, p))
            elif isinstance(p, FloatParam) and p.max > p.min:
                self.continuous[i] = True
            else:
                self._fixed.append(i)  # a one-value float encodes as 0
            i += 1

    def __call__(self, u: np.ndarray) -> np.ndarray:
        out = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        out[:, self._fixed] = 0.0
        for i, p in self._ints:
            out[:, i] = _snap_int(out[:, i], p)
        for start, stop in self.blocks:
            hot = np.argmax(out[:, start:stop], axis=1)
            out[:, start:stop] = 0.0
            out[np.arange(out.shape[0]), start + hot] = 1.0
        return out

    def mutate_categories(self, u: np.ndarray, rng: np.random.Generator, prob: float) -> None:
        """Give each categorical block of each row a random category with probability `prob`.

        Gaussian perturbations almost never flip a one-hot argmax, so local candidates would
        otherwise never try a neighbouring category.
        """
        for start, stop in self.blocks:
            rows = np.flatnonzero(rng.random(u.shape[0]) < prob)
            u[rows, start:stop] = 0.0
            u[rows, start + rng.integers(0, stop - start, size=rows.size)] = 1.0


def _snap_int(u: np.ndarray, p: IntParam) -> np.ndarray:
    """Round a unit-cube coordinate to the nearest integer of `p`, back in the unit cube."""
    if p.max == p.min:
        return np.zeros_like(u)
    if p.scale == "log":
        lo, hi = np.log(float(p.min)), np.log(float(p.max))
        x = np.clip(np.round(np.exp(lo + u * (hi - lo))), p.min, p.max)
        return (np.log(x) - lo) / (hi - lo)
    lo, hi = float(p.min), float(p.max)
    return (np.clip(np.round(lo + u * (hi - lo)), lo, hi) - lo) / (hi - lo)


def make_candidates(
    snapper: Snapper,
    anchors: np.ndarray,
    rng: np.random.Generator,
    *,
    num_sobol: int,
    num_local: int,
) -> np.ndarray:
    """Quasi-random points over the cube plus Gaussian perturbations of the `anchors`.

    `num_sobol` is rounded up to a power of two (Sobol's balance needs it). The perturbations
    use three scales so both fine local steps and jumps to a nearby basin are tried.
    """
    m = max(int(np.ceil(np.log2(max(num_sobol, 1)))), 0)
    parts = [qmc.Sobol(snapper.dim, scramble=True, rng=rng).random_base2(m)]
    if anchors.shape[0] and num_local > 0:
        picks = anchors[np.arange(num_local) % anchors.shape[0]]
        scales = np.array([0.01, 0.05, 0.2])[rng.integers(0, 3, size=num_local)]
        local = picks + rng.standard_normal(picks.shape) * scales[:, None]
        snapper.mutate_categories(local, rng, prob=0.2)
        parts.append(local)
    return snapper(np.vstack(parts))


Mode = Literal["ucb", "pe"]

# Vizier's defaults for its PE pick: the region where the optimum may be is where
# mean + REGION_COEFFICIENT * std reaches the incumbent's mean; the penalty outside it is linear
# with this slope (soft, so the optimizer can climb back in).
REGION_COEFFICIENT = 0.5
PENALTY_COEFFICIENT = 10.0


class BatchAcquisition:
    """UCB and PE scores under a growing set of pending points; candidates scored incrementally.

    `condition_on` appends points to the conditioning set in O(n^2 + n m) by extending the
    Cholesky factor and the candidates' solved cross-covariances by the new rows only.
    """

    def __init__(self, post: Posterior, beta: float, candidates: np.ndarray):
        self.params = post.params
        self.beta = beta
        self.candidates = candidates
        self._n = post.x.shape[0]
        self._alpha = post.alpha
        self._lower_x = post.lower
        self._x_aug = post.x
        self._lower = post.lower
        k_xc = kernel(post.x, candidates, self.params)
        self._v_x = scipy.linalg.solve_triangular(post.lower, k_xc, lower=True, check_finite=False)
        self._w = np.zeros((0, candidates.shape[0]))
        self.mean = k_xc.T @ post.alpha
        self.var0 = np.maximum(self.params.signal_variance - (self._v_x**2).sum(0), 0.0)
        self.var = self.var0.copy()
        # The best posterior mean at a completed point, where PE explores. K_f alpha equals
        # y - noise * alpha, which saves an n x n kernel.
        self.threshold = float((post.y - self.params.noise_variance * post.alpha).max())

    def scores(self, mode: Mode) -> np.ndarray:
        """The acquisition of every candidate under the current conditioning set."""
        return self._combine(mode, self.mean, np.sqrt(self.var), np.sqrt(self.var0))

    def _combine(
        self, mode: Mode, mean: np.ndarray, std: np.ndarray, std0: np.ndarray
    ) -> np.ndarray:
        gap = mean + REGION_COEFFICIENT * std0 - self.threshold
        base = mean + self.beta * std if mode == "ucb" else std
        return base + PENALTY_COEFFICIENT * np.minimum(gap, 0.0)

    def condition_on(self, points: np.ndarray) -> None:
        """Add `points` (rows in the unit cube) to the conditioning set, as if pending."""
        if points.shape[0] == 0:
            return
        sn2 = self.params.noise_variance
        k_new = kernel(points, points, self.params) + sn2 * np.eye(points.shape[0])
        lower, solved = extend_cholesky(
            self._lower, kernel(self._x_aug, points, self.params), k_new
        )
        size = self._x_aug.shape[0]
        rhs = kernel(points, self.candidates, self.params) - solved[: self._n].T @ self._v_x
        if self._w.shape[0]:
            rhs -= solved[self._n :].T @ self._w
        w_new = scipy.linalg.solve_triangular(
            lower[size:, size:], rhs, lower=True, check_finite=False
        )
        self._w = np.vstack([self._w, w_new])
        self.var = np.maximum(self.var - (w_new**2).sum(0), 0.0)
        self._lower = lower
        self._x_aug = np.vstack([self._x_aug, points])

    def value_and_grad(self, z: np.ndarray, mode: Mode) -> tuple[np.ndarray, np.ndarray]:
        """The acquisition at each row of `z` and its gradient in z."""
        mean, dmean, std, dstd, std0, dstd0 = self._moments(z)
        gap = mean + REGION_COEFFICIENT * std0 - self.threshold
        dgap = dmean + REGION_COEFFICIENT * dstd0
        if mode == "ucb":
            base, dbase = mean + self.beta * std, dmean + self.beta * dstd
        else:
            base, dbase = std, dstd
        value = base + PENALTY_COEFFICIENT * np.minimum(gap, 0.0)
        return value, dbase + PENALTY_COEFFICIENT * np.where((gap < 0.0)[:, None], dgap, 0.0)

    def _moments(self, z: np.ndarray) -> tuple[np.ndarray, ...]:
        """Mean, conditioned std, completed-only std at the rows of z, each with its gradient.

        The completed trials lead the conditioning set, so the leading rows of the solved
        cross-covariance give the completed-only std without a second kernel evaluation.
        """
        ls = self.params.lengthscales
        sf2 = self.params.signal_variance
        x, n = self._x_aug, self._n
        sr = np.sqrt(scaled_sq_dist(z / ls, x / ls))
        sr *= SQRT5
        e = np.exp(-sr)
        k_t = sf2 * (1.0 + sr + sr * sr / 3.0) * e
        # d k(z_k, x_i) / d z_k = c_ki * (z_k - x_i) / l^2
        c = -sf2 * (5.0 / 3.0) * (1.0 + sr) * e
        mean = k_t[:, :n] @ self._alpha
        dmean = _weighted_offsets(z, x[:n], c[:, :n] * self._alpha) / ls**2
        v = _solve_lower(self._lower, k_t.T)
        std, dstd = self._std(z, x, c, v, self._lower)
        if x.shape[0] == n:
            return mean, dmean, std, dstd, std, dstd
        std0, dstd0 = self._std(z, x[:n], c[:, :n], np.asfortranarray(v[:n]), self._lower_x)
        return mean, dmean, std, dstd, std0, dstd0

    def _std(
        self, z: np.ndarray, x: np.ndarray, c: np.ndarray, v: np.ndarray, lower: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Posterior std from v = lower^-1 k(x, z), and its gradient (one more solve)."""
        sf2 = self.params.signal_variance
        u = _solve_lower(lower, v, transpose=True)
        std = np.sqrt(np.maximum(sf2 - (v * v).sum(0), _MIN_VAR))
        dvar = -2.0 * _weighted_offsets(z, x, c * u.T) / self.params.lengthscales**2
        return std, dvar / (2.0 * std[:, None])


def _weighted_offsets(z: np.ndarray, x: np.ndarray, a: np.ndarray) -> np.ndarray:
    """sum_i a_ki (z_k - x_i) for every k, as matrix products (no points x trials x dim)."""
    return z * a.sum(1)[:, None] - a @ x


def _solve_lower(lower: np.ndarray, b: np.ndarray, *, transpose: bool = False) -> np.ndarray:
    """lower^-1 b (or lower^-T b) straight through LAPACK.

    The refinement makes thousands of these small solves; scipy's solve_triangular spends
    several times longer checking its arguments than LAPACK spends solving.
    """
    x, info = scipy.linalg.lapack.dtrtrs(lower, b, lower=1, trans=int(transpose))
    if info != 0:
        raise np.linalg.LinAlgError(f"singular triangular factor (info={info})")
    return x


class TrustRegion:
    """Keeps early picks within an L-infinity radius of some completed trial (as Vizier does).

    With few trials the posterior variance is largest in the corners of the cube, so an
    unconstrained UCB spends the first rounds on the boundary. The radius grows from
    `MIN_RADIUS` with the number of trials and the region covers everything (no constraint)
    once it reaches half the cube.
    """

    MIN_RADIUS = 0.2
    DIMENSION_FACTOR = 5.0

    def __init__(self, trusted: np.ndarray, num_trials: int, ordered: np.ndarray):
        """`ordered` masks the dimensions with a distance (all but the one-hot ones)."""
        growth = num_trials / (self.DIMENSION_FACTOR * (int(ordered.sum()) + 1))
        self.radius = self.MIN_RADIUS + (0.5 - self.MIN_RADIUS) * growth
        self.trusted = trusted
        self.ordered = ordered
        self.active = self.radius < 0.5 and trusted.shape[0] > 0 and bool(ordered.any())

    def nearest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Index of the nearest trusted point (L-infinity) of each point, and that distance."""
        a, b = points[:, self.ordered], self.trusted[:, self.ordered]
        dist = np.abs(a[:, None, :] - b[None, :, :]).max(-1)
        idx = np.argmin(dist, axis=1)
        return idx, dist[np.arange(points.shape[0]), idx]

    def inside(self, points: np.ndarray) -> np.ndarray:
        if not self.active:
            return np.ones(points.shape[0], dtype=bool)
        return self.nearest(points)[1] <= self.radius + 1e-12

    def bounds(self, starts: np.ndarray, cols: np.ndarray) -> list[tuple[float, float]]:
        """L-BFGS-B box per start: the cube, cut to the radius around its nearest trusted point."""
        if not self.active:
            return [(0.0, 1.0)] * (starts.shape[0] * cols.size)
        centre = self.trusted[self.nearest(starts)[0]][:, cols]
        lo = np.maximum(centre - self.radius, 0.0)
        hi = np.minimum(centre + self.radius, 1.0)
        # a start is inside its box by construction; widen by rounding only
        lo = np.minimum(lo, starts[:, cols])
        hi = np.maximum(hi, starts[:, cols])
        return list(zip(lo.ravel().tolist(), hi.ravel().tolist(), strict=True))


def refine(
    acq: BatchAcquisition,
    mode: Mode,
    starts: np.ndarray,
    free: np.ndarray,
    region: TrustRegion,
    *,
    maxiter: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Climb the acquisition from each start along the `free` (float) dimensions with L-BFGS-B.

    The starts are independent, so their objectives are summed into one problem: one solve per
    evaluation serves all of them. A start that the joint line search made worse keeps its
    original position.
    """
    if not free.any() or starts.shape[0] == 0:
        return starts, acq.value_and_grad(starts, mode)[0]
    cols = np.flatnonzero(free)
    shape = (starts.shape[0], cols.size)

    def objective(flat: np.ndarray) -> tuple[float, np.ndarray]:
        z = starts.copy()
        z[:, cols] = flat.reshape(shape)
        val, grad = acq.value_and_grad(z, mode)
        return -float(val.sum()), -grad[:, cols].ravel()

    res = scipy.optimize.minimize(
        objective,
        starts[:, cols].ravel(),
        jac=True,
        method="L-BFGS-B",
        bounds=region.bounds(starts, cols),
        options={"maxiter": maxiter},
    )
    moved = starts.copy()
    moved[:, cols] = np.clip(res.x.reshape(shape), 0.0, 1.0)
    before, after = acq.value_and_grad(starts, mode)[0], acq.value_and_grad(moved, mode)[0]
    better = after > before
    return np.where(better[:, None], moved, starts), np.where(better, after, before)


def select_batch(
    acq: BatchAcquisition,
    count: int,
    snapper: Snapper,
    region: TrustRegion,
    rng: np.random.Generator,
    *,
    num_pending: int,
    num_starts: int,
    maxiter: int,
    refined: int = 4,
) -> np.ndarray:
    """Pick `count` points one after another, conditioning on each pick before the next.

    The first `refined` picks are climbed with L-BFGS-B from the best candidates; the rest are
    the best candidate itself. A refinement costs tens of solves of the whole conditioning set,
    so a batch made ahead for many workers (25 points with 1000 trials and 100 pending) would
    otherwise cost seconds; the later picks of a batch are exploration picks (PE), for which
    the candidate set, dense around the best trials, is fine enough."""
    inside = region.inside(acq.candidates)
    if not inside.any():
        inside[:] = True
    first: Mode = "ucb" if rng.random() * (1 + num_pending) < 1.0 else "pe"
    picks = []
    for j in range(count):
        mode: Mode = first if j == 0 else "pe"
        scores = np.where(inside, acq.scores(mode), -np.inf)
        top = np.argsort(-scores, kind="stable")[: min(num_starts, int(inside.sum()))]
        if j < refined:
            points, values = refine(
                acq, mode, acq.candidates[top], snapper.continuous, region, maxiter=maxiter
            )
        else:
            points, values = acq.candidates[top[:1]], scores[top[:1]]
        best = snapper(points[[int(np.argmax(values))]])
        picks.append(best[0])
        acq.condition_on(best)
    return np.asarray(picks).reshape(count, snapper.dim)
