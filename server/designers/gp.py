"""Gaussian-process regression maths for the GP-bandit designer.

Pure numpy/scipy. Inputs live in the unit cube and outputs are standardized by the caller, which
is what makes fixed hyperparameter bounds and priors sensible. The kernel is Matérn-5/2 with one
length scale per input dimension (ARD), as in Vizier's GP-UCB-PE.

Kept apart from the designer (as Optuna keeps `_gp/gp.py` apart from its sampler) so the maths
can be tested on its own: log marginal likelihood and its gradient, the hyperparameter fit, and
a Cholesky factor that grows by appended rows instead of being recomputed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.linalg.lapack
import scipy.optimize

SQRT5 = math.sqrt(5.0)

# Bounds on the natural logs of the hyperparameters. Standardized outputs and unit-cube inputs
# make these scale-free; the noise floor keeps every Cholesky factor well conditioned even with
# duplicated points.
LOG_LENGTHSCALE_BOUNDS = (math.log(5e-3), math.log(20.0))
LOG_SIGNAL_BOUNDS = (math.log(5e-2), math.log(20.0))
LOG_NOISE_BOUNDS = (math.log(1e-6), math.log(1.0))

# Weak Gaussian priors on the log hyperparameters (mean, standard deviation). They only matter
# when the likelihood is flat (few points), and keep the fit away from degenerate corners there.
SIGNAL_PRIOR = (0.0, 1.5)
NOISE_PRIOR = (math.log(1e-3), 3.0)
LENGTHSCALE_PRIOR_SD = 1.5


# What the fit's objective returns where the covariance is not positive definite.
_INFEASIBLE = 1e25


class GPFitError(RuntimeError):
    """The hyperparameters could not be fitted (degenerate data or a numerical failure)."""


def lengthscale_prior_mean(dim: int) -> float:
    """Prior mean of log length scales: typical distances in the unit cube grow like sqrt(dim)."""
    return math.log(0.4) + 0.5 * math.log(max(dim, 1))


@dataclass(frozen=True)
class GPParams:
    """Kernel hyperparameters, stored as natural logs so the object is hashable and exact."""

    log_lengthscales: tuple[float, ...]
    log_signal: float
    log_noise: float

    @classmethod
    def default(cls, dim: int) -> GPParams:
        """The prior mode: what a designer uses when no fit is possible."""
        return cls((lengthscale_prior_mean(dim),) * dim, 0.0, math.log(1e-2))

    @classmethod
    def from_theta(cls, theta: np.ndarray) -> GPParams:
        dim = theta.size - 2
        return cls(tuple(float(t) for t in theta[:dim]), float(theta[dim]), float(theta[dim + 1]))

    @property
    def theta(self) -> np.ndarray:
        return np.array([*self.log_lengthscales, self.log_signal, self.log_noise])

    @property
    def lengthscales(self) -> np.ndarray:
        return np.exp(np.asarray(self.log_lengthscales, dtype=float))

    @property
    def signal_variance(self) -> float:
        return math.exp(self.log_signal)

    @property
    def noise_variance(self) -> float:
        return math.exp(self.log_noise)

    def summary(self) -> dict[str, object]:
        """JSON-friendly figures for the designer's status."""
        return {
            "lengthscales": [round(float(v), 6) for v in self.lengthscales],
            "signal_variance": round(self.signal_variance, 6),
            "noise_variance": float(f"{self.noise_variance:.6g}"),
        }


def matern52(r: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """Matérn-5/2 covariance of scaled distances r, times `scale`; overwrites `r`.

    In place because this runs on (candidates x trials) matrices on every suggestion.
    """
    sr = np.multiply(r, SQRT5, out=r)
    e = np.exp(-sr)
    poly = sr * sr
    poly *= 1.0 / 3.0
    poly += sr
    poly += 1.0
    poly *= e
    if scale != 1.0:
        poly *= scale
    return poly


def scaled_sq_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distances between rows of inputs already divided by the length scales.

    The expansion |a|^2 + |b|^2 - 2ab goes through one matrix product, which is what makes
    scoring thousands of candidates against a thousand points cheap.
    """
    d2 = a @ b.T
    d2 *= -2.0
    d2 += (a * a).sum(1)[:, None]
    d2 += (b * b).sum(1)[None, :]
    return np.maximum(d2, 0.0, out=d2)


def kernel(a: np.ndarray, b: np.ndarray, params: GPParams) -> np.ndarray:
    """Cross-covariance k(a, b) between two sets of unit-cube points, shape (len(a), len(b)).

    Computed as the transpose of k(b, a) so the result is Fortran-ordered: it is nearly always
    the right-hand side of a triangular solve, and LAPACK would otherwise copy it.
    """
    ls = params.lengthscales
    d = scaled_sq_dist(b / ls, a / ls)
    return matern52(np.sqrt(d, out=d), params.signal_variance).T


def cholesky(k: np.ndarray) -> np.ndarray:
    """Lower Cholesky factor (Fortran-ordered), adding growing jitter if rounding needs it.

    Raises numpy's LinAlgError if even a large jitter does not help (the caller falls back).
    """
    scale = float(np.mean(np.diag(k))) if k.size else 1.0
    for jitter in (0.0, 1e-10, 1e-8, 1e-6):
        try:
            lower = np.linalg.cholesky(k + (jitter * scale) * np.eye(k.shape[0]) if jitter else k)
        except np.linalg.LinAlgError:
            continue
        return np.asfortranarray(lower)
    raise np.linalg.LinAlgError("covariance matrix is not positive definite")


def extend_cholesky(
    lower: np.ndarray, k_cross: np.ndarray, k_new: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Factor of [[K, k_cross], [k_cross.T, k_new]] from the factor `lower` of K, in O(n^2 m).

    Returns the new factor and the solved block B = lower^-1 k_cross, which callers reuse.
    """
    n, m = lower.shape[0], k_new.shape[0]
    solved = scipy.linalg.solve_triangular(lower, k_cross, lower=True, check_finite=False)
    corner = cholesky(k_new - solved.T @ solved)
    out = np.zeros((n + m, n + m), order="F")
    out[:n, :n] = lower
    out[n:, :n] = solved.T
    out[n:, n:] = corner
    return out, solved


def _nll_and_grad(
    theta: np.ndarray, sq_diffs: np.ndarray, y: np.ndarray, prior_mean_ls: float
) -> tuple[float, np.ndarray]:
    """Negative log marginal likelihood plus log-prior, with its gradient in theta.

    `sq_diffs` is (n*n, dim) with row i*n+j holding (x_i - x_j)^2, precomputed once per fit;
    every per-dimension sum goes through one matrix-vector product with it.
    """
    n, dim = y.shape[0], sq_diffs.shape[1]
    inv_ls2 = np.exp(-2.0 * theta[:dim])
    sf2, sn2 = math.exp(theta[dim]), math.exp(theta[dim + 1])
    sr = np.sqrt((sq_diffs @ inv_ls2).reshape(n, n))
    sr *= SQRT5
    e = np.exp(-sr)
    k_f = sf2 * (1.0 + sr + sr * sr / 3.0) * e
    lower, info = scipy.linalg.lapack.dpotrf(k_f + sn2 * np.eye(n), lower=1, clean=1)
    if info == 0:
        k_inv, info = scipy.linalg.lapack.dpotri(lower, lower=1)
    if info != 0:  # not positive definite: a wall the line search backs off from
        return _INFEASIBLE, np.zeros_like(theta)
    k_inv = np.tril(k_inv) + np.tril(k_inv, -1).T
    alpha = k_inv @ y
    nll = 0.5 * float(y @ alpha) + float(np.log(np.diag(lower)).sum())
    nll += 0.5 * n * math.log(2 * math.pi)
    w = np.outer(alpha, alpha)
    w -= k_inv
    # d k / d log l_k = sf2 * 5/3 * (1 + sr) * exp(-sr) * (x_ik - x_jk)^2 / l_k^2
    g = w * (sf2 * (5.0 / 3.0)) * (1.0 + sr) * e
    grad = np.empty_like(theta)
    grad[:dim] = -0.5 * (g.reshape(-1) @ sq_diffs) * inv_ls2
    grad[dim] = -0.5 * float((w * k_f).sum())
    grad[dim + 1] = -0.5 * sn2 * float(np.trace(w))
    prior, prior_grad = _neg_log_prior(theta, prior_mean_ls)
    return nll + prior, grad + prior_grad


def _neg_log_prior(theta: np.ndarray, prior_mean_ls: float) -> tuple[float, np.ndarray]:
    """Independent Gaussian priors on the log hyperparameters, up to a constant."""
    dim = theta.size - 2
    means = np.array([prior_mean_ls] * dim + [SIGNAL_PRIOR[0], NOISE_PRIOR[0]])
    sds = np.array([LENGTHSCALE_PRIOR_SD] * dim + [SIGNAL_PRIOR[1], NOISE_PRIOR[1]])
    z = (theta - means) / sds
    return 0.5 * float(z @ z), z / sds


def _sq_diffs(x: np.ndarray) -> np.ndarray:
    return ((x[:, None, :] - x[None, :, :]) ** 2).reshape(-1, x.shape[1])


def neg_log_posterior(params: GPParams, x: np.ndarray, y: np.ndarray) -> tuple[float, np.ndarray]:
    """The fit's objective at `params` (for tests and diagnostics)."""
    return _nll_and_grad(params.theta, _sq_diffs(x), y, lengthscale_prior_mean(x.shape[1]))


def _starts(dim: int) -> list[np.ndarray]:
    """Deterministic restarts: a smooth-and-noisy guess and a wiggly-and-exact one.

    Fixed starting points (never the previous fit) keep the fitted hyperparameters a function of
    the data alone, so a fresh designer agrees with a long-lived one.
    """
    mu = lengthscale_prior_mean(dim)
    return [
        np.array([mu] * dim + [0.0, math.log(1e-2)]),
        np.array([mu - 1.0] * dim + [0.0, math.log(1e-4)]),
    ]


def fit_params(
    x: np.ndarray, y: np.ndarray, *, starts: Sequence[np.ndarray] | None = None, maxiter: int = 200
) -> GPParams:
    """Maximize the log marginal likelihood (plus weak priors) with L-BFGS-B.

    `y` must be standardized. Raises GPFitError when the data cannot inform a fit (fewer than
    two points, constant or non-finite values) or every restart fails numerically.
    """
    n, dim = x.shape
    if n < 2 or not np.all(np.isfinite(x)) or not np.all(np.isfinite(y)):
        raise GPFitError(f"need at least two finite points, got {n}")
    if float(np.ptp(y)) <= 1e-12:
        raise GPFitError("the values are constant: nothing to fit")
    sq_diffs = _sq_diffs(x)
    bounds = [LOG_LENGTHSCALE_BOUNDS] * dim + [LOG_SIGNAL_BOUNDS, LOG_NOISE_BOUNDS]
    mu = lengthscale_prior_mean(dim)
    best: tuple[float, np.ndarray] | None = None
    for theta0 in starts if starts is not None else _starts(dim):
        try:
            res = scipy.optimize.minimize(
                _nll_and_grad,
                theta0,
                args=(sq_diffs, y, mu),
                jac=True,
                method="L-BFGS-B",
                bounds=bounds,
                options={"maxiter": maxiter},
            )
        except (ValueError, FloatingPointError, np.linalg.LinAlgError):
            continue
        if np.isfinite(res.fun) and res.fun < _INFEASIBLE and (best is None or res.fun < best[0]):
            best = (float(res.fun), np.asarray(res.x, dtype=float))
    if best is None:
        raise GPFitError("every restart of the marginal-likelihood fit failed")
    return GPParams.from_theta(best[1])


class Posterior:
    """Posterior of a zero-mean GP at fixed hyperparameters, given a factor of its covariance."""

    def __init__(self, x: np.ndarray, y: np.ndarray, params: GPParams, lower: np.ndarray):
        self.x = x
        self.y = y
        self.params = params
        self.lower = lower
        self.alpha = scipy.linalg.cho_solve((lower, True), y, check_finite=False)

    def predict(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and latent variance (noise excluded) at each row of `points`."""
        k = kernel(self.x, points, self.params)
        v = scipy.linalg.solve_triangular(self.lower, k, lower=True, check_finite=False)
        var = self.params.signal_variance - (v * v).sum(0)
        return k.T @ self.alpha, np.maximum(var, 0.0)


class FactorMemo:
    """Remembers the Cholesky factor of the last training inputs so appended points are cheap.

    Keyed on the data, not on the call history: the leading block of a Cholesky factor is the
    factor of the leading block, so the longest common prefix of the remembered inputs and the
    new ones is reused and only the remaining rows are factored. A fresh memo and a long-lived
    one therefore give the same factor up to rounding. The remembered state is one tuple,
    replaced whole, so threads sharing a memo never see a torn one.
    """

    def __init__(self) -> None:
        self._state: tuple[np.ndarray, GPParams, np.ndarray] | None = None
        self.reused_rows = 0
        self.factored_rows = 0

    def factor(self, x: np.ndarray, params: GPParams) -> np.ndarray:
        """Cholesky factor of k(x, x) + noise * I."""
        state = self._state
        keep = _common_prefix(state, x, params)
        lower = None
        if state is not None and keep == x.shape[0]:
            lower = np.asfortranarray(state[2][:keep, :keep])
        elif state is not None and keep:
            lower = self._extend(state[2][:keep, :keep], x[:keep], x[keep:], params)
        if lower is None:
            keep = 0
            lower = cholesky(kernel(x, x, params) + params.noise_variance * np.eye(x.shape[0]))
        self.reused_rows += keep
        self.factored_rows += x.shape[0] - keep
        self._state = (x.copy(), params, lower)
        return lower

    @staticmethod
    def _extend(
        head_lower: np.ndarray, head: np.ndarray, tail: np.ndarray, params: GPParams
    ) -> np.ndarray | None:
        """The factor grown by the `tail` rows, or None if rounding breaks the update."""
        k_new = kernel(tail, tail, params) + params.noise_variance * np.eye(tail.shape[0])
        try:
            return extend_cholesky(head_lower, kernel(head, tail, params), k_new)[0]
        except np.linalg.LinAlgError:
            return None


def _common_prefix(
    state: tuple[np.ndarray, GPParams, np.ndarray] | None, x: np.ndarray, params: GPParams
) -> int:
    """How many leading rows of `x` the remembered factor covers (0 if the params differ)."""
    if state is None or state[1] != params or state[0].shape[1] != x.shape[1]:
        return 0
    m = min(state[0].shape[0], x.shape[0])
    same = np.all(state[0][:m] == x[:m], axis=1)
    return m if bool(same.all()) else int(np.argmin(same))
