"""A population study's history as people read it (client/population.py: schedules, lineage) and
the experiment's fourth arm, reward PBT (experiments/experiment.py), without training: the
events are built as the server records them; tests/test_pbt.py runs a real population and a
real `autorl run` with the arm."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import pytest

from autorl.client.models import PopulationEvent, StudySpec, Trial
from autorl.client.population import lineage, schedules
from autorl.experiments.experiment import (
    QUICK,
    Experiment,
    ExperimentError,
    arm_of_study_name,
    load_experiment,
)
from autorl.experiments.retrain import retrain_spec

A0, A1, A2 = {"w": 1.0}, {"w": 2.0}, {"w": 0.5}


def trial(tid: int, number: int, parameters: dict[str, Any], steps: int | None = 1000) -> Trial:
    return Trial.model_validate(
        {
            "id": tid,
            "study_id": 1,
            "number": number,
            "state": "completed" if steps is not None else "active",
            "parameters": parameters,
            "metrics": {} if steps is None else {"train_steps": steps},
        }
    )


def event(eid: int, tid: int, step: int, before: dict, after: dict, **kw: Any) -> PopulationEvent:
    exploit = "source_trial_id" in kw
    return PopulationEvent(
        id=eid,
        trial_id=tid,
        trial_number=tid - 10,
        step=step,
        action="exploit" if exploit else "continue",
        generation=kw.pop("generation", 1 if exploit else 0),
        parameters_before=before,
        parameters=after,
        reason="test",
        **kw,
    )


def test_a_member_without_decisions_is_one_segment_of_its_own() -> None:
    trials = [trial(10, 0, A0)]
    (only,) = lineage([], trials, 10)
    assert (only.trial_number, only.start, only.end, only.parameters) == (0, 0, 1000, A0)
    assert schedules([], trials) == {0: [(0, A0)]}


def test_the_lineage_walks_back_through_the_donors_checkpoints() -> None:
    # Member 2 copied member 1's checkpoint of step 300 at its own step 400; member 1 had
    # copied member 0's of step 200 at its step 200, before that checkpoint; member 1's
    # later exploit (at 300, made after member 2's copy) did not shape what member 2 got.
    events = [
        event(1, 11, 200, A0, A2, source_trial_id=10, source_step=200),
        event(2, 10, 300, A0, A0),
        event(3, 12, 400, A0, A1, source_trial_id=11, source_step=300),
        event(4, 11, 300, A2, A0, source_trial_id=10, source_step=300, generation=2),
        event(5, 12, 600, A1, A1, generation=1),
    ]
    trials = [trial(10, 0, A0), trial(11, 1, A0), trial(12, 2, A1, steps=1000)]
    segments = lineage(events, trials, 12)
    got = [(s.trial_number, s.start, s.end, s.parameters, s.network_start) for s in segments]
    assert got == [
        (0, 0, 200, A0, 0),  # member 0 trained the network first
        (1, 200, 300, A2, 200),  # then member 1, with the θ it explored at 200
        (2, 400, 1000, A1, 300),  # then member 2 from its exploit to its end
    ]
    assert [s.generation for s in segments] == [0, 1, 1]
    # Each member's own θ over its own steps, one entry per change.
    assert schedules(events, trials) == {
        0: [(0, A0)],
        1: [(0, A0), (200, A2), (300, A0)],
        2: [(0, A0), (400, A1)],
    }


def test_a_running_member_ends_open_and_a_decision_at_the_copied_step_counts_if_first() -> None:
    # Member 1 exploited at step 300 (event 1) before member 2 copied its checkpoint of 300
    # (event 2): member 2's network is member 0's, through member 1's copy.
    events = [
        event(1, 11, 300, A0, A2, source_trial_id=10, source_step=300),
        event(2, 12, 300, A0, A1, source_trial_id=11, source_step=300),
    ]
    trials = [trial(10, 0, A0), trial(11, 1, A0), trial(12, 2, A0, steps=None)]
    got = [(s.trial_number, s.start, s.end) for s in lineage(events, trials, 12)]
    assert got == [(0, 0, 300), (2, 300, None)]  # member 1 trained none of it


# --- the fourth arm ---------------------------------------------------------------------------


def test_without_a_population_an_experiment_has_three_arms_and_its_digest() -> None:
    assert QUICK.arms == ("ht", "hp", "autorl")
    assert QUICK.definition() == Experiment.from_dict(QUICK.to_dict()).definition()
    assert "population" not in QUICK.definition()  # earlier runs keep their digest
    with pytest.raises(ExperimentError, match="no arm 'pbt'"):
        QUICK.arm_spec("pbt")


@pytest.mark.parametrize("rule", ["pbt", "pb2"])
def test_the_pbt_arm_is_a_population_of_trials_members_at_autorls_budget(rule: str) -> None:
    exp = QUICK.with_overrides(population=rule, early_stopping="median", trials=4)
    assert exp.arms == ("ht", "hp", "autorl", "pbt") and exp.digest() != QUICK.digest()
    spec, seeds = exp.arm_spec("pbt")
    autorl, _ = exp.arm_spec("autorl")
    StudySpec.model_validate(spec)
    assert arm_of_study_name(spec["name"]) == (exp.name, "pbt")
    assert spec["population"] == {"rule": rule, "interval": exp.train_steps // 10}
    assert (spec["max_trials"], spec["parallel_trials"]) == (4, 4)  # every member at once
    # The same total steps as AutoRL's search, from the hand-tuned reward, and no stopping:
    # a population replaces its bad members instead.
    assert spec["max_trials"] * spec["config"]["train_steps"] == (
        autorl["max_trials"] * autorl["config"]["train_steps"]
    )
    assert seeds == [{"parameters": {p["name"]: 1.0 for p in spec["parameters"]}}]
    assert "early_stopping" not in spec and autorl["early_stopping"]["rule"] == "median"
    assert spec["config"]["checkpoint_every"] == exp.train_steps // 10
    assert exp.total_trials == QUICK.ht_seeds + 3 * 4


def test_the_pbt_arm_is_not_retrained_and_its_settings_need_a_rule() -> None:
    exp = QUICK.with_overrides(population="pbt", population_interval=5000)
    assert exp.arm_spec("pbt")[0]["population"]["interval"] == 5000
    assert retrain_spec(exp, "autorl", {})["name"].endswith("-autorl-retrain")
    with pytest.raises(ExperimentError, match='give population = "pbt" or "pb2"'):
        QUICK.with_overrides(population_interval=5000)
    with pytest.raises(ExperimentError, match=r"search\.population: Input should be"):
        QUICK.with_overrides(population="ray")


def test_an_experiment_file_declares_the_fourth_arm(tmp_path: Path) -> None:
    path = tmp_path / "four.toml"
    path.write_text(
        'name = "four"\n[search]\ntrials = 3\npopulation = "pb2"\npopulation_interval = 2000\n'
        'population_hyperparameters = ["learning_rate"]\n'
    )
    exp = load_experiment(path)
    spec, _ = exp.arm_spec("pbt")
    assert spec["population"] == {"rule": "pb2", "interval": 2000}
    assert "learning_rate" in {p["name"] for p in spec["parameters"]}
    assert spec["config"]["population_hyperparameters"] == ["learning_rate"]
    assert Experiment.from_dict(exp.to_dict()) == exp  # as experiment.json stores it


def test_a_run_with_too_few_workers_for_the_members_says_so() -> None:
    from rich.console import Console

    from autorl.experiments.runner import RunOptions, _say_population_workers

    def said(exp: Experiment, workers: int) -> str:
        console = Console(file=io.StringIO(), width=200)
        _say_population_workers(exp, RunOptions(run_dir=Path("."), workers=workers), console)
        return console.file.getvalue()  # type: ignore[attr-defined]

    four = QUICK.with_overrides(population="pbt", trials=4)
    assert "members train at once only with 4 or more workers (this run has 2)" in said(four, 2)
    assert said(four, 4) == said(QUICK, 1) == ""
