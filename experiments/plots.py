"""PNG figures of an experiment (matplotlib, no display needed):

- learning_curves.png: fitness (left) and the other objective (right) against training steps,
  for the best trial of HP and AutoRL and for HT as the mean and spread over its seeds (the
  paper's Figure 1, with its cross-evaluation in the right panel);
- optimization_history.png: each trial's fitness by trial number, with the best so far;
- sorted_trials.png: each arm's trials sorted by fitness (the paper's Figure 3 c, f);
- best_vs_steps.png: each arm's best fitness so far against the training steps it spent (the
  paper's "better policies faster");
- reward_weights.png: each reward weight of the AutoRL trials against their fitness;
- hyperparameters.png: the same for the HP arm's hyperparameters;
- parameter_importance.png: each searched parameter's random-forest importance, per arm
  (experiments/analysis.py);
- population_schedule.png (with the PBT arm): each member's θ over its training steps (the
  learned reward schedules) and, in black, the schedule the best member's network was trained
  through, its lineage (client/population.py).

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

from .experiment import ARM_LABELS, arm_label
from .report import ArmData, population_summary, stopped_early

# The paper's colours: HT green, HP blue, AutoRL orange; and PBT purple.
COLORS = {"ht": "#2CA02C", "hp": "#1F77C4", "autorl": "#FF7F0E", "pbt": "#9467BD"}
_METRIC_LABELS = {
    "task_objective_mean": "task objective",
    "standard_return_mean": "standard return",
}


def _label(arm: str, data: ArmData) -> str:
    return arm_label(arm, data.study.population.rule)


def steps_text(value: float, _pos: object = None) -> str:
    """Training steps on an axis, short enough that 6 ticks never run into each other."""
    for scale, suffix in ((1e6, "M"), (1e3, "k")):
        if abs(value) >= scale:
            return f"{value / scale:g}{suffix}"
    return f"{value:g}"


def _steps_axis(ax: Axes, label: str) -> None:
    ax.xaxis.set_major_formatter(FuncFormatter(steps_text))
    ax.set_xlabel(label)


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
    label = f"{_label(arm, data)} best (#{best.number})"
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
            label += f" = {_label(same[0], arms[same[0]])}'s"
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
        _steps_axis(ax, "training steps")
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
        _scatter(ax, xs, ys, [stopped_early(t) for t in done], color, label=_label(arm, data))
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


def sorted_trials(arms: Mapping[str, ArmData], path: Path) -> Path:
    """The paper's Figure 3 (c, f): each arm's completed trials sorted by fitness, best first,
    against their rank: how much of an arm's population is good, not only its best."""
    fig = Figure(figsize=(7, 4), layout="constrained")
    ax = fig.subplots()
    for arm, data in arms.items():
        done = data.completed  # best first
        if not done:
            continue
        ys = [float(t.value or 0.0) for t in done]
        xs = list(range(1, len(ys) + 1))
        color = COLORS.get(arm, "grey")
        ax.plot(xs, ys, color=color, alpha=0.8, label=f"{_label(arm, data)} ({len(ys)})")
        _scatter(ax, xs, ys, [stopped_early(t) for t in done], color)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("rank (1: the arm's best trial)")
    ax.set_ylabel("fitness")
    ax.set_title("trials sorted by fitness (hollow: stopped early)")
    ax.grid(alpha=0.3)
    if ax.has_data():
        ax.legend(fontsize="small")
    fig.savefig(path, dpi=110)
    return path


def _steps_spent(t: Any) -> int:
    # A copy of an identical training (server/reuse.py) cost nothing.
    if getattr(t, "reused_from", None) is not None:
        return 0
    return int((t.metrics or {}).get("train_steps", 0))


def best_by_steps(data: ArmData) -> tuple[list[int], list[float]]:
    """(training steps spent, best fitness so far) after each completed trial, in the order
    they finished: a stopped trial cost only the steps it trained, a reused one nothing."""
    done = sorted(
        (t for t in data.trials if t.state == "completed" and t.value is not None),
        key=lambda t: (t.completed_at is None, t.completed_at, t.number),
    )
    sign = 1.0 if data.study.goal == "maximize" else -1.0
    spent, best, xs, ys = 0, float("-inf"), [], []
    for t in done:
        spent += _steps_spent(t)
        best = max(best, sign * float(t.value or 0.0))
        xs.append(spent)
        ys.append(sign * best)
    return xs, ys


def best_vs_steps(arms: Mapping[str, ArmData], path: Path) -> Path:
    """The paper's "better policies faster": each arm's best fitness so far against the training
    steps it had spent (best_by_steps)."""
    fig = Figure(figsize=(7, 4), layout="constrained")
    ax = fig.subplots()
    for arm, data in arms.items():
        xs, ys = best_by_steps(data)
        if not xs:
            continue
        ax.step(xs, ys, where="post", color=COLORS.get(arm, "grey"), label=_label(arm, data))
        ax.scatter(xs[-1:], ys[-1:], color=COLORS.get(arm, "grey"), s=18)
    _steps_axis(ax, "training steps spent by the arm")
    ax.set_ylabel("best fitness so far")
    ax.set_title("best fitness against compute (trials in the order they finished)")
    ax.grid(alpha=0.3)
    if ax.has_data():
        ax.legend(fontsize="small")
    fig.savefig(path, dpi=110)
    return path


def write_plots(arms: Mapping[str, ArmData], out_dir: Path) -> list[Path]:
    """Every figure that the data allows, into out_dir; returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    objective = next(iter(arms.values())).study.config.get("objective", "task")
    written = [
        learning_curves(arms, out_dir / "learning_curves.png", objective=objective),
        optimization_history(arms, out_dir / "optimization_history.png"),
        sorted_trials(arms, out_dir / "sorted_trials.png"),
        best_vs_steps(arms, out_dir / "best_vs_steps.png"),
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
    if "pbt" in arms and arms["pbt"].study.population.rule != "none":
        p = population_schedule(arms["pbt"], out_dir / "population_schedule.png")
        written += [p] if p else []
    return written


def _step_line(points: Sequence[tuple[int, float]], end: int) -> tuple[list[int], list[float]]:
    xs = [s for s, _ in points] + [end]
    ys = [v for _, v in points] + [points[-1][1]]
    return xs, ys


def population_schedule(data: ArmData, path: Path) -> Path | None:
    """One panel per parameter: every member's value over its own steps (thin), and the best
    member's lineage over its network's steps (black): the reward schedule that made it."""
    summary = population_summary(data)
    names = [p.name for p in data.study.parameters if p.type != "categorical"]
    if summary is None or not names:
        return None
    end = int(data.study.config.get("train_steps") or 1)
    fig = Figure(figsize=(3.4 * len(names), 3.2), layout="constrained")
    axes = fig.subplots(1, len(names), squeeze=False)[0]
    color = COLORS["pbt"]
    for ax, spec in zip(axes, [p for p in data.study.parameters if p.name in names], strict=True):
        for points in summary["schedules"].values():
            line = [(s, float(p[spec.name])) for s, p in points if spec.name in p]
            if line:
                ax.step(*_step_line(line, end), where="post", color=color, alpha=0.45, lw=1)
        chain = [
            (seg["network_start"], float(seg["parameters"][spec.name]))
            for seg in summary["best_lineage"]
            if spec.name in seg["parameters"]
        ]
        if chain:
            last = summary["best_lineage"][-1]
            stop = last["network_start"] + (last["end"] or end) - last["start"]
            ax.step(*_step_line(chain, stop), where="post", color="black", lw=2, label="best")
        if spec.scale == "log":
            ax.set_yscale("log")
        _steps_axis(ax, "training steps")
        ax.set_title(spec.name)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("value in effect")
    if axes[0].has_data():
        axes[0].legend(fontsize="small")
    fig.suptitle(
        f"{str(summary['rule']).upper()}: each member's schedule (purple) and the best "
        f"member's lineage (black; {summary['exploits']} exploits)"
    )
    fig.savefig(path, dpi=110)
    return path


def confirm_plot(
    report: Mapping[str, Any], fitness: Mapping[str, Mapping[int, float]], path: Path
) -> Path:
    """A confirmation's every seed: one column per configuration (the hand-tuned pool first),
    each seed a dot (jittered sideways by a fixed rule, not at random), a box over them, the
    mean as a bar, and the threshold as a dashed line."""
    path.parent.mkdir(parents=True, exist_ok=True)
    labels = [k for k in report["configurations"] if fitness.get(k)]
    fig = Figure(figsize=(1.6 + 1.5 * len(labels), 4.2), layout="constrained")
    ax = fig.subplots()
    data = [sorted(fitness[k].values()) for k in labels]
    ax.boxplot(data, positions=range(len(labels)), widths=0.5, showfliers=False)
    for i, (label, values) in enumerate(zip(labels, data, strict=True)):
        color = COLORS["ht"] if label == "ht" else COLORS["autorl" if "autorl" in label else "hp"]
        xs = [i + 0.18 * ((j % 7) / 3 - 1) for j in range(len(values))]
        ax.scatter(xs, values, s=14, color=color, alpha=0.75, zorder=3)
        ax.hlines(statistics.fmean(values), i - 0.3, i + 0.3, color="black", lw=2, zorder=4)
    if report.get("threshold") is not None:
        ax.axhline(report["threshold"], ls="--", color="grey", lw=1)
    names = [
        f"{k}\n(n={len(fitness[k])})" if k != "ht" else f"hand-tuned\n(n={len(fitness[k])})"
        for k in labels
    ]
    ax.set_xticks(range(len(labels)), names)
    ax.set_ylabel("fitness (each seed)")
    ax.grid(alpha=0.3, axis="y")
    ax.set_title(
        f"{report['confirmation']}: {report['task']} {str(report['algorithm']).upper()}, "
        f"{report['train_steps']} steps; bar = mean"
    )
    fig.savefig(path, dpi=110)
    return path
