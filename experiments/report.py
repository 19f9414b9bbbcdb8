"""The numbers of an experiment, as the paper reports them, from the server's data alone.

Per arm: the best fitness, the mean and spread (sample standard deviation) of the `top` best
trials, and the improvement of each arm's best over HT's and HP's in percent,
(best_arm - best_ref) / |best_ref| * 100. The cross-evaluation: each arm's best policy scored
on the task objective and on the standard return (every trial's final evaluation measures both,
on the same evaluation episodes).

Trials the study's early-stopping rule stopped are completed trials evaluated where they stopped
(metric `stopped_early` 1.0, `train_steps` below the budget): they count as trials like any
other, the best may be one of them (its fitness was measured like the others', after less
training) and the report then says so; `compute` is the train steps spent against the budget
(max_trials x train_steps) and the fraction of it that stopping saved.
"""

from __future__ import annotations

import statistics
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from rich.console import Console
from rich.table import Table

from autorl.client import Client, NotFound
from autorl.client import formatting as fmt
from autorl.client.models import Measurement, PopulationEvent, Study, Trial
from autorl.client.population import lineage, schedules
from autorl.rl.envs import describe_objective
from autorl.rl.spec import validate_config
from autorl.rl.tasks import InvalidConfig

from .experiment import ARMS, arm_label, arm_of_study_name

__all__ = [
    "ArmData",
    "build_report",
    "fetch_experiment",
    "fetch_study",
    "find_experiment",
    "percent",
    "print_report",
    "stopped_early",
]

DEFAULT_TOP = 5
# The arm pairs whose improvement in percent is reported (those with both arms present).
IMPROVEMENTS = (
    ("hp", "ht"),
    ("autorl", "ht"),
    ("autorl", "hp"),
    ("pbt", "ht"),
    ("pbt", "hp"),
    ("pbt", "autorl"),
)
CROSS_KEYS = (
    "task_objective_mean",
    "task_objective_std",
    "standard_return_mean",
    "standard_return_std",
    "episode_length_mean",
)
OBJECTIVE_NAMES = {
    "distance": "distance travelled (m)",
    "height": "torso height reached (m)",
    "standard": "standard return",
}


@dataclass
class ArmData:
    """One arm's study, all its trials, and the learning curves that the plots need."""

    arm: str
    study: Study
    trials: list[Trial]
    curves: dict[int, list[Measurement]] = field(default_factory=dict)  # trial id -> curve
    # A population study's decisions (Client.population_history), in order; else empty.
    population: list[PopulationEvent] = field(default_factory=list)

    @property
    def completed(self) -> list[Trial]:
        """Completed trials, best first (ties: the earlier trial)."""
        done = [t for t in self.trials if t.state == "completed" and t.value is not None]
        sign = -1.0 if self.study.goal == "maximize" else 1.0
        return sorted(done, key=lambda t: (sign * float(t.value or 0.0), t.number))

    @property
    def best(self) -> Trial | None:
        done = self.completed
        return done[0] if done else None


# --- fetching ---------------------------------------------------------------------------------


def _find(client: Client, ref: str) -> Study | None:
    if ref.isdigit():
        try:
            return client.get_study(int(ref))
        except NotFound:
            return None
    return client.find_study(ref)


def find_experiment(client: Client, ref: str) -> tuple[str | None, Study | None]:
    """What `ref` names on this server: (experiment name, None) for an experiment (its arms
    are studies `<ref>-ht|hp|autorl`), the same for a study that is one of those arms, or
    (None, study) for a study of no experiment. NotFound if neither."""
    names = {s.name for s in client.iter_studies()}
    if any(f"{ref}-{arm}" in names for arm in ARMS):
        return ref, None
    study = _find(client, ref)
    if study is None:
        raise NotFound(404, f"no experiment or study {ref!r} on {client.url}")
    tag = study.config.get("experiment")
    if isinstance(tag, dict) and isinstance(tag.get("name"), str):
        return tag["name"], None
    parsed = arm_of_study_name(study.name)
    if parsed is not None:
        return parsed[0], None
    return None, study


def fetch_study(client: Client, study: Study, arm: str, *, curves: str = "best") -> ArmData:
    """An arm's data; `curves` "best" fetches the best trial's learning curve, "all" every
    completed trial's (HT: the spread over seeds), "none" none."""
    study = client.get_study(study.id)  # fresh counts
    data = ArmData(arm, study, client.all_trials(study.id))
    wanted = data.completed if curves == "all" else data.completed[:1] if curves == "best" else []
    for t in wanted:
        data.curves[t.id] = client.trial_curve(t.id)
    if study.population.rule != "none":
        data.population = client.population_history(study.id).events
    return data


def fetch_experiment(client: Client, name: str) -> dict[str, ArmData]:
    """The arms of experiment `name` that exist on the server, in the order HT, HP, AutoRL."""
    studies = {s.name: s for s in client.iter_studies()}
    out = {}
    for arm in ARMS:
        study = studies.get(f"{name}-{arm}")
        if study is not None:
            # HT: the spread over seeds; PBT: every member's curve (the population)
            every = arm in ("ht", "pbt")
            out[arm] = fetch_study(client, study, arm, curves="all" if every else "best")
    if not out:
        raise NotFound(404, f"no studies of experiment {name!r} on {client.url}")
    return out


# --- the numbers ------------------------------------------------------------------------------


def stopped_early(t: Trial) -> bool:
    """The study's early-stopping rule stopped this trial (not a stop of the whole study)."""
    return bool((t.metrics or {}).get("stopped_early"))


def compute_used(trials: list[Trial], *, max_trials: int, train_steps: int | None) -> dict:
    """Train steps spent, and what early stopping and reuse saved.

    A full trial trains a little past the budget (PPO rounds up to whole rollouts: 150,000
    steps run as 151,552), so what a stopped trial saved is measured against what the trials
    that ran to the end actually trained (`train_steps_full`; the budget when none did), and the
    saving is stated as a share of what the trials would have used trained to the end
    (`saved_fraction`), and of the budget max_trials x train_steps (`saved_fraction_of_budget`).
    Trials completed as copies of an identical training trained nothing: their steps are
    `train_steps_reused`, not `train_steps_used`."""
    budget = max_trials * train_steps if train_steps else None
    done = [t for t in trials if t.state == "completed" and t.metrics]
    reused = [t for t in done if t.reused_from is not None]
    trained = [t for t in done if t.reused_from is None]

    def steps(t: Trial) -> int:
        return int((t.metrics or {}).get("train_steps", 0))

    used = sum(steps(t) for t in trained)
    stopped = [t for t in trained if stopped_early(t)]
    full = max((steps(t) for t in done if not stopped_early(t)), default=train_steps or 0)
    saved = sum(max(full - steps(t), 0) for t in stopped)
    return {
        "train_steps_used": used,
        "train_steps_budget": budget,
        "train_steps_full": full,
        "stopped_early": len(stopped),
        "train_steps_saved": saved,
        "saved_fraction": saved / (used + saved) if used + saved else None,
        "saved_fraction_of_budget": saved / budget if budget else None,
        "reused": len(reused),
        "train_steps_reused": sum(steps(t) for t in reused),
    }


def percent(value: float | None, reference: float | None) -> float | None:
    """(value - reference) / |reference| * 100; None when either is missing or reference is 0."""
    if value is None or reference is None or reference == 0:
        return None
    return (value - reference) / abs(reference) * 100.0


def _spread(values: list[float]) -> float:
    return statistics.stdev(values) if len(values) > 1 else 0.0


def _trial_summary(t: Trial) -> dict[str, Any]:
    return {
        "trial_id": t.id,
        "number": t.number,
        "fitness": t.value,
        "parameters": t.parameters,
        "metrics": t.metrics or {},
        "has_artifact": t.has_artifact,
        "stopped_early": stopped_early(t),
        "train_steps": (t.metrics or {}).get("train_steps"),
    }


def arm_summary(data: ArmData, top: int) -> dict[str, Any]:
    study, completed = data.study, data.completed
    values = [float(t.value) for t in completed if t.value is not None]
    best_values = values[:top]
    counts = {s: sum(1 for t in data.trials if t.state == s) for s in ("completed", "infeasible")}
    counts["failed"] = sum(1 for t in data.trials if t.state == "failed")
    best = data.best
    return {
        "study_id": study.id,
        "study": study.name,
        "state": study.state,
        "max_trials": study.max_trials,
        "trials": len(data.trials),
        **counts,
        "best_fitness": values[0] if values else None,
        "best": _trial_summary(best) if best else None,
        "top_n": len(best_values),
        "top_mean": statistics.fmean(best_values) if best_values else None,
        "top_std": _spread(best_values) if best_values else None,
        "mean": statistics.fmean(values) if values else None,
        "std": _spread(values) if values else None,
        # by trial number, None where the trial did not complete: the optimization history
        "fitness_by_trial": [t.value if t.state == "completed" else None for t in data.trials],
        "early_stopping": study.early_stopping.rule,
        "compute": compute_used(
            data.trials, max_trials=study.max_trials, train_steps=study.config.get("train_steps")
        ),
        "population": population_summary(data),
    }


def population_summary(data: ArmData) -> dict[str, Any] | None:
    """A population study's schedules and the lineage of its best member (None: not one).

    `schedules`: per member (trial number), [step, θ in effect from it on]; `best_lineage`: the
    segments of training the best member's network went through, oldest first (donors' stretches
    before the member's own); `exploits`: how many decisions copied another member."""
    rule = data.study.population
    if rule.rule == "none":
        return None
    events, best = data.population, data.best
    chain = lineage(events, data.trials, best.id) if best else []
    return {
        "rule": rule.rule,
        "interval": rule.interval,
        "members": len(data.trials),
        "decisions": len(events),
        "exploits": sum(1 for e in events if e.action == "exploit"),
        "schedules": {
            str(n): [[step, params] for step, params in points]
            for n, points in schedules(events, data.trials).items()
        },
        "best_lineage": [seg.to_dict() for seg in chain],
    }


def summary_label(arm: str, summary: Mapping[str, Any] | None = None) -> str:
    """An arm's label from its report summary (the population arm's rule is in it)."""
    return arm_label(arm, ((summary or {}).get("population") or {}).get("rule"))


def cross_evaluation(data: ArmData) -> dict[str, Any] | None:
    best = data.best
    if best is None or not best.metrics:
        return None
    out: dict[str, Any] = {"trial_id": best.id, "number": best.number}
    for key in CROSS_KEYS:
        out[key] = best.metrics.get(key)
    out["episodes"] = data.study.config.get("eval_episodes")
    return out


def build_report(arms: Mapping[str, ArmData], *, name: str | None, top: int = DEFAULT_TOP) -> dict:
    """The report as plain data (what `autorl report --json` prints and report.json holds)."""
    first = next(iter(arms.values())).study
    cfg = first.config
    summaries = {arm: arm_summary(d, top) for arm, d in arms.items()}
    best = {arm: s["best_fitness"] for arm, s in summaries.items()}
    tops = {arm: s["top_mean"] for arm, s in summaries.items()}
    improvement = {}
    improvement_top = {}
    for arm, ref in IMPROVEMENTS:
        if arm in arms and ref in arms:
            improvement[f"{arm}_over_{ref}"] = percent(best[arm], best[ref])
            improvement_top[f"{arm}_over_{ref}"] = percent(tops[arm], tops[ref])
    return {
        "experiment": name,
        "task": cfg.get("task"),
        "task_objective": task_objective_label(cfg),
        "algorithm": cfg.get("algorithm"),
        "objective": cfg.get("objective"),
        "train_steps": cfg.get("train_steps"),
        "eval_episodes": cfg.get("eval_episodes"),
        "top": top,
        "arms": summaries,
        "improvement_percent": improvement,
        "improvement_percent_top_mean": improvement_top,
        "cross_evaluation": {arm: cross_evaluation(d) for arm, d in arms.items()},
        "compute": _total_compute(summaries),
    }


def _total_compute(summaries: Mapping[str, Any]) -> dict[str, Any]:
    """The arms' compute added up, and the saving also over the arms that can stop (HT never
    does: counting its steps dilutes what the rule saved where it acts)."""
    parts = [s["compute"] for s in summaries.values()]
    budgets = [p["train_steps_budget"] for p in parts]
    budget = sum(budgets) if all(b is not None for b in budgets) else None
    used = sum(p["train_steps_used"] for p in parts)
    saved = sum(p["train_steps_saved"] for p in parts)
    rules = {arm: s["early_stopping"] for arm, s in summaries.items()}
    acting = [s["compute"] for arm, s in summaries.items() if rules[arm] != "none"]
    acting_total = sum(p["train_steps_used"] + p["train_steps_saved"] for p in acting)
    return {
        "train_steps_used": used,
        "train_steps_budget": budget,
        "stopped_early": sum(p["stopped_early"] for p in parts),
        "train_steps_saved": saved,
        "saved_fraction": saved / (used + saved) if used + saved else None,
        "saved_fraction_of_budget": saved / budget if budget else None,
        "saved_fraction_stopping_arms": saved / acting_total if acting_total else None,
        "reused": sum(p.get("reused", 0) for p in parts),
        "train_steps_reused": sum(p.get("train_steps_reused", 0) for p in parts),
        "rules": rules,
    }


# --- tables -----------------------------------------------------------------------------------


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{v:+.1f}%"


def _pm(mean: float | None, std: float | None, n: int | None = None) -> str:
    """Mean ± spread; a mean of one value (n=1) has no spread to show, not a spread of 0."""
    if mean is None:
        return "-"
    if n is not None and n < 2:
        return f"{fmt.number(mean)} (n={n})"
    return f"{fmt.number(mean)} ± {fmt.number(std, 3)}"


def task_objective_label(config: Mapping[str, Any]) -> str | None:
    """The study's task objective in words (a declared env's own, or the built-in task's)."""
    try:
        return describe_objective(validate_config(config).resolved_task.objective)
    except InvalidConfig:
        return None


def fitness_label(report: Mapping[str, Any]) -> str:
    if report.get("objective") == "standard":
        return OBJECTIVE_NAMES["standard"]
    if report.get("task_objective"):
        return str(report["task_objective"])
    height = report.get("task") == "HumanoidStandup-v5"
    return OBJECTIVE_NAMES["height" if height else "distance"]


def comparison_title(report: Mapping[str, Any]) -> str:
    return (
        f"{report.get('experiment') or 'study'}: {report['task']}, "
        f"{str(report['algorithm']).upper()}, {report['train_steps']} steps per trial; "
        f"fitness = {fitness_label(report)} over {report['eval_episodes']} episodes"
    )


def comparison_table(report: Mapping[str, Any]) -> Table:
    table = Table()
    for col in ("arm", "trials", "best fitness", f"top-{report['top']} mean ± std"):
        table.add_column(col, justify="left" if col == "arm" else "right")
    has = report["arms"]
    table.add_column("vs HT", justify="right")
    table.add_column("vs HP", justify="right")
    has_pbt = "pbt" in has
    if has_pbt:
        table.add_column("vs AutoRL", justify="right")
    imp = report["improvement_percent"]
    for arm, s in has.items():
        done = f"{s['completed']}/{s['max_trials']}"
        if s["infeasible"] or s["failed"]:
            done += f" ({s['infeasible'] + s['failed']} failed)"
        stopped = s.get("compute", {}).get("stopped_early", 0)
        if stopped:
            done += f" ({stopped} stopped early)"
        best_stopped = bool(s["best"] and s["best"].get("stopped_early"))
        row = [
            summary_label(arm, s),
            done,
            fmt.number(s["best_fitness"]) + (" †" if best_stopped else ""),
            _pm(s["top_mean"], s["top_std"], s["top_n"]),
            _pct(imp.get(f"{arm}_over_ht")) if arm != "ht" else "",
            _pct(imp.get(f"{arm}_over_hp")) if arm in ("autorl", "pbt") else "",
        ]
        if has_pbt:
            row.append(_pct(imp.get("pbt_over_autorl")) if arm == "pbt" else "")
        table.add_row(*row)
    return table


def cross_table(report: Mapping[str, Any]) -> Table:
    table = Table()
    for col in ("arm", "trial", "task objective", "standard return", "episode length"):
        table.add_column(col, justify="left" if col == "arm" else "right")
    for arm, c in report["cross_evaluation"].items():
        if c is None:
            table.add_row(summary_label(arm, report["arms"].get(arm)), "-", "-", "-", "-")
            continue
        table.add_row(
            summary_label(arm, report["arms"].get(arm)),
            f"#{c['number']} (id {c['trial_id']})",
            _pm(c["task_objective_mean"], c["task_objective_std"], report.get("eval_episodes")),
            _pm(c["standard_return_mean"], c["standard_return_std"], report.get("eval_episodes")),
            fmt.number(c["episode_length_mean"]),
        )
    return table


def compute_lines(report: Mapping[str, Any]) -> list[str]:
    """What early stopping and reuse did, in words (nothing when neither did anything)."""
    total = report.get("compute")
    if not total:
        return []
    lines = []
    if total.get("reused"):
        lines.append(
            f"reuse: {total['reused']} trials were identical to a training done before and "
            f"reused its result ({total['train_steps_reused']:,} train steps not trained again)"
        )
    if all(r == "none" for r in total["rules"].values()):
        return lines
    arms = report["arms"]
    for arm, s in arms.items():
        best = s["best"]
        if best and best.get("stopped_early"):
            lines.append(
                f"† {summary_label(arm, s)}'s best trial #{best['number']} was stopped early "
                f"at {best['train_steps']:.0f} of {report['train_steps']} steps: its policy "
                "trained less than the budget (its configuration may do better trained to the end)"
            )
    rules = ", ".join(
        f"{summary_label(a, arms.get(a))} {r}" for a, r in total["rules"].items() if r != "none"
    )
    budget = total["train_steps_budget"]
    line = (
        f"early stopping ({rules}): {total['stopped_early']} trials stopped early; "
        f"{total['train_steps_used']:,} train steps used (budget "
        f"{'?' if budget is None else format(budget, ',')})"
    )
    if total.get("saved_fraction") is not None:
        line += (
            f"; {total['train_steps_saved']:,} saved: {total['saved_fraction']:.1%} of what the "
            "trials would have used trained to the end"
        )
        if total.get("saved_fraction_stopping_arms") is not None:
            line += f", {total['saved_fraction_stopping_arms']:.1%} over the arms that can stop"
    lines.append(line)
    return lines


def lineage_table(arm: str, summary: Mapping[str, Any]) -> Table | None:
    """The best member's lineage: each stretch of training its network went through."""
    population = summary.get("population")
    best = summary.get("best")
    if not population or not best:
        return None
    table = Table(
        "member",
        "its steps",
        "network steps",
        "generation",
        "θ",
        title=f"{summary_label(arm, summary)}: the lineage of the best member #{best['number']} "
        f"({population['exploits']} exploits in {population['decisions']} decisions)",
    )
    table.title_justify = "left"
    for seg in population["best_lineage"]:
        end = "end" if seg["end"] is None else str(seg["end"])
        length = None if seg["end"] is None else seg["end"] - seg["start"]
        at = seg["network_start"]
        table.add_row(
            f"#{seg['trial_number']}",
            f"{seg['start']}-{end}",
            f"{at}-{'end' if length is None else at + length}",
            str(seg["generation"]),
            ", ".join(f"{k}={fmt.number(v, 3)}" for k, v in seg["parameters"].items()),
        )
    return table


def print_report(report: Mapping[str, Any], console: Console) -> None:
    console.print(comparison_title(report), highlight=False, soft_wrap=True)
    console.print(comparison_table(report))
    for line in compute_lines(report):
        console.print(line, highlight=False, soft_wrap=True)
    console.print("cross-evaluation: each arm's best policy on both objectives")
    console.print(cross_table(report))
    for arm, summary in report["arms"].items():
        table = lineage_table(arm, summary)
        if table is not None:
            console.print(table)
