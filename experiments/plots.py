"""PNG figures of an experiment (matplotlib, no display needed):

- learning_curves.png: fitness (left) and the other objective (right) against training steps,
  for the best trial of HP and AutoRL and for HT as the mean and spread over its seeds (the
  paper's Figure 1, with its cross-evaluation in the right panel);
- optimization_history.png: each trial's fitness by trial number, with the best so far;
- reward_weights.png: each reward weight of the AutoRL trials against their fitness;
- hyperparameters.png: the same for the HP arm's hyperparameters;
- parameter_importance.png: each searched parameter's random-forest importance, per arm
  (experiments/analysis.py).

Trials stopped early by the study's rule are drawn hollow: their fitness is that of a policy
trained less than the budget.
"""

from __future__ import annotations

import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from matplotlib.axes import Axes
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, LogLocator, MaxNLocator, NullFormatter

from .experiment import ARM_LABELS
from .report import ArmData, stopped_early

# The paper's colours: HT green, HP blue, AutoRL orange.
COLORS = {"ht": "#2CA02C", "hp": "#1F77C4", "autorl": "#FF7F0E"}
_METRIC_LABELS = {
    "task_objective_mean": "task objective",
    "standard_return_mean": "standard return",
}


def _curve(points: list[Any], key: str) -> tuple[list[int], list[float]]:
    pts = sorted((m.step, m.metrics[key]) for m in points if key in m.metrics)
    return [s for s, _ in pts], [v for _, v in pts]


def _final_point(data: ArmData, trial_id: int, key: str) -> tuple[int, float] | None:
    trial = next((t for t in data.trials if t.id == trial_id), None)
    if trial is None or not trial.metrics or key not in trial.metrics:
        return None
    return int(trial.metrics.get("train_steps", 0)), trial.metrics[key]


def _plot_seed_band(ax: Axes, data: ArmData, key: str, color: str) -> None:
    """HT's spread over its seeds: mean and one standard deviation at the steps they share."""
    curves = [dict(zip(*_curve(pts, key), strict=True)) for pts in data.curves.values()]
    steps = sorted(set.intersection(*(set(c) for c in curves)))
    if not steps:
        return
    mean = [statistics.fmean(c[s] for c in curves) for s in steps]
    std = [statistics.pstdev([c[s] for c in curves]) for s in steps]
    lo = [m - d for m, d in zip(mean, std, strict=True)]
    hi = [m + d for m, d in zip(mean, std, strict=True)]
    ax.plot(steps, mean, color=color, linestyle="--", alpha=0.8, label=f"HT mean of {len(curves)}")
    ax.fill_between(steps, lo, hi, color=color, alpha=0.15)


def _best_curve(arm: str, data: ArmData, key: str) -> tuple[list[int], list[float], str] | None:
    """The arm's best trial's curve (its final evaluation as the last point) and its label."""
    best = data.best
    if best is None or best.id not in data.curves:
        return None
    steps, values = _curve(data.curves[best.id], key)
    final = _final_point(data, best.id, key)
    if final is not None and (not steps or final[0] > steps[-1]):
        steps, values = [*steps, final[0]], [*values, final[1]]
    label = f"{ARM_LABELS[arm]} best (#{best.number})"
    if stopped_early(best):
        label += ", stopped early"
    return steps, values, label


def _plot_best_curves(ax: Axes, arms: Mapping[str, ArmData], key: str) -> None:
    """Each arm's best curve. Arms whose best is the same agent (the hand-tuned seed trial is
    trial 0 of every arm) draw the same line: the later ones are drawn thinner on top of the
    earlier, so that every arm's colour shows, and their labels say so."""
    curves = {arm: c for arm, data in arms.items() if (c := _best_curve(arm, data, key))}
    for arm, (steps, values, label) in curves.items():
        same = [a for a, c in curves.items() if (c[0], c[1]) == (steps, values)]
        later = len(same) - 1 - same.index(arm)  # identical curves still to be drawn over it
        if same.index(arm) > 0:
            label += f" = {ARM_LABELS[same[0]]}'s"
        ax.plot(
            steps,
            values,
            color=COLORS.get(arm, "grey"),
            marker=".",
            linewidth=1.5 + 2.5 * later,
            markersize=6 + 4 * later,
            label=label,
        )


def learning_curves(arms: Mapping[str, ArmData], path: Path, *, objective: str) -> Path:
    fitness_key = "task_objective_mean" if objective == "task" else "standard_return_mean"
    other_key = "standard_return_mean" if objective == "task" else "task_objective_mean"
    fig = Figure(figsize=(11, 4), layout="constrained")
    for ax, key, title in zip(
        fig.subplots(1, 2),
        (fitness_key, other_key),
        ("fitness", "cross-evaluation"),
        strict=True,
    ):
        ht = arms.get("ht")
        if ht is not None and len(ht.curves) > 1:
            _plot_seed_band(ax, ht, key, COLORS["ht"])
        _plot_best_curves(ax, arms, key)
        ax.set_xlabel("training steps")
        ax.set_ylabel(_METRIC_LABELS[key])
        ax.set_title(f"{title}: {_METRIC_LABELS[key]}")
        ax.grid(alpha=0.3)
        if ax.has_data():
            ax.legend(fontsize="small")
    fig.savefig(path, dpi=110)
    return path


def optimization_history(arms: Mapping[str, ArmData], path: Path) -> Path:
    fig = Figure(figsize=(7, 4), layout="constrained")
    ax = fig.subplots()
    for arm, data in arms.items():
        done = [t for t in data.trials if t.state == "completed" and t.value is not None]
        points = [(t.number, float(t.value or 0.0)) for t in done]  # None filtered out above
        if not points:
            continue
        color = COLORS.get(arm, "grey")
        xs, ys = zip(*points, strict=True)
        _scatter(ax, xs, ys, [stopped_early(t) for t in done], color, label=ARM_LABELS[arm])
        running, best = [], float("-inf")
        for v in ys:
            best = max(best, v)
            running.append(best)
        ax.step(xs, running, where="post", color=color, alpha=0.9)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("trial number")
    ax.set_ylabel("fitness")
    ax.set_title("optimization history (dots: trials, hollow: stopped early; line: best so far)")
    ax.grid(alpha=0.3)
    if ax.has_data():
        ax.legend(fontsize="small")
    fig.savefig(path, dpi=110)
    return path


def parameters_vs_fitness(data: ArmData, path: Path, *, title: str) -> Path | None:
    """One panel per parameter: its value in each completed trial against the trial's fitness."""
    done = [t for t in data.trials if t.state == "completed" and t.value is not None]
    names = [p.name for p in data.study.parameters if p.type != "categorical"]
    if not done or not names:
        return None
    fig = Figure(figsize=(3.2 * len(names), 3.2), layout="constrained")
    axes = fig.subplots(1, len(names), squeeze=False)[0]
    best = data.best
    color = COLORS.get(data.arm, "grey")
    for ax, spec in zip(axes, [p for p in data.study.parameters if p.name in names], strict=True):
        having = [t for t in done if spec.name in t.parameters]
        xs = [float(t.parameters[spec.name]) for t in having]
        ys = [float(t.value or 0.0) for t in having]
        _scatter(ax, xs, ys, [stopped_early(t) for t in having], color)
        if best is not None and spec.name in best.parameters:
            ax.scatter([best.parameters[spec.name]], [best.value], color="black", marker="*", s=90)
        if spec.scale == "log":
            _log_axis(ax)
        ax.set_xlabel(spec.name)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("fitness")
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    return path


def _log_axis(ax: Axes) -> None:
    """A log x axis whose labels fit a narrow panel: matplotlib labels minor ticks too when the
    range is under two decades (a learning rate's 6e-5..4e-4 gave four overlapping labels): at
    most three labels, 1, 2 and 5 times the powers of ten, none on minor ticks."""
    ax.set_xscale("log")
    ax.xaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0), numticks=3))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:.0e}".replace("e-0", "e-")))
    ax.xaxis.set_minor_formatter(NullFormatter())


def _scatter(
    ax: Axes,
    xs: Sequence[float],
    ys: Sequence[float],
    stopped: Sequence[bool],
    color: str,
    label: str | None = None,
) -> None:
    """Trials as dots; those stopped early hollow. (The transparency goes into the colours: a
    scatter's `alpha` would turn "none" faces black.)"""
    filled, hollow = to_rgba(color, 0.7), (0.0, 0.0, 0.0, 0.0)
    faces = [hollow if s else filled for s in stopped]
    ax.scatter(xs, ys, edgecolors=[filled] * len(faces), facecolors=faces, s=18, label=label)


def importance_plot(importance: Mapping[str, Mapping[str, float]], path: Path) -> Path | None:
    """One horizontal bar chart per arm: which parameters the fitness depends on."""
    if not importance:
        return None
    fig = Figure(figsize=(4.2 * len(importance), 3.2), layout="constrained")
    axes = fig.subplots(1, len(importance), squeeze=False)[0]
    for ax, (arm, values) in zip(axes, importance.items(), strict=True):
        names = sorted(values, key=lambda n: values[n])
        ax.barh(names, [values[n] for n in names], color=COLORS.get(arm, "grey"))
        ax.set_xlim(0, 1)
        ax.set_xlabel("importance (share of explained variance)")
        ax.set_title(ARM_LABELS.get(arm, arm))
        ax.grid(alpha=0.3, axis="x")
    fig.suptitle("parameter importance (random forest over the trials)")
    fig.savefig(path, dpi=110)
    return path


def write_plots(arms: Mapping[str, ArmData], out_dir: Path) -> list[Path]:
    """Every figure that the data allows, into out_dir; returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    objective = next(iter(arms.values())).study.config.get("objective", "task")
    written = [
        learning_curves(arms, out_dir / "learning_curves.png", objective=objective),
        optimization_history(arms, out_dir / "optimization_history.png"),
    ]
    if "autorl" in arms:
        p = parameters_vs_fitness(
            arms["autorl"], out_dir / "reward_weights.png", title="AutoRL: reward weight vs fitness"
        )
        written += [p] if p else []
    if "hp" in arms:
        p = parameters_vs_fitness(
            arms["hp"], out_dir / "hyperparameters.png", title="HP: hyperparameter vs fitness"
        )
        written += [p] if p else []
    return written
