"""What the report must answer beyond the search's own numbers (issue 11, section 3):

- which parameters matter: a random-forest importance per arm over its trials' parameters
  (scikit-learn's mean decrease in impurity, as Optuna's MeanDecreaseImpurityImportanceEvaluator
  computes it);
- configurations, not lucky draws: each arm's best configuration re-trained on fresh seeds
  (experiments/retrain.py makes the studies; `retrain_summary` reads them), compared paired by
  seed with 95% intervals;
- the paper's Figure 3: AutoRL and HP optimised for the task objective and for the standard
  return, each best policy scored on both (`figure3`, from two runs' reports);
- several runs of one experiment with different seeds aggregated (`compare`).

Pure functions of the server's data or of report.json files; scipy and scikit-learn (the
`report` extra) are imported only where used.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Mapping, Sequence
from typing import Any

from rich.console import Console
from rich.table import Table

from autorl.client import formatting as fmt

from .experiment import ARM_LABELS
from .report import ArmData

__all__ = [
    "compare",
    "figure3",
    "interval",
    "parameter_importance",
    "print_compare",
    "print_figure3",
    "print_importance",
    "print_retrain",
    "retrain_summary",
]

MIN_TRIALS_FOR_IMPORTANCE = 4


# --- statistics -------------------------------------------------------------------------------


def interval(values: Sequence[float], level: float = 0.95) -> dict[str, Any]:
    """Mean and Student-t confidence interval (half-width `ci`) of `values`; ci None for n < 2."""
    n = len(values)
    if n == 0:
        return {"n": 0, "mean": None, "std": None, "ci": None}
    mean = statistics.fmean(values)
    if n < 2:
        return {"n": 1, "mean": mean, "std": None, "ci": None}
    from scipy.stats import t

    std = statistics.stdev(values)
    half = float(t.ppf(0.5 + level / 2, n - 1)) * std / math.sqrt(n)
    return {"n": n, "mean": mean, "std": std, "ci": half}


def _paired(a: Mapping[int, float], b: Mapping[int, float]) -> dict[str, Any]:
    """a - b over the keys (seeds) both have: mean difference and its interval."""
    keys = sorted(set(a) & set(b))
    out = interval([a[k] - b[k] for k in keys])
    out["wins"] = sum(1 for k in keys if a[k] > b[k])
    return out


# --- parameter importance ---------------------------------------------------------------------


def parameter_importance(data: ArmData, *, seed: int = 0) -> dict[str, float] | None:
    """Each searched parameter's share of the fitness variance a random forest explains (sums
    to 1), over the arm's completed trials; None with fewer than 4 trials, no parameters, or a
    fitness that never changed. Trees split on order only, so log-scale parameters need no
    transform."""
    from sklearn.ensemble import RandomForestRegressor

    names = [p.name for p in data.study.parameters]
    trials = [t for t in data.completed if all(n in t.parameters for n in names)]
    values = [float(t.value) for t in trials if t.value is not None]
    if not names or len(trials) < MIN_TRIALS_FOR_IMPORTANCE or len(set(values)) < 2:
        return None
    x = [[float(t.parameters[n]) for n in names] for t in trials]
    # Optuna's settings for its mean-decrease-impurity evaluator.
    forest = RandomForestRegressor(
        n_estimators=64, max_depth=64, min_samples_split=2, min_samples_leaf=1, random_state=seed
    )
    forest.fit(x, values)
    return {n: float(v) for n, v in zip(names, forest.feature_importances_, strict=True)}


def importance_report(arms: Mapping[str, ArmData]) -> dict[str, dict[str, float]]:
    out = {}
    for arm, data in arms.items():
        imp = parameter_importance(data)
        if imp is not None:
            out[arm] = imp
    return out


# --- re-training on fresh seeds ---------------------------------------------------------------


def retrain_summary(retrain: Mapping[str, ArmData], key: str = "fitness") -> dict[str, Any]:
    """Each arm's best configuration on the same fresh seeds: the values by trial number (trial
    n of every arm trained with the same seed), mean and 95% interval, and the paired
    differences AutoRL - HT, AutoRL - HP and HP - HT."""
    by_seed: dict[str, dict[int, float]] = {}
    arms: dict[str, Any] = {}
    for arm, data in retrain.items():
        values = {}
        for t in data.trials:
            value = t.value if key == "fitness" else (t.metrics or {}).get(key)
            if t.state == "completed" and value is not None:
                values[t.number] = float(value)
        by_seed[arm] = values
        arms[arm] = {
            "study": data.study.name,
            "parameters": data.trials[0].parameters if data.trials else {},
            "values": [values.get(n) for n in range(data.study.max_trials)],
            **interval(list(values.values())),
        }
    paired = {}
    for a, b in (("autorl", "ht"), ("autorl", "hp"), ("hp", "ht")):
        if a in by_seed and b in by_seed:
            paired[f"{a}_minus_{b}"] = _paired(by_seed[a], by_seed[b])
    seeds = max((data.study.max_trials for data in retrain.values()), default=0)
    return {"seeds": seeds, "metric": key, "arms": arms, "paired": paired}


# --- the paper's Figure 3 ---------------------------------------------------------------------

FIGURE3_METRICS = ("task_objective_mean", "standard_return_mean")


def figure3(reports: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Figure 3 in one table, from runs of one task and algorithm optimised for the task
    objective and for the standard return: per arm and objective optimised, its best policy's
    task objective and standard return (every evaluation measures both), averaged over the runs
    of that objective."""
    objectives = {r.get("objective") for r in reports}
    missing = {"task", "standard"} - objectives
    if missing:
        raise ValueError(
            f"Figure 3 needs runs optimised for each objective; none for {sorted(missing)}"
        )
    task = {r.get("task") for r in reports}
    algorithm = {r.get("algorithm") for r in reports}
    if len(task) > 1 or len(algorithm) > 1:
        raise ValueError(f"Figure 3 compares one task and algorithm, got {task} and {algorithm}")
    rows = []
    for arm in ("ht", "hp", "autorl"):
        # HT optimises nothing: one row, over the runs of both objectives.
        for objective in (None,) if arm == "ht" else ("task", "standard"):
            crosses: list[Mapping[str, Any]] = [
                c
                for r in reports
                if objective is None or r.get("objective") == objective
                if (c := (r.get("cross_evaluation") or {}).get(arm))
            ]
            if not crosses:
                continue
            row: dict[str, Any] = {"arm": arm, "optimised_for": objective, "runs": len(crosses)}
            for key in FIGURE3_METRICS:
                row[key] = interval([c[key] for c in crosses if c.get(key) is not None])
            rows.append(row)
    return {"task": task.pop(), "algorithm": algorithm.pop(), "rows": rows}


# --- several runs -----------------------------------------------------------------------------


def compare(reports: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Runs of one experiment with different seeds: each arm's best and top-k fitness as mean
    and 95% interval over runs; AutoRL against HT and HP paired by run (each run's arms share
    its seed); the re-trained comparison pooled the same way; the compute early stopping saved
    where reports carry it."""
    definitions = {(r.get("task"), r.get("algorithm"), r.get("objective")) for r in reports}
    if len(definitions) > 1:
        kinds = sorted(map(str, definitions))
        raise ValueError(f"compare takes runs of one experiment, got {kinds}")
    seeds = [r.get("seed") for r in reports]
    arms: dict[str, Any] = {}
    for arm in ("ht", "hp", "autorl"):
        best = [r["arms"][arm]["best_fitness"] for r in reports if _has(r, arm, "best_fitness")]
        top = [r["arms"][arm]["top_mean"] for r in reports if _has(r, arm, "top_mean")]
        if best:
            arms[arm] = {"best": interval(best), "top_mean": interval(top)}
    paired: dict[str, Any] = {}
    for a, b in (("autorl", "ht"), ("autorl", "hp"), ("hp", "ht")):
        pairs = {
            i: (r["arms"][a]["best_fitness"], r["arms"][b]["best_fitness"])
            for i, r in enumerate(reports)
            if _has(r, a, "best_fitness") and _has(r, b, "best_fitness")
        }
        paired[f"{a}_minus_{b}"] = _paired(
            {i: x for i, (x, _) in pairs.items()}, {i: y for i, (_, y) in pairs.items()}
        )
    retrained: dict[str, Any] = {}
    for a, b in (("autorl", "ht"), ("autorl", "hp"), ("hp", "ht")):
        diffs = [d for r in reports for d in _retrain_differences(r, a, b)]
        if diffs:
            retrained[f"{a}_minus_{b}"] = interval(diffs) | {"wins": sum(d > 0 for d in diffs)}
    # report.json's total over the arms (report._total_compute): None when nothing was stopped.
    saved = [
        r["compute"]["saved_fraction"]
        for r in reports
        if (r.get("compute") or {}).get("saved_fraction") is not None
    ]
    task, algorithm, objective = definitions.pop() if definitions else (None, None, None)
    return {
        "runs": [r.get("experiment") for r in reports],
        "seeds": seeds,
        "task": task,
        "algorithm": algorithm,
        "objective": objective,
        "top": reports[0].get("top") if reports else None,
        "arms": arms,
        "paired": paired,
        "retrained_paired": retrained,
        "compute_saved_fraction": interval(saved) if saved else None,
    }


def _has(report: Mapping[str, Any], arm: str, key: str) -> bool:
    return report.get("arms", {}).get(arm, {}).get(key) is not None


def _retrain_differences(report: Mapping[str, Any], a: str, b: str) -> list[float]:
    arms = (report.get("retrain") or {}).get("arms", {})
    if a not in arms or b not in arms:
        return []
    pairs = zip(arms[a]["values"], arms[b]["values"], strict=False)
    return [x - y for x, y in pairs if x is not None and y is not None]


# --- tables -----------------------------------------------------------------------------------


def _ci(stats: Mapping[str, Any] | None) -> str:
    if not stats or stats.get("mean") is None:
        return "-"
    if stats.get("ci") is None:
        return f"{fmt.number(stats['mean'])} (n={stats['n']})"
    return f"{fmt.number(stats['mean'])} ± {fmt.number(stats['ci'], 3)} (n={stats['n']})"


def _label(arm: str) -> str:
    return ARM_LABELS.get(arm, arm)


def _pair_label(key: str) -> str:
    a, b = key.split("_minus_")
    return f"{_label(a)} - {_label(b)}"


def print_importance(importance: Mapping[str, Mapping[str, float]], console: Console) -> None:
    if not importance:
        return
    table = Table("arm", "parameter", "importance", title="parameter importance (random forest)")
    table.title_justify = "left"
    for arm, values in importance.items():
        for name, value in sorted(values.items(), key=lambda kv: -kv[1]):
            table.add_row(_label(arm), name, f"{value:.2f}")
    console.print(table)


def print_retrain(summary: Mapping[str, Any] | None, console: Console) -> None:
    if not summary or not summary.get("arms"):
        return
    table = Table(
        "arm",
        "values by seed",
        "mean ± 95% CI",
        title="headline: each arm's best configuration re-trained on "
        f"{fmt.count(summary['seeds'], 'fresh seed')} (the same for every arm)",
    )
    table.title_justify = "left"
    for arm, s in summary["arms"].items():
        values = ", ".join(fmt.number(v, 3) for v in s["values"])
        table.add_row(_label(arm), values, _ci(s))
    for key, s in summary["paired"].items():
        table.add_row(_pair_label(key), f"{s['wins']}/{s['n']} seeds better", _ci(s))
    console.print(table)


def print_figure3(fig: Mapping[str, Any], console: Console) -> None:
    table = Table(
        "arm",
        "optimised for",
        "task objective",
        "standard return",
        title=f"Figure 3: {fig['task']} {str(fig['algorithm']).upper()}, each arm's best policy "
        "on both objectives (mean ± 95% CI over runs)",
    )
    table.title_justify = "left"
    for row in fig["rows"]:
        table.add_row(
            _label(row["arm"]),
            row["optimised_for"] or "-",
            _ci(row["task_objective_mean"]),
            _ci(row["standard_return_mean"]),
        )
    console.print(table)


def print_compare(result: Mapping[str, Any], console: Console) -> None:
    console.print(
        f"{len(result['runs'])} runs of {result['task']} {str(result['algorithm']).upper()}, "
        f"objective {result['objective']} (seeds {result['seeds']}): mean ± 95% CI over runs",
        highlight=False,
        soft_wrap=True,
    )
    table = Table("arm", "best fitness", f"top-{result['top']} mean")
    for arm, s in result["arms"].items():
        table.add_row(_label(arm), _ci(s["best"]), _ci(s["top_mean"]))
    console.print(table)
    pairs = Table("difference", "best fitness, paired by run", "re-trained, paired by seed")
    for key, s in result["paired"].items():
        retrained = result["retrained_paired"].get(key)
        pairs.add_row(
            _pair_label(key),
            f"{_ci(s)}, {s['wins']}/{s['n']} runs better",
            f"{_ci(retrained)}, {retrained['wins']}/{retrained['n']} better" if retrained else "-",
        )
    console.print(pairs)
    if result.get("compute_saved_fraction"):
        console.print(f"compute saved by early stopping: {_ci(result['compute_saved_fraction'])}")
