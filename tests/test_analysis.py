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
from rich.console import Console

from autorl.cli.main import main
from autorl.client.models import Study, Trial
from autorl.experiments.analysis import (
    compare,
    figure3,
    interval,
    parameter_importance,
    print_compare,
    retrain_summary,
)
from autorl.experiments.plots import importance_plot, steps_text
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
    one, two = interval([5.0]), interval([5.0, 7.0])
    assert (one["n"], one["mean"], one["ci"]) == (1, 5.0, None)
    # two values: a t interval of +-12.7 sd says nothing; none is given, and why
    assert two["ci"] is None and "fewer than 3" in two["why_no_ci"] and two["std"] > 0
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


def test_retrain_summary_compares_the_arms_as_independent_samples() -> None:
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
    d = s["differences"]["autorl_minus_ht"]
    assert d["diff"] == pytest.approx(9.5 / 3 - 2.0)
    assert (d["wins"], d["losses"], d["ties"]) == (3, 0, 0)  # by seed, descriptive
    assert d["ci_low"] <= d["diff"] <= d["ci_high"] and 0 < d["p"] <= 1
    # Welch's standard error: the detectable effect scales with it
    se = math.sqrt(np.var([2, 4, 3.5], ddof=1) / 3 + np.var([1, 2, 3], ddof=1) / 3)
    assert d["se"] == pytest.approx(se) and d["detectable"] > 2 * se
    hp = s["differences"]["hp_minus_ht"]  # two HP seeds: no interval, and why
    assert hp["diff"] == pytest.approx(1.75 - 2.0) and "ci_low" not in hp and hp["why_no_ci"]
    assert hp["seeds"] == 2  # the infeasible seed is in no comparison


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


def retrained(values: dict[str, list[float]]) -> dict[str, Any]:
    return {"arms": {arm: {"values": vs} for arm, vs in values.items()}}


def test_compare_takes_the_run_as_the_unit() -> None:
    reports = [
        report(
            0,
            "task",
            {"ht": 1.0, "hp": 2.0, "autorl": 3.0},
            compute={"saved_fraction": 0.4, "saved_fraction_of_budget": 0.3},
            retrain=retrained({"ht": [1.0, 3.0], "autorl": [4.0, 4.0]}),  # run mean diff +2
        ),
        report(
            1,
            "task",
            {"ht": 2.0, "hp": 2.0, "autorl": 2.5},
            compute={"saved_fraction": 0.5, "saved_fraction_of_budget": 0.4},
            retrain=retrained({"ht": [5.0, 5.0], "autorl": [4.0, 5.0]}),  # -0.5
        ),
        report(
            2,
            "task",
            {"ht": 3.0, "hp": 1.0, "autorl": 4.0},
            retrain=retrained({"ht": [2.0, 2.0], "autorl": [2.0, 2.0]}),  # 0: a tie
        ),
    ]
    out = compare(reports)
    assert out["seeds"] == [0, 1, 2] and out["arms"]["ht"]["best"]["mean"] == 2.0
    assert out["arms"]["ht"]["best"]["ci"] == pytest.approx(T_975_DF2 / math.sqrt(3))
    assert out["arms"]["autorl"]["top_mean"]["mean"] == pytest.approx(9.5 / 3 - 1)
    vs_ht = out["paired"]["autorl_minus_ht"]  # 2, 0.5, 1
    assert (vs_ht["mean"], vs_ht["wins"], vs_ht["losses"]) == (pytest.approx(3.5 / 3), 3, 0)
    assert vs_ht["p_permutation"] == pytest.approx(2 / 8)  # all + or all -: 2 of 2^3 flips
    assert vs_ht["p_sign"] == pytest.approx(0.25)
    # Re-training seeds are averaged within their run: three values, not six pooled pairs.
    rt = out["retrained"]["autorl_minus_ht"]
    assert rt["by_run"] == [2.0, -0.5, 0.0] and rt["n"] == 3
    assert (rt["wins"], rt["losses"], rt["ties"]) == (1, 1, 1)
    assert rt["ci"] == pytest.approx(T_975_DF2 * np.std([2, -0.5, 0], ddof=1) / math.sqrt(3))
    assert rt["detectable"] > rt["ci"]  # 80% power needs more than the interval's half-width
    assert out["compute_saved_fraction"]["mean"] == pytest.approx(0.45)
    assert out["compute_saved_fraction_of_budget"]["mean"] == pytest.approx(0.35)
    assert out["pooled_despite"] == []
    two = compare(reports[:2])["retrained"]["autorl_minus_ht"]
    assert two["ci"] is None and "fewer than 3" in two["why_no_ci"]


def test_compare_adds_the_pbt_arm_where_the_runs_have_it() -> None:
    three = [report(s, "task", {"ht": 1.0 + s, "hp": 2.0, "autorl": 3.0}) for s in range(3)]
    assert set(compare(three)["paired"]) == {"autorl_minus_ht", "autorl_minus_hp", "hp_minus_ht"}
    four = [
        report(s, "task", {"ht": 1.0, "hp": 2.0, "autorl": 3.0, "pbt": 3.0 + s}) for s in range(3)
    ]
    out = compare(four)
    assert out["arms"]["pbt"]["best"]["mean"] == pytest.approx(4.0)
    vs_autorl = out["paired"]["pbt_minus_autorl"]  # 0, 1, 2
    assert (vs_autorl["mean"], vs_autorl["wins"], vs_autorl["ties"]) == (pytest.approx(1.0), 2, 1)
    assert out["paired"]["pbt_minus_ht"]["mean"] == pytest.approx(3.0)
    assert "pbt_minus_ht" not in out["retrained"]  # the PBT arm is never re-trained


@pytest.mark.parametrize("rule", ["pbt", "pb2"])
def test_compare_names_the_fourth_arm_by_its_rule(rule: str) -> None:
    four = [
        report(
            s,
            "task",
            {"ht": 1.0, "hp": 2.0, "autorl": 3.0, "pbt": 3.0 + s},
        )
        for s in range(3)
    ]
    for r in four:
        r["arms"]["pbt"]["population"] = {"rule": rule}
    out = compare(four)
    assert out["labels"] == {"ht": "HT", "hp": "HP", "autorl": "AutoRL", "pbt": rule.upper()}
    console = Console(record=True, width=200)
    print_compare(out, console)
    text = console.export_text()
    assert f"{rule.upper()} - AutoRL" in text
    assert ("PB2" in text) == (rule == "pb2")


def test_steps_on_a_plot_axis_are_short() -> None:
    assert [steps_text(v) for v in (0, 512, 20_000, 100_000, 150_500, 2_500_000)] == [
        "0",
        "512",
        "20k",
        "100k",
        "150.5k",
        "2.5M",
    ]


def test_compare_refuses_what_is_not_one_experiment_unless_forced() -> None:
    a = report(0, "task", {"ht": 1.0})
    b = report(1, "task", {"ht": 2.0})
    with pytest.raises(ValueError, match="given 2 times"):
        compare([a, a])
    other = {**b, "train_steps": 999}
    with pytest.raises(ValueError, match="train_steps: None vs 999"):
        compare([a, other])
    definitions = [{"trials": 6, "seed": 0}, {"trials": 8, "seed": 1}]
    with pytest.raises(ValueError, match="trials: 6 vs 8"):
        compare([a, b], definitions)
    assert compare([a, b], [{"trials": 6, "seed": 0}, {"trials": 6, "seed": 1}])["runs"]
    forced = compare([a, a], force=True)
    assert forced["pooled_despite"] == ["run 'exp-s0-task' is given 2 times"]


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
    out = " ".join(console.export_text().split())  # (the title may wrap)
    assert "2.5 (n=1)" in out and "± 0" not in out
    assert "1 fresh seed (" in out and "1 fresh seeds" not in out


def test_best_fitness_against_the_steps_spent(tmp_path: Path) -> None:
    from datetime import datetime, timedelta, timezone

    from autorl.experiments.plots import best_by_steps, best_vs_steps, sorted_trials

    t0 = datetime(2026, 1, 1, tzinfo=timezone.utc)
    rows = [  # (number, fitness, steps trained, finished after, reused from)
        (0, 1.0, 1000, 3, None),
        (1, 3.0, 400, 1, None),  # stopped early at 400 steps, finished first
        (2, 2.0, 1000, 2, None),
        (3, 5.0, 1000, 4, 0),  # a copy of an identical training: cost nothing
    ]
    trials = [
        trial(n, {}, v).model_copy(
            update={
                "metrics": {"fitness": v, "train_steps": steps},
                "completed_at": t0 + timedelta(minutes=after),
                "reused_from": reused,
            }
        )
        for n, v, steps, after, reused in rows
    ]
    data = ArmData("autorl", study("x-autorl", [], 4), trials)
    assert best_by_steps(data) == ([400, 1400, 2400, 2400], [3.0, 3.0, 3.0, 5.0])
    for plot in (best_vs_steps, sorted_trials):
        out = plot({"autorl": data}, tmp_path / f"{plot.__name__}.png")
        assert out.read_bytes().startswith(b"\x89PNG")
