"""Gaussian-process regression maths for the GP-bandit designer.

Pure numpy/scipy. Inputs live in the unit cube and outputs are standardized by the caller, which
is what makes fixed hyperparameter bounds and priors sensible. The kernel is Matérn-5/2 with one
length scale per input dimension (ARD), as in Vizier's GP-UCB-PE.

Kept apart from the designer (as Optuna keeps `_gp/gp.py` apart from its sampler) so the maths
can be tested on its own: log marginal likelihood and its gradient, the hyperparameter fit, and
a Cholesky factor that grows by appended rows instead of being recomputed, to the same bits.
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


# The factor of n training inputs is a plain Cholesky factorization of the first
# n - n % FACTOR_BLOCK of them (the head), extended by the rest (see FactorMemo). 32 balances a
# new head every 32 trials against a solve with up to 31 right-hand sides on every call.
FACTOR_BLOCK = 32


def head_rows(n: int) -> int:
    """How many leading rows of an n-row factor come from one plain factorization."""
    return n - n % FACTOR_BLOCK


def training_factor(
    x: np.ndarray, params: GPParams, head: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Cholesky factor of k(x, x) + noise * I, always computed the same way for the same inputs.

    The first `head_rows(n)` rows are factored at once (or taken from `head`, which must be that
    factor for the same leading inputs and params), the remaining ones are appended to it; where
    appending fails for rounding, the whole matrix is factored at once. Returns the factor and
    the head (None below FACTOR_BLOCK rows). Raises numpy's LinAlgError if no factor is found.
    """
    n, m = x.shape[0], head_rows(x.shape[0])
    noise = params.noise_variance
    if head is None and m:
        head = cholesky(kernel(x[:m], x[:m], params) + noise * np.eye(m))
    if head is None or m == n:
        whole = head if head is not None else cholesky(kernel(x, x, params) + noise * np.eye(n))
        return whole, head
    tail = x[m:]
    k_tail = kernel(tail, tail, params) + noise * np.eye(n - m)
    try:
        return extend_cholesky(head, kernel(x[:m], tail, params), k_tail)[0], head
    except np.linalg.LinAlgError:
        return cholesky(kernel(x, x, params) + noise * np.eye(n)), head


class FactorMemo:
    """Remembers the last training factor so that the next one, with appended points, is cheap.

    The factor is a function of the data alone, bit for bit: `training_factor` builds the same
    head and the same appended rows for the same inputs, and the memo only hands it a head
    factored for the same leading inputs and params. A factor grown row by row would differ from
    a fresh one in the last bits, and the acquisition's L-BFGS-B climb turns that into
    suggestions that differ in the fifth digit, so a long-lived designer would disagree with a
    fresh one. In the service's steady state (one trial appended per call) a call solves for at
    most FACTOR_BLOCK - 1 rows, and every FACTOR_BLOCK trials factors a new head. The
    remembered state is one tuple, replaced whole, so threads sharing a memo never see a torn
    one.
    """

    def __init__(self) -> None:
        # inputs, params, factor, head
        self._state: tuple[np.ndarray, GPParams, np.ndarray, np.ndarray | None] | None = None
        self.reused_rows = 0
        self.factored_rows = 0

    def factor(self, x: np.ndarray, params: GPParams) -> np.ndarray:
        """Cholesky factor of k(x, x) + noise * I."""
        n, m = x.shape[0], head_rows(x.shape[0])
        state = self._state
        if state is not None and state[1] == params and np.array_equal(state[0], x):
            self.reused_rows += n
            return state[2]
        head = None
        if state is not None and state[3] is not None and state[1] == params:
            old_x = state[0]
            if head_rows(old_x.shape[0]) == m and np.array_equal(old_x[:m], x[:m]):
                head = state[3]
        lower, new_head = training_factor(x, params, head)
        reused = m if head is not None else 0
        self.reused_rows += reused
        self.factored_rows += n - reused
        self._state = (x.copy(), params, lower, new_head)
        return lower
