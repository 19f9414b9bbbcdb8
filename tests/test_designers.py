"""The suggestion algorithms: pure functions of (space, history, rng), checked without a server.

Property tests draw random spaces (float, int, log and categorical parameters) and random
histories; the rest pins down the GP maths, the Sobol seed phase, batch spreading, the caches'
independence from call history, and the fit-failure fallbacks. Nothing here depends on timing or
on the processor: results of two paths are compared bit for bit only where both run the same
arithmetic, and scripts/test.sh runs this file again on another BLAS kernel to keep it so.
"""

from __future__ import annotations

import itertools
import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import scipy.stats
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from autorl.server.designers import gp
from autorl.server.designers.acquisition import BatchAcquisition, Snapper
from autorl.server.designers.base import Observation
from autorl.server.designers.gp_bandit import (
    GPBanditDesigner,
    half_rank_warp,
    refit_size,
    sobol_points,
)
from autorl.server.designers.random_search import RandomDesigner
from autorl.server.designers.registry import make_designer
from autorl.server.designers.space import (
    CategoricalParam,
    FloatParam,
    IntParam,
    SearchSpace,
    Value,
)


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    """Run this module with one BLAS thread, as the service should run its designers.

    The designers' linear algebra is many small solves; on a busy 2-core machine OpenBLAS's
    threads contend with everything else and make them ten times slower, not faster.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # the tests are only slower without it
        yield
        return
    with threadpool_limits(1, user_api="blas"):
        yield


PROPERTY = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# --- strategies ----------------------------------------------------------------------------


@st.composite
def parameters(draw: st.DrawFn, name: str):
    kind = draw(st.sampled_from(["float", "log_float", "int", "log_int", "categorical"]))
    if kind == "float":
        lo = draw(st.floats(-1e3, 1e3))
        return FloatParam(name, lo, lo + draw(st.floats(0.0, 1e3)))
    if kind == "log_float":
        lo = draw(st.floats(1e-6, 1e2))
        return FloatParam(name, lo, lo * draw(st.floats(1.0, 1e6)), "log")
    if kind == "int":
        lo = draw(st.integers(-50, 50))
        return IntParam(name, lo, lo + draw(st.integers(0, 30)))
    if kind == "log_int":
        lo = draw(st.integers(1, 20))
        return IntParam(name, lo, lo + draw(st.integers(0, 2000)), "log")
    values = draw(
        st.lists(st.text("abcxyz", min_size=1, max_size=3), min_size=1, max_size=4, unique=True)
    )
    return CategoricalParam(name, tuple(values))


@st.composite
def spaces(draw: st.DrawFn) -> SearchSpace:
    n = draw(st.integers(1, 4))
    return SearchSpace(tuple(draw(parameters(f"p{i}")) for i in range(n)))


def random_assignments(space: SearchSpace, n: int, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [space.decode(u) for u in rng.random((n, space.dim))]


@st.composite
def studies(draw: st.DrawFn):
    """A space, a history (some infeasible), pending trials and a request."""
    space = draw(spaces())
    seed = draw(st.integers(0, 2**16))
    n_done = draw(st.integers(0, 14))
    values = draw(
        st.lists(st.one_of(st.none(), st.floats(-1e6, 1e6)), min_size=n_done, max_size=n_done)
    )
    completed = [
        Observation(p, v)
        for p, v in zip(random_assignments(space, n_done, seed), values, strict=True)
    ]
    pending = random_assignments(space, draw(st.integers(0, 3)), seed + 1)
    request = {
        "count": draw(st.integers(1, 4)),
        "goal": draw(st.sampled_from(["maximize", "minimize"])),
        "num_seed_trials": draw(st.integers(0, 5)),
        "rng_seed": draw(st.integers(0, 2**16)),
    }
    return space, completed, pending, request


def gp_designer(space: SearchSpace, request: dict) -> GPBanditDesigner:
    return GPBanditDesigner(
        space, goal=request["goal"], num_seed_trials=request["num_seed_trials"], seed=7
    )


def float_space(dim: int) -> SearchSpace:
    return SearchSpace(tuple(FloatParam(f"x{i}", 0.0, 1.0) for i in range(dim)))


def encoded(space: SearchSpace, assignments: list[dict]) -> np.ndarray:
    return np.array([space.encode(a) for a in assignments])


def min_pairwise_distance(points: np.ndarray) -> float:
    d = np.sqrt(((points[:, None, :] - points[None, :, :]) ** 2).sum(-1))
    return float(d[np.triu_indices(len(points), 1)].min())


def smooth(p: dict) -> float:
    x = np.array([p[k] for k in sorted(p)])
    return float(np.sin(3.0 * x).sum() - ((x - 0.6) ** 2).sum())


def history(space: SearchSpace, n: int, seed: int, f=smooth) -> list[Observation]:
    return [Observation(p, f(p)) for p in random_assignments(space, n, seed)]


# --- the space -----------------------------------------------------------------------------


@PROPERTY
@given(spaces(), st.integers(0, 2**16))
def test_decode_encode_round_trip(space: SearchSpace, seed: int) -> None:
    for a in random_assignments(space, 5, seed):
        assert space.check(a) == a
        back = space.decode(space.encode(a))
        for p in space.parameters:
            if isinstance(p, FloatParam):
                assert math.isclose(
                    float(back[p.name]), float(a[p.name]), rel_tol=1e-9, abs_tol=1e-9
                )
            else:
                assert back[p.name] == a[p.name]


@PROPERTY
@given(spaces(), st.integers(0, 2**16))
def test_snapper_lands_where_decode_does(space: SearchSpace, seed: int) -> None:
    """A snapped candidate is scored at the encoding of the assignment it decodes to."""
    u = np.random.default_rng(seed).random((8, space.dim))
    snapper = Snapper(space)
    snapped = snapper(u)
    # floats stay as they are (a narrow float's encoding round trip is only float-accurate)
    discrete = ~snapper.continuous
    for raw, snap in zip(u, snapped, strict=True):
        assert space.decode(snap) == space.decode(raw)
        back = space.encode(space.decode(raw))
        np.testing.assert_allclose(back[discrete], snap[discrete], atol=1e-9)
        np.testing.assert_array_equal(snap[~discrete], raw[~discrete])


# --- properties of both designers ----------------------------------------------------------


@PROPERTY
@given(studies())
def test_gp_bandit_suggestions_are_valid_and_reproducible(study) -> None:
    space, completed, pending, request = study
    count = request["count"]
    first = gp_designer(space, request).suggest(
        completed, pending, count, np.random.default_rng(request["rng_seed"])
    )
    again = gp_designer(space, request).suggest(
        completed, pending, count, np.random.default_rng(request["rng_seed"])
    )
    assert len(first) == count
    for a in first:
        assert space.check(a) == a
    assert first == again


@PROPERTY
@given(studies())
def test_random_suggestions_are_valid_and_reproducible(study) -> None:
    space, completed, pending, request = study
    count = request["count"]
    draws = [
        RandomDesigner(space, seed=1).suggest(
            completed, pending, count, np.random.default_rng(request["rng_seed"])
        )
        for _ in range(2)
    ]
    assert len(draws[0]) == count
    assert all(space.check(a) == a for a in draws[0])
    assert draws[0] == draws[1]


def test_make_designer_builds_both_and_rejects_others() -> None:
    space = float_space(2)
    assert isinstance(
        make_designer("random", space, goal="maximize", parallel_trials=3, seed=0), RandomDesigner
    )
    designer = make_designer("gp_bandit", space, goal="minimize", parallel_trials=3, seed=5)
    assert isinstance(designer, GPBanditDesigner)
    assert (designer.num_seed_trials, designer.seed, designer.goal) == (3, 5, "minimize")
    with pytest.raises(ValueError, match="unknown algorithm"):
        make_designer("cma", space, goal="maximize", parallel_trials=3, seed=0)


def test_zero_count_and_empty_space() -> None:
    designer = GPBanditDesigner(float_space(2), seed=0)
    assert designer.suggest([], [], 0, np.random.default_rng(0)) == []
    empty = GPBanditDesigner(SearchSpace(()), seed=0)
    assert empty.suggest([], [], 2, np.random.default_rng(0)) == [{}, {}]


# --- the Sobol seed phase ------------------------------------------------------------------


def test_seed_phase_is_the_sobol_sequence_however_it_is_asked_for() -> None:
    space = float_space(3)
    n = 8
    designer = GPBanditDesigner(space, num_seed_trials=n, seed=11)
    rng = np.random.default_rng(0)
    at_once = designer.suggest([], [], n, rng)
    one_by_one: list[dict] = []
    for _ in range(n):
        one_by_one += GPBanditDesigner(space, num_seed_trials=n, seed=11).suggest(
            [], one_by_one, 1, np.random.default_rng(len(one_by_one))
        )
    # completed trials use up seed indices exactly as pending ones do
    done = [Observation(a, 0.0) for a in at_once[:3]]
    mixed = at_once[:3] + designer.suggest(done, at_once[3:5], 3, rng)
    assert at_once == one_by_one
    assert mixed[:3] + at_once[5:] == at_once[:3] + at_once[5:]
    np.testing.assert_allclose(encoded(space, at_once), sobol_points(3, 11, 0, n), atol=1e-12)
    other_seed = GPBanditDesigner(space, num_seed_trials=n, seed=12).suggest([], [], n, rng)
    assert other_seed != at_once


def test_seed_phase_fills_the_space_better_than_random() -> None:
    n, dim = 16, 2
    sobol = sobol_points(dim, 3, 0, n)
    rng = np.random.default_rng(0)
    random_discrepancies = [scipy.stats.qmc.discrepancy(rng.random((n, dim))) for _ in range(20)]
    assert scipy.stats.qmc.discrepancy(sobol) < np.percentile(random_discrepancies, 10)


def test_sobol_points_are_one_sequence() -> None:
    whole = sobol_points(4, 9, 0, 20)
    np.testing.assert_array_equal(whole[5:12], sobol_points(4, 9, 5, 7))
    np.testing.assert_array_equal(whole[:3], sobol_points(4, 9, 0, 3))
    assert sobol_points(4, 9, 3, 0).shape == (0, 4)


def test_seeds_continue_when_no_model_can_be_fitted() -> None:
    """Past the seed phase with fewer than two feasible results, the Sobol sequence goes on."""
    space = float_space(2)
    designer = GPBanditDesigner(space, num_seed_trials=2, seed=4)
    done = [Observation(a, None) for a in designer.suggest([], [], 2, np.random.default_rng(0))]
    more = designer.suggest(done, [], 3, np.random.default_rng(0))
    np.testing.assert_allclose(encoded(space, more), sobol_points(2, 4, 2, 3), atol=1e-12)
    assert designer.stats.extra["quasi_random_fallbacks"] == 3


# --- the GP phase --------------------------------------------------------------------------


def test_minimize_and_maximize_go_opposite_ways() -> None:
    space = float_space(1)
    done = [Observation({"x0": x}, (x - 0.3) ** 2) for x in np.linspace(0.0, 1.0, 21)]
    low = GPBanditDesigner(space, goal="minimize", num_seed_trials=0, seed=0)
    high = GPBanditDesigner(space, goal="maximize", num_seed_trials=0, seed=0)
    (best_low,) = low.suggest(done, [], 1, np.random.default_rng(0))
    (best_high,) = high.suggest(done, [], 1, np.random.default_rng(0))
    assert abs(float(best_low["x0"]) - 0.3) < 0.1
    assert float(best_high["x0"]) > 0.8


def test_gp_bandit_beats_random_on_a_smooth_function() -> None:
    space = float_space(2)

    def run(designer, seed: int) -> float:
        rng, done = np.random.default_rng(seed), list[Observation]()
        while len(done) < 24:
            done += [Observation(p, smooth(p)) for p in designer.suggest(done, [], 4, rng)]
        return max(o.value for o in done if o.value is not None)

    gp_best = [run(GPBanditDesigner(space, num_seed_trials=4, seed=s), s) for s in range(3)]
    random_best = [run(RandomDesigner(space, seed=s), s) for s in range(3)]
    assert np.mean(gp_best) > np.mean(random_best)


def test_infeasible_and_non_finite_results_do_not_break_the_fit() -> None:
    space = SearchSpace(
        (
            FloatParam("lr", 1e-5, 1e-1, "log"),
            IntParam("n", 1, 8),
            CategoricalParam("c", ("a", "b")),
        )
    )
    good = history(space, 12, seed=1, f=lambda p: -((math.log10(p["lr"]) + 3) ** 2) - p["n"])
    bad = [Observation(p, None) for p in random_assignments(space, 6, seed=2)]
    odd = [
        Observation(p, v)
        for p, v in zip(random_assignments(space, 2, 3), [math.nan, math.inf], strict=True)
    ]
    designer = GPBanditDesigner(space, num_seed_trials=2, seed=0)
    out = designer.suggest(good + bad + odd, [], 4, np.random.default_rng(0))
    assert len(out) == 4 and all(space.check(a) == a for a in out)
    all_bad = designer.suggest(bad, [], 2, np.random.default_rng(0))
    assert all(space.check(a) == a for a in all_bad)


def test_constant_values_are_a_counted_fit_failure_with_a_fallback() -> None:
    space = float_space(2)
    done = [Observation(p, 1.0) for p in random_assignments(space, 10, seed=0)]
    designer = GPBanditDesigner(space, num_seed_trials=2, seed=0)
    out = designer.suggest(done, [], 4, np.random.default_rng(0))
    assert designer.stats.fit_failures >= 1
    assert designer.stats.fits >= designer.stats.fit_failures
    assert all(space.check(a) == a for a in out)
    # with nothing to exploit the batch explores: it does not repeat itself
    assert min_pairwise_distance(encoded(space, out)) > 0.05


def test_duplicated_points_do_not_break_the_fit() -> None:
    space = float_space(2)
    point: dict[str, Value] = {"x0": 0.25, "x1": 0.75}
    done = [Observation(point, v) for v in (0.0, 0.1, -0.1, 0.05)] + history(space, 4, seed=3)
    designer = GPBanditDesigner(space, num_seed_trials=0, seed=0)
    out = designer.suggest(done * 3, [point] * 3, 3, np.random.default_rng(0))
    assert len(out) == 3 and all(space.check(a) == a for a in out)


def test_gp_fit_rejects_degenerate_data() -> None:
    x = np.random.default_rng(0).random((6, 2))
    with pytest.raises(gp.GPFitError):
        gp.fit_params(x, np.zeros(6))
    with pytest.raises(gp.GPFitError):
        gp.fit_params(x[:1], np.ones(1))
    with pytest.raises(gp.GPFitError):
        gp.fit_params(x, np.array([0.0, 1.0, np.nan, 0.0, 1.0, 2.0]))


# --- batch spreading -----------------------------------------------------------------------


def test_batches_spread_out_however_they_are_asked_for() -> None:
    space = float_space(2)
    done = history(space, 12, seed=5)

    def designer() -> GPBanditDesigner:
        return GPBanditDesigner(space, num_seed_trials=0, seed=0)

    at_once = designer().suggest(done, [], 10, np.random.default_rng(0))
    one_by_one: list[dict] = []
    for i in range(10):
        one_by_one += designer().suggest(done, one_by_one, 1, np.random.default_rng(i))
    # plain UCB: the same question ten times, without the pending points, collapses
    plain = [designer().suggest(done, [], 1, np.random.default_rng(i))[0] for i in range(10)]
    collapsed = min_pairwise_distance(encoded(space, plain))
    for batch in (at_once, one_by_one):
        spread = min_pairwise_distance(encoded(space, batch))
        assert spread > 0.05
        assert spread > 20 * collapsed


# --- reproducibility with caches -----------------------------------------------------------


def mixed(p: dict[str, Value]) -> float:
    """An objective over a float, a log-scaled float and an integer."""
    return float(p["a"]) - abs(math.log10(float(p["b"])) + 1) + 0.1 * float(p["c"])


def test_long_lived_and_fresh_designers_agree() -> None:
    """Caches are keyed on data, so call history does not change the answers, to the last bit.

    Exact equality on purpose: both designers run the same arithmetic on the same bits, on any
    processor, so any tolerance here would hide a cache that depends on the call history (the
    factor grown row by row did, and passed with 1e-6 on one processor and not on another).
    The history passes FACTOR_BLOCK trials, so a reused head and a new one are both exercised.
    """
    space = SearchSpace(
        (FloatParam("a", 0.0, 1.0), FloatParam("b", 1e-3, 1.0, "log"), IntParam("c", 0, 4))
    )
    long_lived = GPBanditDesigner(space, num_seed_trials=4, seed=3)
    done = history(space, 4, seed=0, f=mixed)
    for step in range(gp.FACTOR_BLOCK + 4):
        rng_seed = 100 + step
        ours = long_lived.suggest(done, [], 1, np.random.default_rng(rng_seed))
        fresh = GPBanditDesigner(space, num_seed_trials=4, seed=3).suggest(
            done, [], 1, np.random.default_rng(rng_seed)
        )
        assert ours == fresh
        p = ours[0]
        done.append(Observation(p, mixed(p)))
    assert long_lived.stats.extra["factor_rows_reused"] > 0
    assert long_lived.stats.fits < gp.FACTOR_BLOCK + 4


def test_one_designer_serves_concurrent_calls() -> None:
    space = float_space(3)
    shared = GPBanditDesigner(space, num_seed_trials=2, seed=1)
    # prefixes of one history, on both sides of FACTOR_BLOCK: the threads hand heads on
    whole = history(space, 40, seed=0)
    histories = [whole[:n] for n in (20, 31, 33, 34, 37, 40)]

    def ask(done: list[Observation]) -> np.ndarray:
        return encoded(space, shared.suggest(done, [], 2, np.random.default_rng(len(done))))

    with ThreadPoolExecutor(max_workers=3) as pool:
        answers = list(pool.map(ask, histories * 2))
    for done, answer in zip(histories * 2, answers, strict=True):
        fresh = GPBanditDesigner(space, num_seed_trials=2, seed=1)
        expected = encoded(space, fresh.suggest(done, [], 2, np.random.default_rng(len(done))))
        np.testing.assert_array_equal(answer, expected)  # whichever thread's memo came first


def test_refit_schedule_is_a_function_of_n() -> None:
    sizes = [refit_size(n) for n in range(1, 2000)]
    assert sizes[:16] == list(range(1, 17))
    assert all(s <= n for n, s in zip(range(1, 2000), sizes, strict=True))
    assert all(a <= b for a, b in itertools.pairwise(sizes))
    assert len(set(sizes)) < 60  # geometric: a few dozen refits over two thousand trials
    assert refit_size(1000) >= 1000 / 1.15


# --- GP maths ------------------------------------------------------------------------------


def test_posterior_interpolates_with_tiny_noise() -> None:
    rng = np.random.default_rng(0)
    x = rng.random((15, 3))
    y = np.sin(4 * x).sum(1)
    params = gp.GPParams((math.log(0.5),) * 3, 0.0, math.log(1e-8))
    lower = gp.cholesky(gp.kernel(x, x, params) + params.noise_variance * np.eye(15))
    mean, var = gp.Posterior(x, y, params, lower).predict(x)
    np.testing.assert_allclose(mean, y, atol=1e-4)
    assert var.max() < 1e-6
    _, far_var = gp.Posterior(x, y, params, lower).predict(np.full((1, 3), 10.0))
    assert far_var[0] == pytest.approx(params.signal_variance)


def test_log_likelihood_gradient_matches_finite_differences() -> None:
    rng = np.random.default_rng(1)
    x, y = rng.random((20, 3)), rng.standard_normal(20)
    theta = np.array([math.log(0.3), math.log(0.6), math.log(1.2), 0.3, math.log(1e-2)])
    _, grad = gp.neg_log_posterior(gp.GPParams.from_theta(theta), x, y)
    eps = 1e-6
    numeric = [
        (
            gp.neg_log_posterior(gp.GPParams.from_theta(theta + eps * e), x, y)[0]
            - gp.neg_log_posterior(gp.GPParams.from_theta(theta - eps * e), x, y)[0]
        )
        / (2 * eps)
        for e in np.eye(5)
    ]
    np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-6)


def test_fit_recovers_a_short_and_a_long_length_scale() -> None:
    rng = np.random.default_rng(2)
    x = rng.random((80, 2))
    y = scipy.stats.zscore(np.sin(12 * x[:, 0]) + 0.2 * x[:, 1])
    params = gp.fit_params(x, y)
    short, long = params.lengthscales
    assert short < 0.5 < long


def test_memoized_factors_are_a_fresh_one_to_the_last_bit() -> None:
    """However the memo got there, the factor is the same bits as a fresh memo's.

    Bit for bit, not within a tolerance: the acquisition's climb amplifies a last-bit difference
    into a different suggestion, so this is what keeps long-lived and fresh designers equal.
    """
    rng = np.random.default_rng(3)
    x = rng.random((100, 3))
    params = gp.GPParams.default(3)

    def fresh(rows: np.ndarray) -> np.ndarray:
        return gp.FactorMemo().factor(rows, params)

    memo = gp.FactorMemo()
    for n in [*range(1, 70), 69, 100, 40, 75]:  # grown one row at a time, repeated, jumps, back
        lower = memo.factor(x[:n], params)
        np.testing.assert_array_equal(lower, fresh(x[:n]))
    assert memo.reused_rows > 32 * 30  # the heads were reused, not refactored
    k = gp.kernel(x[:75], x[:75], params) + params.noise_variance * np.eye(75)
    np.testing.assert_allclose(lower @ lower.T, k, atol=1e-12)
    changed = x[:75].copy()
    changed[50] += 0.01  # a change in the tail keeps the head; one in the head does not
    np.testing.assert_array_equal(memo.factor(changed, params), fresh(changed))
    changed[10] += 0.01
    np.testing.assert_array_equal(memo.factor(changed, params), fresh(changed))
    other = gp.GPParams((math.log(0.2),) * 3, 0.0, math.log(1e-4))
    np.testing.assert_array_equal(
        memo.factor(changed, other), gp.FactorMemo().factor(changed, other)
    )


def test_conditioning_on_pending_points_matches_refactoring() -> None:
    """Pending points shrink the variance exactly as observing them would; the mean stays."""
    rng = np.random.default_rng(4)
    x, y, pend, cands = (
        rng.random((20, 2)),
        rng.standard_normal(20),
        rng.random((3, 2)),
        rng.random((50, 2)),
    )
    params = gp.GPParams((math.log(0.3),) * 2, 0.0, math.log(1e-3))
    noise = params.noise_variance
    post = gp.Posterior(x, y, params, gp.cholesky(gp.kernel(x, x, params) + noise * np.eye(20)))
    acq = BatchAcquisition(post, 1.8, cands)
    acq.condition_on(pend[:1])
    acq.condition_on(pend[1:])
    both = np.vstack([x, pend])
    lower = gp.cholesky(gp.kernel(both, both, params) + noise * np.eye(23))
    _, var = gp.Posterior(both, np.zeros(23), params, lower).predict(cands)
    mean, _ = post.predict(cands)
    np.testing.assert_allclose(acq.var, var, atol=1e-9)
    np.testing.assert_allclose(acq.mean, mean, atol=1e-12)
    for mode in ("ucb", "pe"):
        value, _ = acq.value_and_grad(cands[:5], mode)
        np.testing.assert_allclose(value, acq.scores(mode)[:5], atol=1e-7)


@pytest.mark.parametrize("mode", ["ucb", "pe"])
def test_acquisition_gradient_matches_finite_differences(mode: str) -> None:
    rng = np.random.default_rng(5)
    x, y = rng.random((25, 3)), rng.standard_normal(25)
    params = gp.GPParams((math.log(0.4),) * 3, 0.0, math.log(1e-3))
    lower = gp.cholesky(gp.kernel(x, x, params) + params.noise_variance * np.eye(25))
    acq = BatchAcquisition(gp.Posterior(x, y, params, lower), 1.8, rng.random((10, 3)))
    acq.condition_on(rng.random((2, 3)))
    acq.threshold = -0.5  # some points inside the explored region, some outside
    z = rng.random((6, 3))
    _, grad = acq.value_and_grad(z, mode)  # type: ignore[arg-type]
    eps = 1e-6
    numeric = np.zeros_like(z)
    for k, j in np.ndindex(*z.shape):
        step = np.zeros_like(z)
        step[k, j] = eps
        up = acq.value_and_grad(z + step, mode)[0][k]  # type: ignore[arg-type]
        down = acq.value_and_grad(z - step, mode)[0][k]  # type: ignore[arg-type]
        numeric[k, j] = (up - down) / (2 * eps)
    np.testing.assert_allclose(grad, numeric, atol=1e-5)


def test_half_rank_warp_keeps_order_and_tames_outliers() -> None:
    y = np.array([1.0, 0.9, 0.8, 0.7, -1e6, 0.5, -3.0])
    warped = half_rank_warp(y)
    assert np.array_equal(np.argsort(warped), np.argsort(y))
    good = y >= np.median(y)
    np.testing.assert_array_equal(warped[good], y[good])
    assert warped.min() > -5.0
