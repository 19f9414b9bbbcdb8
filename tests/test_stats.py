"""experiments/stats.py: the tests and intervals a comparison prints, against values computed
independently here (closed forms, brute force, scipy's own functions)."""

from __future__ import annotations

import itertools
import math
import statistics

import numpy as np
import pytest
from scipy import stats as sp

from autorl.experiments import stats


def test_no_interval_below_three_values_and_why() -> None:
    assert stats.describe([1.0, 2.0])["ci"] is None
    assert "fewer than 3" in stats.describe([1.0, 2.0])["why_no_ci"]
    d = stats.describe([1.0, 2.0, 6.0])
    assert d["ci"] == pytest.approx(sp.t.ppf(0.975, 2) * statistics.stdev([1, 2, 6]) / math.sqrt(3))
    assert (d["median"], d["min"], d["max"]) == (2.0, 1.0, 6.0)


def test_the_exact_sign_flip_test_counts_every_assignment() -> None:
    xs = [1.5, -0.5, 2.0, 0.25, 3.0]
    brute = sum(
        abs(sum(s * x for s, x in zip(signs, xs, strict=True))) >= abs(sum(xs)) - 1e-12
        for signs in itertools.product((1, -1), repeat=len(xs))
    ) / 2 ** len(xs)
    out = stats.paired(xs)
    assert out["p_permutation"] == pytest.approx(brute)
    assert (out["wins"], out["losses"], out["ties"]) == (4, 1, 0)
    assert out["p_sign"] == pytest.approx(sp.binomtest(4, 5, 0.5).pvalue)
    se = statistics.stdev(xs) / math.sqrt(5)
    assert out["detectable"] == pytest.approx((sp.t.ppf(0.975, 4) + sp.t.ppf(0.8, 4)) * se)
    assert "boot_low" not in out  # a bootstrap of five values is no interval worth printing


def test_a_large_paired_sample_gets_a_bootstrap_interval() -> None:
    xs = list(np.random.default_rng(1).normal(1.0, 1.0, 30))
    out = stats.paired(xs)
    assert out["boot_low"] < statistics.fmean(xs) < out["boot_high"]
    assert "p_permutation" not in out  # 2^30 flips are not enumerated


def test_two_samples_give_a_reproducible_bootstrap_and_permutation_test() -> None:
    rng = np.random.default_rng(0)
    a, b = list(rng.normal(2.0, 1.0, 20)), list(rng.normal(0.0, 1.0, 25))
    out = stats.two_sample(a, b, threshold=1.0)
    assert out == stats.two_sample(a, b, threshold=1.0)  # fixed seeds: the same every time
    assert out["diff"] == pytest.approx(statistics.fmean(a) - statistics.fmean(b))
    assert out["ci_low"] < out["diff"] < out["ci_high"]
    assert out["p"] < 0.01  # two sd apart with 20 and 25 values
    welch = math.sqrt(np.var(a, ddof=1) / 20 + np.var(b, ddof=1) / 25)
    assert out["se"] == pytest.approx(welch)
    ka, kb = sum(x > 1.0 for x in a), sum(x > 1.0 for x in b)
    assert out["rate_diff"] == pytest.approx(ka / 20 - kb / 25)
    table = [[ka, 20 - ka], [kb, 25 - kb]]
    assert out["rate_p"] == pytest.approx(sp.fisher_exact(table).pvalue)
    same = stats.two_sample(a, a)
    assert same["diff"] == 0.0 and same["p"] > 0.9


def test_the_wilson_interval_of_a_rate() -> None:
    r = stats.rate([0.0, 6.0, 7.0, 1.0], 5.0)
    assert (r["k"], r["n"], r["rate"]) == (2, 4, 0.5)
    # the Wilson interval for 2 of 4 (closed form)
    assert (r["low"], r["high"]) == (
        pytest.approx(0.1500, abs=1e-4),
        pytest.approx(0.8500, abs=1e-4),
    )
    none = stats.rate([0.0] * 10, 5.0)
    assert none["low"] == 0.0 and 0.25 < none["high"] < 0.35
