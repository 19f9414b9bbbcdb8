"""`autorl confirm` end to end (a real embedded server, real workers, real PPO on a tiny budget):
chunks of a run stop cleanly and resume, also from a copy of the run's database; the file
format and its refusals; and the re-training of `autorl run` never stopping early."""

from __future__ import annotations

import json
import shutil
import sqlite3
import subprocess
from pathlib import Path
from typing import Any

import pytest

from autorl.client import Client
from autorl.experiments.confirm import Confirmation, load_confirmation
from autorl.experiments.experiment import Experiment, ExperimentError
from autorl.experiments.retrain import ensure_retrain_studies, retrain_spec
from autorl.rl.studies import trial_seed
from helpers import ROOT

TINY = """
name = "tiny-confirm"
task = "Walker2d-v5"
algorithm = "ppo"
objective = "task"
seed = 11
train_steps = 256
eval_episodes = 2
seeds = 3
ht_seeds = 3
threshold = 0.0

[hyperparameters]
n_envs = 8
n_steps = 16
batch_size = 64
n_epochs = 1

[[configuration]]
label = "heavy-cost"
reward = {{ achievement = 1.0, cost = 10.0, survival = 1.0 }}

[[configuration]]
label = "{second}"
{second_body}
"""

REPORT = {
    "arms": {
        "autorl": {
            "best": {
                "trial_id": 7,
                "number": 3,
                "fitness": 1.5,
                "parameters": {"achievement": 2.0, "cost": 0.5, "survival": 0.25},
            }
        }
    }
}


def write(path: Path, second: str = "from-report", body: str | None = None) -> Path:
    if body is None:
        (path.parent / "search").mkdir(exist_ok=True)
        (path.parent / "search" / "report.json").write_text(json.dumps(REPORT))
        body = 'from_report = "search/report.json"\narm = "autorl"'
    path.write_text(TINY.format(second=second, second_body=body))
    return path


def autorl(*args: str) -> list[str]:
    return [str(ROOT / ".venv" / "bin" / "autorl"), *args]


def trials(db: Path) -> list[dict[str, Any]]:
    con = sqlite3.connect(db)
    con.row_factory = sqlite3.Row
    try:
        rows = con.execute(
            "SELECT s.name, s.seed, t.number, t.state, t.parameters, t.value FROM trials t "
            "JOIN studies s ON s.id = t.study_id ORDER BY s.name, t.number"
        ).fetchall()
        return [dict(r) for r in rows]
    finally:
        con.close()


# --- the file ---------------------------------------------------------------------------------


def test_a_configuration_comes_from_a_report_with_its_source(tmp_path: Path) -> None:
    conf = load_confirmation(write(tmp_path / "c.toml"))
    second = conf.configurations[1]
    assert second.reward == {"achievement": 2.0, "cost": 0.5, "survival": 0.25}
    assert "search/report.json: autorl best trial #3 (id 7" in second.source
    assert conf.labels == ["ht", "heavy-cost", "from-report"]
    assert conf.total_trials == 3 + 2 * 3


def test_every_study_holds_its_trials_on_one_seed_and_never_stops(tmp_path: Path) -> None:
    conf = load_confirmation(write(tmp_path / "c.toml"))
    for label in conf.labels:
        spec = conf.study_spec(label)
        assert spec["seed"] == 11 and spec["config"]["seed"] == 11
        assert "early_stopping" not in spec
        assert spec["algorithm"] == "random"
        assert len(spec["trials"]) == spec["max_trials"] == 3
        assert len({json.dumps(t, sort_keys=True) for t in spec["trials"]}) == 1
        assert spec["config"]["experiment"] == {
            "name": "tiny-confirm",
            "arm": label,
            "phase": "confirm",
        }


@pytest.mark.parametrize(
    ("second", "body", "message"),
    [
        ("ht", "reward = { achievement = 1.0, cost = 1.0, survival = 1.0 }", "not 'ht'"),
        ("heavy-cost", "reward = { achievement = 1.0, cost = 1.0, survival = 1.0 }", "repeated"),
        ("both", "reward = { cost = 1.0 }\nhyperparameters = { gamma = 0.9 }", "exactly one"),
        ("neither", 'source = "x"', "exactly one"),
        ("hp", "hyperparameters = { n_envs = 4 }", "not searched hyperparameters"),
        ("bad-theta", "reward = { achievement = 1.0 }", "must be exactly"),
        ("noreport", 'from_report = "nowhere.json"\narm = "autorl"', "no report"),
    ],
)
def test_bad_confirmations_are_refused_with_the_reason(
    tmp_path: Path, second: str, body: str, message: str
) -> None:
    with pytest.raises(ExperimentError, match=message):
        load_confirmation(write(tmp_path / "c.toml", second, body))


# --- end to end -------------------------------------------------------------------------------


@pytest.mark.slow
def test_a_confirmation_runs_in_chunks_and_resumes_from_a_copy(tmp_path: Path) -> None:
    path = write(tmp_path / "c.toml")
    run = tmp_path / "run"
    first = subprocess.run(
        autorl("confirm", str(path), "--workers", "2", "--out", str(run), "--plain",
               "--max-trials", "4"),
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert first.returncode == 0, first.stdout + first.stderr
    done = [t for t in trials(run / "autorl.db") if t["state"] == "completed"]
    assert len(done) == 4  # two workers, two trials each: the chunk, and nothing leased
    assert "4 of 9 trials done; run the same command again" in first.stdout
    assert not (run / "report.json").exists()  # no report from a partial run

    # The run folder's database, committed and cloned elsewhere, resumes there.
    copy = tmp_path / "elsewhere"
    shutil.copytree(run, copy, ignore=shutil.ignore_patterns("logs", "outbox", "server.json"))
    second = subprocess.run(
        autorl("confirm", str(path), "--workers", "2", "--out", str(copy), "--plain"),
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert second.returncode == 0, second.stdout + second.stderr
    rows = trials(copy / "autorl.db")
    assert len(rows) == 9 and all(t["state"] == "completed" for t in rows)
    kept = {(t["name"], t["number"]): t["value"] for t in rows}
    for t in done:  # trained once, in the first chunk
        assert kept[(t["name"], t["number"])] == t["value"]

    report = json.loads((copy / "report.json").read_text())
    confs = report["configurations"]
    assert list(confs) == ["ht", "heavy-cost", "from-report"]
    for label, row in confs.items():
        study = [t for t in rows if t["name"] == f"tiny-confirm-{label}"]
        assert row["fitness_by_seed"] == [t["value"] for t in study]
        assert row["above_threshold"]["k"] == sum(t["value"] > 0.0 for t in study)
        if label != "ht":
            ht = [t["value"] for t in rows if t["name"] == "tiny-confirm-ht"]
            d = row["minus_ht"]
            assert d["diff"] == pytest.approx(sum(r["value"] for r in study) / 3 - sum(ht) / 3)
            assert d["ci_low"] <= d["diff"] <= d["ci_high"]
            assert 0 < d["p"] <= 1 and d["detectable"] > 0
    assert (copy / "plots" / "confirm.png").stat().st_size > 1000
    assert "tiny-confirm" in second.stdout and "detectable" in second.stdout

    # A different confirmation in the same folder is refused.
    other = Confirmation.model_validate({**load_confirmation(path).to_dict(), "seeds": 4})
    (tmp_path / "other.json").write_text(json.dumps(other.to_dict()))
    again = subprocess.run(
        autorl("confirm", str(write(tmp_path / "c2.toml", "x", 'reward = { achievement = 1.0, '
               'cost = 2.0, survival = 1.0 }')), "--out", str(copy), "--plain"),
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert again.returncode == 2 and "holds another confirmation" in again.stderr


def test_seed_n_of_every_study_is_the_same_training_seed(tmp_path: Path) -> None:
    conf = load_confirmation(write(tmp_path / "c.toml"))
    seeds = {label: conf.study_spec(label)["seed"] for label in conf.labels}
    assert set(seeds.values()) == {11}
    # The worker trains trial n of a study with trial_seed(study seed, n): the same n, the same
    # seed, in every configuration and in the pool.
    assert len({trial_seed(11, n) for n in range(3)}) == 3


# --- re-training never stops early ------------------------------------------------------------


def _stops(client: Client, study_id: int) -> list[bool]:
    """Five seeds report a rising curve and complete; then a sixth reports one far behind:
    what each of its points' answers said."""
    leased = client.suggest(study_id, "w", count=6)
    assert len(leased) == 6
    steps = range(100, 1001, 100)
    for t in leased[:5]:
        for step in steps:
            client.add_measurement(t.id, "w", step, {"fitness": float(step)})
        client.complete(t.id, "w", {"fitness": 1000.0})
    return [
        client.add_measurement(leased[5].id, "w", step, {"fitness": -100.0}).should_stop
        for step in steps
    ]


def test_retraining_never_stops_a_seed_early(server: str) -> None:
    """Enough re-training seeds that the arm's median rule fires on a lagging seed (shown on a
    control study with the rule), yet no re-training seed of any arm is told to stop."""
    experiment = Experiment(
        name="bias",
        task="Hopper-v5",
        train_steps=1000,
        eval_interval=100,
        early_stopping="median",
        trials=2,
        ht_seeds=1,
        retrain_seeds=6,
        parallel=6,
    )
    with Client(server) as client:
        for arm in ("ht", "hp", "autorl"):
            spec, seeds = experiment.arm_spec(arm)
            spec["max_trials"] = 1
            study = client.create_study({**spec, "trials": seeds[:1] or [{"parameters": {}}]})
            (trial,) = client.suggest(study.id, "w", count=1)
            client.complete(trial.id, "w", {"fitness": 1.0})
        studies = ensure_retrain_studies(client, experiment)
        assert set(studies) == {"ht", "hp", "autorl"}
        for arm, study in studies.items():
            assert study.early_stopping.rule == "none", arm
            assert not any(_stops(client, study.id)), arm
        # The control: the same seeds under the searched arm's own rule.
        control = retrain_spec(
            experiment,
            "autorl",
            dict(
                studies["autorl"].best_trial.parameters
                if studies["autorl"].best_trial
                else {"achievement": 1.0, "cost": 1.0, "survival": 1.0}
            ),
        )
        control["name"] = "control"
        control["early_stopping"] = experiment.arm_spec("autorl")[0]["early_stopping"]
        assert any(_stops(client, client.create_study(control).id))


def test_a_configuration_comes_from_a_trial_on_a_server(tmp_path: Path) -> None:
    from autorl.rl.studies import build_study_spec
    from helpers import server_process

    common = dict(
        task="Hopper-v5",
        algorithm="ppo",
        objective="task",
        train_steps=1000,
        eval_episodes=1,
        trials=1,
        parallel=1,
    )
    with server_process(f"sqlite:///{tmp_path / 'db.sqlite'}") as url, Client(url) as client:
        theta = {"achievement": 1.5, "cost": 3.0, "survival": 0.5}
        spec, _ = build_study_spec(search="reward", name="found", **common)  # type: ignore[arg-type]
        found = client.create_study({**spec, "trials": [{"parameters": theta}]})
        (trial,) = client.suggest(found.id, "w", count=1)
        client.complete(trial.id, "w", {"fitness": 7.0})
        ht_spec, _ = build_study_spec(search="none", name="plain", **common)  # type: ignore[arg-type]
        (ht_trial,) = client.suggest(client.create_study(ht_spec).id, "w", count=1)

        body = f'trial = {trial.id}\nserver = "{url}"'
        conf = load_confirmation(write(tmp_path / "c.toml", "from-trial", body))
        second = conf.configurations[1]
        assert second.reward == theta and "study 'found' trial #0" in second.source
        with pytest.raises(ExperimentError, match="only reward and hyperparameter trials"):
            load_confirmation(
                write(
                    tmp_path / "c.toml", "plain-trial", f'trial = {ht_trial.id}\nserver = "{url}"'
                )
            )
        with pytest.raises(ExperimentError, match="not found"):
            load_confirmation(write(tmp_path / "c.toml", "gone", f'trial = 999\nserver = "{url}"'))
    with pytest.raises(ExperimentError, match="needs server"):
        load_confirmation(write(tmp_path / "c.toml", "noserver", "trial = 3"))
