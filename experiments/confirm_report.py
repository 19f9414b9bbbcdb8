"""The report of a confirmation: each configuration's distribution over its seeds, and its
difference from the hand-tuned pool with the statistics of experiments/stats.py.

report.json holds every seed's value (so anything here can be recomputed), per configuration
the description, the threshold rate, and against the pool: the difference in means with a
bootstrap interval and a permutation p, the difference in threshold rates with Fisher's p, and
the smallest difference the run could detect at 80% power. plots/confirm.png shows every seed.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from autorl.client import Client
from autorl.client import formatting as fmt
from autorl.client.models import Trial

from . import stats
from .confirm import HT_LABEL, Confirmation

__all__ = ["confirm_report", "print_confirm_report", "save_confirm_report"]

REPORT_FILE = "report.json"
PLOT_FILE = "confirm.png"
METRICS = ("fitness", "standard_return_mean", "episode_length_mean")


def _values(trials: list[Trial], key: str) -> dict[int, float]:
    out = {}
    for t in trials:
        if t.state != "completed":
            continue
        value = t.value if key == "fitness" else (t.metrics or {}).get(key)
        if value is not None:
            out[t.number] = float(value)
    return out


def confirm_report(
    client: Client, conf: Confirmation
) -> tuple[dict[str, Any], dict[str, dict[int, float]]]:
    """The report, and each label's fitness by trial number (the plot's data)."""
    by_label: dict[str, dict[str, Any]] = {}
    fitness: dict[str, dict[int, float]] = {}
    for label in conf.labels:
        study = client.find_study(conf.study_name(label))
        if study is None:
            continue
        trials = client.all_trials(study.id)
        values = {key: _values(trials, key) for key in METRICS}
        fitness[label] = values["fitness"]
        row: dict[str, Any] = {
            "study": study.name,
            "study_id": study.id,
            "trials": len(trials),
            "completed": len(values["fitness"]),
            "not_completed": {t.number: t.state for t in trials if t.state not in ("completed",)},
            "parameters": trials[0].parameters if trials else {},
            "source": getattr(conf.configuration(label), "source", "hand-tuned"),
            "fitness_by_seed": [values["fitness"].get(n) for n in range(study.max_trials)],
            "fitness": stats.describe(list(values["fitness"].values())),
            "standard_return": stats.describe(list(values["standard_return_mean"].values())),
            "episode_length": stats.describe(list(values["episode_length_mean"].values())),
        }
        if conf.threshold is not None:
            row["above_threshold"] = stats.rate(list(values["fitness"].values()), conf.threshold)
        by_label[label] = row
    pool = list(fitness.get(HT_LABEL, {}).values())
    for label, row in by_label.items():
        if label != HT_LABEL and pool:
            row["minus_ht"] = stats.two_sample(
                list(fitness[label].values()), pool, threshold=conf.threshold
            )
    report = {
        "confirmation": conf.name,
        "task": conf.task,
        "algorithm": conf.algorithm,
        "objective": conf.objective,
        "train_steps": conf.train_steps,
        "eval_episodes": conf.eval_episodes,
        "seed": conf.seed,
        "seeds": conf.seeds,
        "ht_seeds": conf.ht_seeds,
        "threshold": conf.threshold,
        "configurations": by_label,
    }
    return report, fitness


def save_confirm_report(
    report: dict[str, Any], fitness: Mapping[str, Mapping[int, float]], out_dir: Path
) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        from .plots import confirm_plot
    except ImportError:
        report["plots"] = []
    else:
        path = confirm_plot(report, fitness, out_dir / "plots" / PLOT_FILE)
        report["plots"] = [str(path)]
    (out_dir / REPORT_FILE).write_text(json.dumps(report, indent=2))


def _interval(low: float | None, high: float | None) -> str:
    if low is None or high is None:
        return "-"
    return f"[{fmt.number(low, 3)}, {fmt.number(high, 3)}]"


def print_confirm_report(report: Mapping[str, Any], console: Console) -> None:
    threshold = report.get("threshold")
    table = Table(
        "configuration",
        "seeds",
        "mean ± 95% CI",
        "median",
        *(["rate > " + fmt.number(threshold)] if threshold is not None else []),
        "mean - HT [95% bootstrap]",
        "p (perm.)",
        "detectable at 80%",
        title=f"{report['confirmation']}: {report['task']} {str(report['algorithm']).upper()}, "
        f"{report['train_steps']} steps, fitness on {report['eval_episodes']} episodes",
    )
    table.title_justify = "left"
    for label, row in report["configurations"].items():
        f = row["fitness"]
        mean = "-" if f["mean"] is None else fmt.number(f["mean"], 3)
        if f.get("ci") is not None:
            mean += f" ± {fmt.number(f['ci'], 3)}"
        cells = [label, f"{row['completed']}/{row['trials']}", mean, fmt.number(f["median"], 3)]
        if threshold is not None:
            r = row["above_threshold"]
            cells.append(f"{r['k']}/{r['n']}" if r["n"] else "-")
        d = row.get("minus_ht")
        if d and d.get("diff") is not None:
            cells += [
                f"{d['diff']:+.3g} {_interval(d.get('ci_low'), d.get('ci_high'))}",
                fmt.number(d.get("p"), 3) if d.get("p") is not None else "-",
                fmt.number(d.get("detectable"), 3) if d.get("detectable") is not None else "-",
            ]
        else:
            cells += ["-", "-", "-"]
        table.add_row(*cells)
    if not console.is_terminal:  # never squeezed into a pipe's 80 columns: logs are read for it
        console = Console(file=console.file, width=160, highlight=False)
    console.print(table)
