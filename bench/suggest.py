"""Suggestion latency of GPBanditDesigner against Optuna's GPSampler, 4-D float space.

For each history size N: a long-lived designer is warmed up on N completed trials, then asked
for one suggestion at a time while one completed trial is appended per call (the steady state
of a service, where the Cholesky factor is extended and hyperparameters are refitted only on
the schedule). The refit cost is timed separately, and Optuna's GPSampler.ask() is timed on the
same data in the same run. Prints figures; asserts nothing.

    .venv/bin/python bench/suggest.py [--sizes 100 500 1000] [--calls 20]
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from typing import TypeVar

import numpy as np

from autorl.server.designers.base import Observation
from autorl.server.designers.gp import fit_params
from autorl.server.designers.gp_bandit import (
    GPBanditDesigner,
    fit_subset,
    refit_size,
    standardize,
)
from autorl.server.designers.space import FloatParam, SearchSpace

T = TypeVar("T")
DIM = 4
SPACE = SearchSpace(tuple(FloatParam(f"x{i}", 0.0, 1.0) for i in range(DIM)))


def objective(p: dict) -> float:
    """A smooth 4-D test function with one broad optimum (any would do for timing)."""
    x = np.array([p[f"x{i}"] for i in range(DIM)])
    return float(-np.sum((x - 0.3) ** 2) + 0.1 * np.sin(7.0 * x).sum())


def history(n: int, seed: int) -> list[Observation]:
    rng = np.random.default_rng(seed)
    out = []
    for u in rng.random((n, DIM)):
        p = SPACE.decode(u)
        out.append(Observation(p, objective(p)))
    return out


class Clock:
    """Wall and CPU time of the timed blocks, in milliseconds.

    CPU time is reported beside wall time because this machine is shared: on a loaded box the
    wall time of a single-threaded call grows with the load, its CPU time does not.
    """

    def __init__(self) -> None:
        self.wall: list[float] = []
        self.cpu: list[float] = []

    def time(self, fn: Callable[[], T]) -> T:
        w, c = time.perf_counter(), time.process_time()
        out = fn()
        self.wall.append((time.perf_counter() - w) * 1e3)
        self.cpu.append((time.process_time() - c) * 1e3)
        return out

    def p(self, q: float, cpu: bool = False) -> float:
        return float(np.percentile(self.cpu if cpu else self.wall, q))


def time_designer(n: int, calls: int) -> tuple[Clock, Clock, int]:
    """Cold first call, then `calls` steady-state calls appending one trial each."""
    completed = history(n, seed=n)
    designer = GPBanditDesigner(SPACE, goal="maximize", num_seed_trials=4, seed=0)
    rng = np.random.default_rng(0)
    cold, steady = Clock(), Clock()
    cold.time(lambda: designer.suggest(completed, [], 1, rng))
    fits_before = designer.stats.fits
    for _ in range(calls):
        (p,) = steady.time(lambda: designer.suggest(completed, [], 1, rng))
        completed.append(Observation(p, objective(p)))
    return cold, steady, designer.stats.fits - fits_before


def time_refit(n: int) -> tuple[Clock, int]:
    """One hyperparameter fit as the designer does it at n, and the gap to the next refit."""
    completed = history(n, seed=n)
    x = np.array([SPACE.encode(o.parameters) for o in completed])
    y = np.array([o.value for o in completed], dtype=float)
    idx = fit_subset(refit_size(n), 256)
    clock = Clock()
    clock.time(lambda: fit_params(x[idx], standardize(y[idx])))
    gap = next(m for m in range(n + 1, 10 * n + 2) if refit_size(m) == m) - refit_size(n)
    return clock, gap


def time_optuna(n: int, asks: int) -> Clock:
    """GPSampler.ask() with n completed trials told, appending each asked trial."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    dists: dict[str, optuna.distributions.BaseDistribution] = {
        f"x{i}": optuna.distributions.FloatDistribution(0.0, 1.0) for i in range(DIM)
    }
    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.GPSampler(seed=0))
    study.add_trials(
        [
            optuna.trial.create_trial(params=o.parameters, distributions=dists, value=o.value)
            for o in history(n, seed=n)
        ]
    )
    clock = Clock()
    for _ in range(asks):
        trial = clock.time(lambda: study.ask(dists))
        study.tell(trial, objective(trial.params))
    return clock


def limit_threads(threads: int) -> None:
    """One thread for BLAS, OpenMP and torch: the setting Optuna's GPSampler docs recommend."""
    if threads <= 0:
        return
    try:
        import torch

        torch.set_num_threads(threads)
    except ImportError:
        pass
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        print("threadpoolctl is not installed: BLAS threads left as they are")
        return
    threadpool_limits(threads)
    print(f"BLAS, OpenMP and torch threads limited to {threads}")


def row(label: str, values: list[str]) -> None:
    print(f"{label:<34}" + "".join(f"{v:>12}" for v in values))


def run(sizes: list[int], calls: int, optuna_asks: Callable[[int], int], with_optuna: bool) -> None:
    ours = {n: time_designer(n, calls) for n in sizes}
    refit = {n: time_refit(n) for n in sizes}
    row("completed trials", [str(n) for n in sizes])
    row("gp_bandit cold first call (ms)", [f"{ours[n][0].p(50):.1f}" for n in sizes])
    for label, q, cpu in [("p50", 50, False), ("p99", 99, False), ("p50 CPU", 50, True)]:
        row(
            f"gp_bandit {label}, {calls} calls (ms)", [f"{ours[n][1].p(q, cpu):.1f}" for n in sizes]
        )
    row("  refits within those calls", [str(ours[n][2]) for n in sizes])
    row("hyperparameter refit alone (ms)", [f"{refit[n][0].p(50):.1f}" for n in sizes])
    row("  trials until the next refit", [str(refit[n][1]) for n in sizes])
    row(
        "  refit amortized per trial (ms)",
        [f"{refit[n][0].p(50) / refit[n][1]:.1f}" for n in sizes],
    )
    if not with_optuna:
        return
    theirs = {n: time_optuna(n, optuna_asks(n)) for n in sizes}
    row("optuna GPSampler asks timed", [str(len(theirs[n].wall)) for n in sizes])
    row("optuna GPSampler ask p50 (ms)", [f"{theirs[n].p(50):.1f}" for n in sizes])
    row("optuna GPSampler ask p50 CPU (ms)", [f"{theirs[n].p(50, True):.1f}" for n in sizes])
    row(
        "ratio optuna / gp_bandit, p50",
        [f"{theirs[n].p(50) / ours[n][1].p(50):.1f}x" for n in sizes],
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 500, 1000])
    parser.add_argument("--calls", type=int, default=20, help="steady-state calls per size")
    parser.add_argument("--no-optuna", action="store_true", help="skip Optuna's GPSampler")
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="limit BLAS/OpenMP/torch threads (threadpoolctl; 0 leaves them alone). Default 1, "
        "as Optuna's GPSampler docs advise: these small solves gain nothing from threads on a "
        "shared 2-core machine and lose a lot to contention",
    )
    args = parser.parse_args()
    limit_threads(args.threads)
    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    # Optuna needs seconds per ask at 1000 trials: time a few asks there only.
    run(
        args.sizes,
        args.calls,
        lambda n: 10 if n <= 200 else 5 if n <= 600 else 3,
        not args.no_optuna,
    )


if __name__ == "__main__":
    main()
