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

import statistics
from collections.abc import Mapping, Sequence
from typing import Any

from rich.console import Console
from rich.table import Table

from autorl.client import formatting as fmt

from . import stats
from .experiment import ARMS, arm_label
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
    """Mean and Student-t interval (half-width `ci`) of `values`; no interval below n = 3
    (experiments/stats.py says why), with `why_no_ci` saying so."""
    assert level == stats.LEVEL
    d = stats.describe(values)
    return {k: d[k] for k in ("n", "mean", "std", "ci", "why_no_ci") if k in d}


def _by_seed(a: Mapping[int, float], b: Mapping[int, float]) -> dict[str, int]:
    """Wins, losses and ties of a over b on the seeds both have (descriptive only: the same
    training seed under another configuration is an unrelated run, so no test pairs them)."""
    keys = sorted(set(a) & set(b))
    return {
        "seeds": len(keys),
        "wins": sum(a[k] > b[k] for k in keys),
        "losses": sum(a[k] < b[k] for k in keys),
        "ties": sum(a[k] == b[k] for k in keys),
    }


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
        if data.population:  # a member's final θ is the end of its schedule, not what made it
            continue
        imp = parameter_importance(data)
        if imp is not None:
            out[arm] = imp
    return out


# --- re-training on fresh seeds ---------------------------------------------------------------


def retrain_summary(retrain: Mapping[str, ArmData], key: str = "fitness") -> dict[str, Any]:
    """Each arm's best configuration on the same fresh seeds: the values by trial number (trial
    n of every arm trained with the same seed), mean and interval, and for AutoRL - HT, AutoRL -
    HP and HP - HT the difference in means with a bootstrap interval and permutation test (the
    seeds of two configurations are independent samples; both need 3 seeds for an interval),
    the detectable effect, and the wins, losses and ties by seed."""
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
    differences = {}
    for a, b in (("autorl", "ht"), ("autorl", "hp"), ("hp", "ht")):
        if a in by_seed and b in by_seed:
            two = stats.two_sample(list(by_seed[a].values()), list(by_seed[b].values()))
            differences[f"{a}_minus_{b}"] = {**two, **_by_seed(by_seed[a], by_seed[b])}
    seeds = max((data.study.max_trials for data in retrain.values()), default=0)
    return {"seeds": seeds, "metric": key, "arms": arms, "differences": differences}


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
    for arm in ARMS:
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


PAIRS = (("autorl", "ht"), ("autorl", "hp"), ("hp", "ht"))
# With the fourth arm (reward PBT) in the runs: its differences too.
PBT_PAIRS = (("pbt", "ht"), ("pbt", "hp"), ("pbt", "autorl"))


def check_comparable(
    reports: Sequence[Mapping[str, Any]],
    definitions: Sequence[Mapping[str, Any] | None] | None = None,
) -> list[str]:
    """Why these runs should not be pooled as seeds of one experiment, one line each (empty:
    they may): a run given twice, or definitions that differ in anything but the seed, the name
    and the parallelism (each run folder's experiment.json says; a bare report.json is checked
    on what it carries: task, algorithm, objective, budget, evaluation episodes)."""
    problems = []
    names = [r.get("experiment") for r in reports]
    for name in sorted({n for n in names if n is not None and names.count(n) > 1}):
        problems.append(f"run {name!r} is given {names.count(name)} times")
    defs = list(definitions or [None] * len(reports))
    shapes = []
    for report, definition in zip(reports, defs, strict=True):
        if definition is not None:
            shape = {k: v for k, v in definition.items() if k != "seed"}
        else:
            carried = ("task", "algorithm", "objective", "train_steps", "eval_episodes")
            shape = {k: report.get(k) for k in carried}
        shapes.append(shape)
    first = shapes[0] if shapes else {}
    for name, shape in zip(names, shapes, strict=True):
        differ = sorted(k for k in set(first) | set(shape) if first.get(k) != shape.get(k))
        if differ:
            diff = ", ".join(f"{k}: {first.get(k)!r} vs {shape.get(k)!r}" for k in differ)
            problems.append(f"run {name!r} differs from {names[0]!r} in {diff}")
    return problems


def compare(
    reports: Sequence[Mapping[str, Any]],
    definitions: Sequence[Mapping[str, Any] | None] | None = None,
    *,
    force: bool = False,
) -> dict[str, Any]:
    """Runs of one experiment with different study seeds, the run as the unit (issue 21): the
    configuration a search picks is a property of its run, so a run's re-training seeds are
    averaged within it and each run gives one difference per pair of arms.

    Per arm, the best and top-k fitness over runs; per pair (AutoRL - HT, AutoRL - HP, HP - HT,
    and where the runs have the fourth arm PBT - HT, PBT - HP, PBT - AutoRL)
    the per-run differences of the best fitness and of the re-trained means, each with mean,
    wins / losses / ties, a t interval from 3 runs on, an exact sign-flip permutation test, a
    sign test and the smallest effect the runs could detect at 80% power (experiments/stats.py);
    and what early stopping saved. Refuses (ValueError) runs that check_comparable finds
    unpoolable, unless `force` (the result then lists what was pooled despite it)."""
    problems = check_comparable(reports, definitions)
    if problems and not force:
        raise ValueError(
            "these runs are not seeds of one experiment: "
            + "; ".join(problems)
            + " (--force pools them anyway, marked in the output)"
        )
    seeds = [r.get("seed") for r in reports]
    arms: dict[str, Any] = {}
    for arm in ARMS:
        best = [r["arms"][arm]["best_fitness"] for r in reports if _has(r, arm, "best_fitness")]
        top = [r["arms"][arm]["top_mean"] for r in reports if _has(r, arm, "top_mean")]
        if best:
            arms[arm] = {"best": interval(best), "top_mean": interval(top)}
    paired: dict[str, Any] = {}
    retrained: dict[str, Any] = {}
    with_pbt = any(_has(r, "pbt", "best_fitness") for r in reports)
    for a, b in (*PAIRS, *(PBT_PAIRS if with_pbt else ())):
        key = f"{a}_minus_{b}"
        diffs = [
            r["arms"][a]["best_fitness"] - r["arms"][b]["best_fitness"]
            for r in reports
            if _has(r, a, "best_fitness") and _has(r, b, "best_fitness")
        ]
        paired[key] = stats.paired(diffs)
        per_run = [d for r in reports if (d := _retrain_difference(r, a, b)) is not None]
        if per_run:
            retrained[key] = {**stats.paired(per_run), "by_run": per_run}
    saved, of_budget = _saved_fractions(reports)
    first = reports[0] if reports else {}
    # The fourth arm is PBT or PB2 (runs of one experiment share the rule; pooled ones may not).
    rules = {
        r["arms"]["pbt"]["population"]["rule"] for r in reports if _has(r, "pbt", "population")
    }
    rule = next(iter(rules)) if len(rules) == 1 else None
    return {
        "runs": [r.get("experiment") for r in reports],
        "seeds": seeds,
        "task": first.get("task"),
        "algorithm": first.get("algorithm"),
        "objective": first.get("objective"),
        "top": first.get("top"),
        "unit": "run (study seed); re-training seeds averaged within a run",
        "arms": arms,
        "labels": {a: arm_label(a, rule) for a in arms},
        "paired": paired,
        "retrained": retrained,
        "compute_saved_fraction": interval(saved) if saved else None,
        "compute_saved_fraction_of_budget": interval(of_budget) if of_budget else None,
        "pooled_despite": problems,
    }


def _saved_fractions(reports: Sequence[Mapping[str, Any]]) -> tuple[list[float], list[float]]:
    """What early stopping saved per run: of what the trials would have used trained to the
    end, and of the nominal budget. A report written before the first existed (no
    `saved_fraction_of_budget`) has only the second, under `saved_fraction`."""
    saved, of_budget = [], []
    for r in reports:
        c = r.get("compute") or {}
        if "saved_fraction_of_budget" in c:
            if c.get("saved_fraction") is not None:
                saved.append(c["saved_fraction"])
            if c.get("saved_fraction_of_budget") is not None:
                of_budget.append(c["saved_fraction_of_budget"])
        elif c.get("saved_fraction") is not None:
            of_budget.append(c["saved_fraction"])
    return saved, of_budget


def _has(report: Mapping[str, Any], arm: str, key: str) -> bool:
    return report.get("arms", {}).get(arm, {}).get(key) is not None


def _retrain_difference(report: Mapping[str, Any], a: str, b: str) -> float | None:
    """The run's mean re-trained value of arm a minus arm b (None without both)."""
    arms = (report.get("retrain") or {}).get("arms", {})
    means = []
    for arm in (a, b):
        values = [v for v in (arms.get(arm) or {}).get("values", []) if v is not None]
        if not values:
            return None
        means.append(statistics.fmean(values))
    return means[0] - means[1]


# --- tables -----------------------------------------------------------------------------------


def _ci(d: Mapping[str, Any] | None) -> str:
    if not d or d.get("mean") is None:
        return "-"
    if d.get("ci") is None:
        return f"{fmt.number(d['mean'])} (n={d['n']}: no interval below 3)"
    return f"{fmt.number(d['mean'])} ± {fmt.number(d['ci'], 3)} (n={d['n']})"


def _wlt(d: Mapping[str, Any]) -> str:
    return f"{d.get('wins', 0)}W {d.get('losses', 0)}L {d.get('ties', 0)}T"


def _paired_cell(d: Mapping[str, Any] | None) -> str:
    """mean ± CI, W/L/T, the exact permutation p and the detectable effect of a paired test."""
    if not d or d.get("mean") is None:
        return "-"
    parts = [_ci(d), _wlt(d)]
    if d.get("p_permutation") is not None:
        parts.append(f"p={d['p_permutation']:.2g}")
    if d.get("detectable") is not None:
        parts.append(f"detectable {fmt.number(d['detectable'], 3)}")
    return ", ".join(parts)


def _two_sample_cell(d: Mapping[str, Any]) -> str:
    if d.get("diff") is None:
        return "-"
    text = f"{d['diff']:+.4g}"
    if d.get("ci_low") is None:
        text += f" ({d.get('why_no_ci', 'no interval')})"
    else:
        text += (
            f" [{fmt.number(d['ci_low'], 3)}, {fmt.number(d['ci_high'], 3)}], p={d['p']:.2g}, "
            f"detectable {fmt.number(d['detectable'], 3)}"
        )
    return text


def _label(arm: str, labels: Mapping[str, str] | None = None) -> str:
    return (labels or {}).get(arm) or arm_label(arm)


def _pair_label(key: str, labels: Mapping[str, str] | None = None) -> str:
    a, b = key.split("_minus_")
    return f"{_label(a, labels)} - {_label(b, labels)}"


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
    seeds = summary["seeds"]
    table = Table(
        "arm",
        "values by seed",
        "mean ± 95% CI",
        title=f"headline: each arm's best configuration re-trained on {seeds} fresh "
        f"seed{'s' if seeds != 1 else ''} (the same for every arm)",
    )
    table.title_justify = "left"
    for arm, s in summary["arms"].items():
        values = ", ".join(fmt.number(v, 3) for v in s["values"])
        table.add_row(_label(arm), values, _ci(s))
    # Reports written before the difference statistics had "paired" (by seed) instead.
    for key, d in (summary.get("differences") or {}).items():
        table.add_row(_pair_label(key), f"by seed {_wlt(d)}", _two_sample_cell(d))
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
        f"objective {result['objective']} (seeds {result['seeds']}); the unit is the run: "
        "mean ± 95% CI over runs",
        highlight=False,
        soft_wrap=True,
    )
    for problem in result.get("pooled_despite") or []:
        console.print(f"POOLED DESPITE: {problem}", highlight=False, soft_wrap=True, markup=False)
    table = Table("arm", "best fitness", f"top-{result['top']} mean")
    for arm, s in result["arms"].items():
        table.add_row(_label(arm, result.get("labels")), _ci(s["best"]), _ci(s["top_mean"]))
    console.print(table)
    pairs = Table(
        "difference",
        "best fitness of the search, per run",
        "re-trained (mean of the run's seeds), per run",
        title="W/L/T: runs better / worse / tied; p: exact sign-flip test; detectable: the "
        "smallest true difference these runs find at 80% power",
    )
    pairs.title_justify = "left"
    for key, s in result["paired"].items():
        pairs.add_row(
            _pair_label(key, result.get("labels")),
            _paired_cell(s),
            _paired_cell(result["retrained"].get(key)),
        )
    console.print(pairs)
    for key, what in (
        ("compute_saved_fraction", "of what the trials would have used trained to the end"),
        ("compute_saved_fraction_of_budget", "of the budget, max_trials x train_steps"),
    ):
        if result.get(key):
            console.print(
                f"compute saved by early stopping ({what}): {_ci(result[key])}",
                highlight=False,
                soft_wrap=True,
            )
