"""The statistics of a comparison, with the unit and the sample size stated (issue 21).

RL outcomes at a laptop budget are few and far from normal (Hopper either learns to hop on a
seed or does not), so:

- an interval needs n >= 3 (with two values the t quantile is 12.7 and the interval says
  nothing); below that the result says why there is none;
- small paired samples (runs of an experiment, n < 10) get an exact sign-flip permutation test
  and a sign test (scipy.stats.binomtest on wins against losses, ties left out) beside the
  t interval; large ones a bootstrap interval (scipy.stats.bootstrap, BCa);
- two independent samples (a configuration's seeds against the hand-tuned pool) get a bootstrap
  interval of the difference in means and a permutation test (scipy.stats.permutation_test),
  and a threshold rate ("hops") compared with Fisher's exact test;
- every difference carries the smallest effect the sample could detect at 80% power
  (two-sided 5%): (t_{0.975, df} + t_{0.8, df}) times its standard error, from the observed
  spread. It says how large a true difference would have to be for this run to see it.

Pure functions of lists of floats; scipy is imported where used (the `report` extra). Every
random resampling takes a fixed seed, so a report is reproducible.
"""

from __future__ import annotations

import itertools
import math
import statistics
from collections.abc import Sequence
from typing import Any

__all__ = [
    "MIN_N_FOR_INTERVAL",
    "describe",
    "detectable_effect",
    "paired",
    "rate",
    "two_sample",
]

MIN_N_FOR_INTERVAL = 3
_EXACT_UP_TO = 16  # sign flips enumerated exactly up to 2**16 assignments
_RESAMPLES = 9999
LEVEL = 0.95
POWER = 0.8

NO_INTERVAL = f"no interval with fewer than {MIN_N_FOR_INTERVAL} values"


def _t(q: float, df: float) -> float:
    from scipy.stats import t

    return float(t.ppf(q, df))


def detectable_effect(se: float | None, df: float | None) -> float | None:
    """The smallest true difference a two-sided 5% test finds with 80% power, for a difference
    whose standard error is `se` with `df` degrees of freedom."""
    if se is None or df is None or df < 1 or not math.isfinite(se):
        return None
    return (_t(0.5 + LEVEL / 2, df) + _t(POWER, df)) * se


def describe(values: Sequence[float]) -> dict[str, Any]:
    """n, mean, median, sd, min, max and a t interval of the mean (half-width `ci`)."""
    xs = [float(v) for v in values]
    n = len(xs)
    out: dict[str, Any] = {"n": n, "mean": None, "median": None, "std": None, "ci": None}
    if n == 0:
        return out
    out.update(mean=statistics.fmean(xs), median=statistics.median(xs), min=min(xs), max=max(xs))
    if n >= 2:
        out["std"] = statistics.stdev(xs)
    if n >= MIN_N_FOR_INTERVAL:
        out["ci"] = _t(0.5 + LEVEL / 2, n - 1) * out["std"] / math.sqrt(n)
    else:
        out["why_no_ci"] = NO_INTERVAL
    return out


def rate(values: Sequence[float], threshold: float) -> dict[str, Any]:
    """How many values exceed `threshold`, with a Wilson 95% interval of the rate."""
    n = len(values)
    k = sum(1 for v in values if v > threshold)
    if n == 0:
        return {"k": 0, "n": 0, "rate": None, "low": None, "high": None}
    z = 1.959963984540054
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return {
        "k": k,
        "n": n,
        "rate": p,
        "low": max(0.0, centre - half),
        "high": min(1.0, centre + half),
    }


def _mean_diff(x: Sequence[float], y: Sequence[float], axis: int = -1) -> Any:
    import numpy as np

    return np.mean(x, axis=axis) - np.mean(y, axis=axis)


def two_sample(
    a: Sequence[float], b: Sequence[float], *, threshold: float | None = None, seed: int = 0
) -> dict[str, Any]:
    """a - b for independent samples: the difference in means with a bootstrap BCa interval,
    a two-sided permutation test, Welch's standard error and the detectable effect; with a
    threshold, the difference in rates and Fisher's exact test."""
    import numpy as np
    from scipy import stats

    xa, xb = np.asarray(a, float), np.asarray(b, float)
    out: dict[str, Any] = {"n_a": len(xa), "n_b": len(xb), "diff": None}
    if len(xa) == 0 or len(xb) == 0:
        return out
    out["diff"] = float(xa.mean() - xb.mean())
    out["median_diff"] = float(np.median(xa) - np.median(xb))
    if len(xa) < MIN_N_FOR_INTERVAL or len(xb) < MIN_N_FOR_INTERVAL:
        out["why_no_ci"] = NO_INTERVAL + " on either side"
        return out
    va, vb = xa.var(ddof=1) / len(xa), xb.var(ddof=1) / len(xb)
    se = math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / (len(xa) - 1) + vb**2 / (len(xb) - 1)) if se > 0 else None
    out["se"] = se
    out["detectable"] = detectable_effect(se, df)
    rng = np.random.default_rng(seed)
    boot = stats.bootstrap(
        (xa, xb), _mean_diff, n_resamples=_RESAMPLES, method="BCa", random_state=rng
    )
    out["ci_low"] = float(boot.confidence_interval.low)
    out["ci_high"] = float(boot.confidence_interval.high)
    perm = stats.permutation_test(
        (xa, xb),
        _mean_diff,
        permutation_type="independent",
        n_resamples=_RESAMPLES,
        alternative="two-sided",
        random_state=np.random.default_rng(seed),
    )
    out["p"] = float(perm.pvalue)
    if threshold is not None:
        ka, kb = int((xa > threshold).sum()), int((xb > threshold).sum())
        table = [[ka, len(xa) - ka], [kb, len(xb) - kb]]
        out["rate_diff"] = ka / len(xa) - kb / len(xb)
        out["rate_p"] = float(stats.fisher_exact(table).pvalue)
    return out


def paired(diffs: Sequence[float], *, seed: int = 0) -> dict[str, Any]:
    """Paired differences (one per unit, e.g. one per run of an experiment): mean, wins /
    losses / ties, a t interval (n >= 3), for n >= 10 a bootstrap interval, an exact sign-flip
    permutation test of the mean (n <= 16), a sign test, and the detectable effect."""
    xs = [float(d) for d in diffs]
    n = len(xs)
    out: dict[str, Any] = {
        "n": n,
        "mean": statistics.fmean(xs) if xs else None,
        "wins": sum(d > 0 for d in xs),
        "losses": sum(d < 0 for d in xs),
        "ties": sum(d == 0 for d in xs),
        "ci": None,
    }
    if n >= 2:
        sd = statistics.stdev(xs)
        out["std"] = sd
        out["detectable"] = detectable_effect(sd / math.sqrt(n), n - 1)
    if n >= MIN_N_FOR_INTERVAL:
        out["ci"] = _t(0.5 + LEVEL / 2, n - 1) * out["std"] / math.sqrt(n)
    else:
        out["why_no_ci"] = NO_INTERVAL
    if n >= 10:
        import numpy as np
        from scipy import stats

        boot = stats.bootstrap(
            (np.asarray(xs),),
            np.mean,
            n_resamples=_RESAMPLES,
            method="BCa",
            random_state=np.random.default_rng(seed),
        )
        out["boot_low"] = float(boot.confidence_interval.low)
        out["boot_high"] = float(boot.confidence_interval.high)
    if 1 <= n <= _EXACT_UP_TO:
        out["p_permutation"] = _sign_flip_p(xs)
    decided = out["wins"] + out["losses"]
    if decided:
        from scipy.stats import binomtest

        out["p_sign"] = float(binomtest(out["wins"], decided, 0.5).pvalue)
    return out


def _sign_flip_p(xs: Sequence[float]) -> float:
    """Two-sided exact p of the mean under H0 (each difference's sign is a coin flip): the share
    of the 2^n sign assignments whose |mean| is at least the observed one."""
    observed = abs(math.fsum(xs))
    tolerance = 1e-12 * (1 + observed)
    hits = sum(
        1
        for signs in itertools.product((1, -1), repeat=len(xs))
        if abs(math.fsum(s * x for s, x in zip(signs, xs, strict=True))) >= observed - tolerance
    )
    return hits / 2 ** len(xs)
