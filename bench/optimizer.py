"""Optimizer quality: simple regret after N evaluations, batches of 4, over several seeds.

Compares gp_bandit (GPBanditDesigner, as make_designer builds it for a study whose
parallel_trials is the batch size), random search, Optuna's TPESampler and Optuna's GPSampler
on standard test functions. Each round asks for a whole batch before any of it is evaluated
(Optuna sees the batch as running trials), then tells all of it. Prints mean +- std of the
simple regret (best value found minus the known minimum); asserts nothing.

    .venv/bin/python bench/optimizer.py [--quick] [--seeds 10] [--functions branin quad4]
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from suggest import limit_threads  # bench/ is on sys.path when run as a script

from autorl.server.designers.base import Observation
from autorl.server.designers.registry import make_designer
from autorl.server.designers.space import FloatParam, SearchSpace

Params = dict[str, float]


@dataclass(frozen=True)
class Problem:
    name: str
    bounds: tuple[tuple[float, float], ...]
    f: Callable[[np.ndarray], float]
    minimum: float
    budget: int

    @property
    def space(self) -> SearchSpace:
        return SearchSpace(
            tuple(FloatParam(f"x{i}", lo, hi) for i, (lo, hi) in enumerate(self.bounds))
        )

    def __call__(self, p: Params) -> float:
        return self.f(np.array([p[f"x{i}"] for i in range(len(self.bounds))]))


def branin(x: np.ndarray) -> float:
    b, c, t = 5.1 / (4 * math.pi**2), 5 / math.pi, 1 / (8 * math.pi)
    return float((x[1] - b * x[0] ** 2 + c * x[0] - 6) ** 2 + 10 * (1 - t) * math.cos(x[0]) + 10)


_H6_A = np.array(
    [
        [10, 3, 17, 3.5, 1.7, 8],
        [0.05, 10, 17, 0.1, 8, 14],
        [3, 3.5, 1.7, 10, 17, 8],
        [17, 8, 0.05, 10, 0.1, 14],
    ]
)
_H6_P = 1e-4 * np.array(
    [
        [1312, 1696, 5569, 124, 8283, 5886],
        [2329, 4135, 8307, 3736, 1004, 9991],
        [2348, 1451, 3522, 2883, 3047, 6650],
        [4047, 8828, 8732, 5743, 1091, 381],
    ]
)
_H6_ALPHA = np.array([1.0, 1.2, 3.0, 3.2])


def hartmann6(x: np.ndarray) -> float:
    return float(-_H6_ALPHA @ np.exp(-(_H6_A * (x - _H6_P) ** 2).sum(1)))


_Q_CENTER = np.array([1.5, -2.0, 0.5, 3.0])
_Q_WEIGHTS = np.array([1.0, 2.0, 4.0, 8.0])


def quad4(x: np.ndarray) -> float:
    """An ill-scaled 4-D quadratic whose minimum is off the centre of the box."""
    return float(_Q_WEIGHTS @ (x - _Q_CENTER) ** 2)


def rosenbrock4(x: np.ndarray) -> float:
    return float(np.sum(100 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2))


PROBLEMS = {
    "branin": Problem("branin", ((-5.0, 10.0), (0.0, 15.0)), branin, 0.397887357729738, 40),
    "hartmann6": Problem("hartmann6", ((0.0, 1.0),) * 6, hartmann6, -3.32236801141551, 60),
    "quad4": Problem("quad4", ((-5.0, 5.0),) * 4, quad4, 0.0, 60),
    "rosenbrock4": Problem("rosenbrock4", ((-2.0, 2.0),) * 4, rosenbrock4, 0.0, 60),
}


def run_designer(algorithm: str, problem: Problem, seed: int, batch: int) -> float:
    space = problem.space
    designer = make_designer(algorithm, space, goal="minimize", parallel_trials=batch, seed=seed)
    rng = np.random.default_rng(seed)
    completed: list[Observation] = []
    while len(completed) < problem.budget:
        count = min(batch, problem.budget - len(completed))
        for p in designer.suggest(completed, [], count, rng):
            completed.append(Observation(space.check(p), problem(p)))  # type: ignore[arg-type]
    return min(o.value for o in completed if o.value is not None)


def run_optuna(kind: str, problem: Problem, seed: int, batch: int) -> float:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    sampler = (
        optuna.samplers.GPSampler(seed=seed)
        if kind == "gp"
        else optuna.samplers.TPESampler(seed=seed)
    )
    study = optuna.create_study(direction="minimize", sampler=sampler)
    dists: dict[str, optuna.distributions.BaseDistribution] = {
        f"x{i}": optuna.distributions.FloatDistribution(lo, hi)
        for i, (lo, hi) in enumerate(problem.bounds)
    }
    told = 0
    while told < problem.budget:
        trials = [study.ask(dists) for _ in range(min(batch, problem.budget - told))]
        for trial in trials:
            study.tell(trial, problem(trial.params))
        told += len(trials)
    return float(study.best_value)


METHODS: dict[str, Callable[[Problem, int, int], float]] = {
    "gp_bandit": lambda pr, s, b: run_designer("gp_bandit", pr, s, b),
    "random": lambda pr, s, b: run_designer("random", pr, s, b),
    "optuna_tpe": lambda pr, s, b: run_optuna("tpe", pr, s, b),
    "optuna_gp": lambda pr, s, b: run_optuna("gp", pr, s, b),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument(
        "--functions", nargs="+", default=["branin", "hartmann6", "quad4"], choices=sorted(PROBLEMS)
    )
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    parser.add_argument("--quick", action="store_true", help="3 seeds, Branin and quad4 only")
    parser.add_argument(
        "--threads", type=int, default=1, help="BLAS/OpenMP/torch threads (0: leave alone)"
    )
    args = parser.parse_args()
    limit_threads(args.threads)
    seeds = 3 if args.quick else args.seeds
    names = ["branin", "quad4"] if args.quick else args.functions
    print(f"simple regret after N evaluations, batch {args.batch}, {seeds} seeds: mean +- std")
    header = f"{'function':<12}{'N':>4}" + "".join(f"{m:>24}" for m in args.methods)
    print(header)
    for name in names:
        problem = PROBLEMS[name]
        cells, secs = [], []
        for method in args.methods:
            t0 = time.perf_counter()
            regrets = [
                METHODS[method](problem, s, args.batch) - problem.minimum for s in range(seeds)
            ]
            secs.append(time.perf_counter() - t0)
            cells.append(f"{np.mean(regrets):.4g} +- {np.std(regrets):.2g}")
        print(f"{name:<12}{problem.budget:>4}" + "".join(f"{c:>24}" for c in cells))
        print(f"{'  seconds':<16}" + "".join(f"{s:>24.1f}" for s in secs))


if __name__ == "__main__":
    main()
