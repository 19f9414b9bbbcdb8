"""The report's answers beyond the search (experiments/analysis.py): parameter importance with
scikit-learn, 95% intervals, the re-trained comparison paired by seed, `autorl compare` over
runs and the paper's Figure 3. Pure functions of the server's data or of report.json: the data
here is built from the wire models (the e2e run in test_experiment.py covers the real thing)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from autorl.cli.main import main
from autorl.client.models import Study, Trial
from autorl.experiments.analysis import (
    compare,
    figure3,
    interval,
    parameter_importance,
    retrain_summary,
)
from autorl.experiments.plots import importance_plot
from autorl.experiments.report import ArmData
from autorl.rl.tasks import reward_space

T_975_DF2 = 4.302652729911275  # scipy.stats.t.ppf(0.975, 2)


def study(name: str, parameters: list[dict[str, Any]], trials: int) -> Study:
    return Study.model_validate(
        {
            "id": 1,
            "name": name,
            "state": "completed",
            "goal": "maximize",
            "metric": "fitness",
            "algorithm": "gp_bandit",
            "parameters": parameters,
            "max_trials": trials,
            "parallel_trials": 2,
            "seed": 0,
            "config": {},
        }
    )


def trial(number: int, parameters: dict[str, Any], value: float | None) -> Trial:
    return Trial(
        id=100 + number,
        study_id=1,
        number=number,
        state="completed" if value is not None else "infeasible",
        parameters=parameters,
        value=value,
        metrics={"fitness": value} if value is not None else None,
    )


def test_interval_is_the_student_t_interval() -> None:
    s = interval([1.0, 2.0, 3.0])
    assert (s["n"], s["mean"], s["std"]) == (3, 2.0, 1.0)
    assert s["ci"] == pytest.approx(T_975_DF2 / math.sqrt(3))
    assert interval([5.0]) == {"n": 1, "mean": 5.0, "std": None, "ci": None}
    assert interval([])["mean"] is None


def test_importance_finds_the_parameter_the_fitness_depends_on() -> None:
    rng = np.random.default_rng(0)
    space = reward_space("Walker2d-v5")
    trials = []
    for n in range(24):
        params = {"achievement": rng.uniform(0, 2), "cost": rng.uniform(0.01, 100)}
        params["survival"] = rng.uniform(0, 2)
        trials.append(trial(n, params, 3.0 * params["achievement"] + rng.normal(0, 0.05)))
    data = ArmData("autorl", study("x-autorl", space, 24), trials)
    imp = parameter_importance(data)
    assert imp is not None and set(imp) == {"achievement", "cost", "survival"}
    assert sum(imp.values()) == pytest.approx(1.0)
    assert imp["achievement"] > 0.8 > imp["cost"] + imp["survival"]
    assert parameter_importance(data) == imp  # seeded: the same forest
    few = ArmData("autorl", data.study, trials[:3])
    assert parameter_importance(few) is None  # too few trials to say anything
    flat = ArmData(
        "autorl", data.study, [trial(n, t.parameters, 1.0) for n, t in enumerate(trials)]
    )
    assert parameter_importance(flat) is None  # a fitness that never changed


def test_importance_plot(tmp_path: Path) -> None:
    path = importance_plot(
        {"hp": {"gamma": 0.7, "learning_rate": 0.3}, "autorl": {"achievement": 1.0}},
        tmp_path / "imp.png",
    )
    assert path is not None and path.read_bytes().startswith(b"\x89PNG")
    assert importance_plot({}, tmp_path / "none.png") is None


def test_retrain_summary_pairs_the_arms_by_seed() -> None:
    values: dict[str, list[float | None]] = {
        "ht": [1.0, 2.0, 3.0],
        "hp": [1.5, 2.0, None],
        "autorl": [2.0, 4.0, 3.5],
    }
    retrain = {
        arm: ArmData(
            arm,
            study(f"x-{arm}-retrain", [], 3),
            [trial(n, {"w": 1.0}, v) for n, v in enumerate(vs)],
        )
        for arm, vs in values.items()
    }
    s = retrain_summary(retrain)
    assert s["seeds"] == 3 and s["arms"]["hp"]["values"] == [1.5, 2.0, None]
    assert s["arms"]["autorl"]["mean"] == pytest.approx(9.5 / 3)
    d = s["paired"]["autorl_minus_ht"]  # differences 1, 2, 0.5
    assert (d["n"], d["wins"]) == (3, 3) and d["mean"] == pytest.approx(3.5 / 3)
    assert d["ci"] == pytest.approx(T_975_DF2 * np.std([1, 2, 0.5], ddof=1) / math.sqrt(3))
    assert s["paired"]["hp_minus_ht"]["n"] == 2  # the infeasible seed pairs with nothing


def report(seed: int, objective: str, best: dict[str, float], **extra: Any) -> dict[str, Any]:
    return {
        "experiment": f"exp-s{seed}-{objective}",
        "task": "Hopper-v5",
        "algorithm": "ppo",
        "objective": objective,
        "seed": seed,
        "top": 5,
        "arms": {arm: {"best_fitness": v, "top_mean": v - 1.0} for arm, v in best.items()},
        "cross_evaluation": {
            arm: {"task_objective_mean": v, "standard_return_mean": 100 * v}
            for arm, v in best.items()
        },
        **extra,
    }


def test_compare_aggregates_runs_and_pairs_by_run() -> None:
    reports = [
        report(0, "task", {"ht": 1.0, "hp": 2.0, "autorl": 3.0}, compute={"saved_fraction": 0.4}),
        report(1, "task", {"ht": 2.0, "hp": 2.0, "autorl": 2.5}, compute={"saved_fraction": 0.5}),
        report(2, "task", {"ht": 3.0, "hp": 1.0, "autorl": 4.0}),
    ]
    out = compare(reports)
    assert out["seeds"] == [0, 1, 2] and out["arms"]["ht"]["best"]["mean"] == 2.0
    assert out["arms"]["ht"]["best"]["ci"] == pytest.approx(T_975_DF2 / math.sqrt(3))
    assert out["arms"]["autorl"]["top_mean"]["mean"] == pytest.approx(9.5 / 3 - 1)
    vs_ht = out["paired"]["autorl_minus_ht"]  # 2, 0.5, 1
    assert (vs_ht["mean"], vs_ht["wins"]) == (pytest.approx(3.5 / 3), 3)
    assert out["paired"]["autorl_minus_hp"]["wins"] == 3
    assert out["compute_saved_fraction"]["mean"] == pytest.approx(0.45)
    assert out["retrained_paired"] == {}
    with pytest.raises(ValueError, match="one experiment"):
        compare([*reports, report(3, "standard", {"ht": 1.0})])


def test_figure3_and_the_compare_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    task = report(0, "task", {"ht": 1.0, "hp": 2.0, "autorl": 3.0})
    standard = report(0, "standard", {"ht": 1.2, "hp": 1.5, "autorl": 0.5})
    fig = figure3([task, standard])
    rows = {(r["arm"], r["optimised_for"]): r for r in fig["rows"]}
    assert sorted(rows, key=str) == sorted(
        [("ht", None), ("hp", "task"), ("hp", "standard"), ("autorl", "task"),
         ("autorl", "standard")], key=str
    )  # fmt: skip
    assert rows[("autorl", "standard")]["standard_return_mean"]["mean"] == pytest.approx(50.0)
    assert rows[("ht", None)]["task_objective_mean"]["n"] == 2  # HT from both runs
    with pytest.raises(ValueError, match="each objective"):
        figure3([task])

    folders = []
    for r in (task, standard):
        folder = tmp_path / r["experiment"]
        folder.mkdir()
        (folder / "report.json").write_text(json.dumps(r))
        folders.append(str(folder))
    assert main(["compare", *folders, "--out", str(tmp_path / "cmp")]) == 0
    printed = capsys.readouterr().out
    assert "Figure 3" in printed and "AutoRL - HT" in printed
    saved = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert set(saved) == {"task", "standard", "figure3"}
    assert main(["compare", str(tmp_path / "nothing")]) != 0


def test_one_value_has_no_spread_and_one_seed_is_singular() -> None:
    """A top-1 mean prints without "± 0" (one trial has no spread to show, not a spread of 0),
    and one re-training seed is "1 fresh seed"."""
    from rich.console import Console

    from autorl.experiments.analysis import print_retrain
    from autorl.experiments.report import comparison_table

    arm = {
        "completed": 1,
        "max_trials": 1,
        "infeasible": 0,
        "failed": 0,
        "best": None,
        "best_fitness": 2.5,
        "top_mean": 2.5,
        "top_std": 0.0,
        "top_n": 1,
    }
    report = {"top": 5, "arms": {"ht": arm}, "improvement_percent": {}}
    console = Console(width=200, record=True)
    console.print(comparison_table(report))
    print_retrain(
        {
            "seeds": 1,
            "arms": {"ht": {"values": [2.5], "mean": 2.5, "ci": None, "n": 1}},
            "paired": {},
        },
        console,
    )
    out = console.export_text()
    assert "2.5 (n=1)" in out and "± 0" not in out
    assert "1 fresh seed " in out and "1 fresh seeds" not in out
