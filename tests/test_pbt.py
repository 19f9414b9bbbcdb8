"""Population-based training with real SB3 training: a member following an exploit in this
process, a population of 4 trained by real `autorl-worker` processes against a real server (one
of them SIGKILLed right after an exploit of its member), and an experiment with the fourth arm,
reward PBT, run by `autorl run` from start to report."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
from pathlib import Path
from typing import Any

import pytest
from test_checkpoints import PPO, WEIGHTS, _same_weights
from test_experiment import (
    _env,
    autorl,
    check_report_against_db,
    db_rows,
    trials_by_study,
    write_tiny,
)
from test_worker import create, start_worker, wait_for

from autorl.client import Client
from autorl.client.models import PopulationEvent
from autorl.experiments.experiment import ARMS, BASE_ARMS
from autorl.worker.training import Exploit, train
from helpers import server_process, stop_process

pytestmark = pytest.mark.slow

MEMBER = {
    **PPO,
    "checkpoint_every": 128,
    "population_hyperparameters": ["learning_rate"],
}
PARAMS = {**WEIGHTS, "learning_rate": 1e-4}
EXPLORED = {"achievement": 0.5, "cost": 0.2, "survival": 1.0, "learning_rate": 3e-4}


def _donor() -> list[tuple[int, bytes]]:
    """Another member's checkpoints (at 128, 256, 384)."""
    kept: list[tuple[int, bytes]] = []
    train(MEMBER, PARAMS, seed=7, on_checkpoint=lambda s, b: kept.append((s, b)))
    return kept


def test_a_member_follows_an_exploit_as_a_worker_that_died_would_resume_it() -> None:
    copy = _donor()[1][1]
    asked: list[tuple[int, bool]] = []

    def ask(step: int, diverged: bool) -> Exploit | None:
        asked.append((step, diverged))
        return Exploit(256, EXPLORED, copy) if step == 256 else None

    followed = train(MEMBER, PARAMS, seed=9, on_report=ask)
    assert asked == [(s, False) for s in (128, 256, 384, 512)]
    assert followed.metrics["exploits"] == 1 and followed.metrics["train_steps"] == 512
    assert followed.hyperparameters["learning_rate"] == 3e-4
    assert followed.weights == {k: EXPLORED[k] for k in WEIGHTS}
    # The same member resumed from the copy by another worker (its own died right after the
    # decision): the same run from there on, bit for bit.
    resumed = train(MEMBER, EXPLORED, seed=9, resume_from=copy, resume_at=256)
    assert _same_weights(followed, resumed)
    assert resumed.metrics["fitness"] == followed.metrics["fitness"]
    assert resumed.curve == [p for p in followed.curve if p[0] > 256]


def test_a_diverged_member_is_rescued_by_exploit() -> None:
    donor = _donor()
    asked: list[tuple[int, bool]] = []

    def ask(step: int, diverged: bool) -> Exploit | None:
        asked.append((step, diverged))
        return Exploit(step, EXPLORED, donor[0][1]) if diverged else None

    wild = {**PARAMS, "learning_rate": 1e6}  # blows the network up at its first update
    out = train(MEMBER, wild, seed=9, on_report=ask)
    rescues = [a for a in asked if a[1]]
    assert len(rescues) == 1 and out.metrics["exploits"] == 1
    assert out.metrics["train_steps"] == 512 and out.hyperparameters["learning_rate"] == 3e-4


BUDGET, INTERVAL = 1024, 256


def _chains(events: list[PopulationEvent]) -> dict[int, list[PopulationEvent]]:
    out: dict[int, list[PopulationEvent]] = {}
    for e in sorted(events, key=lambda e: (e.trial_id, e.step)):
        out.setdefault(e.trial_id, []).append(e)
    return out


def test_a_population_of_4_trains_with_exploits_and_a_consistent_lineage(
    sqlite_url: str, tmp_path: Path
) -> None:
    with server_process(sqlite_url, lease_seconds=6) as url, Client(url) as c:
        study_id = create(
            url,
            trials=4,
            parallel=4,
            train_steps=BUDGET,
            population="pbt",
            population_interval=INTERVAL,
            population_hyperparameters=["learning_rate"],
            hyperparameters={"n_steps": 32, "batch_size": 64, "n_epochs": 2},
        )
        workers = {
            f"w{i}": start_worker(url, tmp_path, f"w{i}", "--exit-when-idle") for i in (0, 1)
        }
        try:

            def exploited_and_running() -> Any:
                for e in c.population_history(study_id).events:
                    t = c.get_trial(e.trial_id)
                    if e.action == "exploit" and t.state == "active" and t.worker_id in workers:
                        return t
                return None

            # A member's worker is SIGKILLed right after the server told it to exploit: the
            # member is re-leased and goes on from the checkpoint it was told to load.
            victim = wait_for(exploited_and_running, timeout=600, what="an exploit")
            os.killpg(workers[victim.worker_id].pid, signal.SIGKILL)
            workers.pop(victim.worker_id).wait(timeout=30)
            workers["w2"] = start_worker(url, tmp_path, "w2", "--exit-when-idle")
            for w in workers.values():
                assert w.wait(timeout=900) == 0
        finally:
            for w in workers.values():
                stop_process(w)
        study = c.get_study(study_id)
        trials = c.all_trials(study_id)
        events = c.population_history(study_id).events

    assert study.state == "completed" and [t.state for t in trials] == ["completed"] * 4
    assert all((t.metrics or {})["train_steps"] == BUDGET for t in trials)
    assert any(e.action == "exploit" for e in events) and any(
        e.action == "continue" for e in events
    )
    ids = {t.id for t in trials}
    for member, chain in _chains(events).items():
        generation = 0
        for before, e in zip([None, *chain], chain, strict=False):
            if before is not None:  # each decision starts from the one before it
                assert e.parameters_before == before.parameters
            if e.action == "exploit":
                # (Asynchronous: the donor's checkpoint may be of a later step than the member's.)
                assert e.source_trial_id in ids - {member} and e.source_step is not None
                generation += 1
            else:
                assert e.parameters == e.parameters_before
            assert e.generation == generation
        final = next(t for t in trials if t.id == member)
        assert final.parameters == chain[-1].parameters  # it ended with what it was last told
        if final.id != victim.id:  # one attempt: it followed every exploit of its line
            assert (final.metrics or {})["exploits"] == sum(e.action == "exploit" for e in chain)
    killed = next(t for t in trials if t.id == victim.id)
    assert killed.attempt >= 2
    logs = "".join(p.read_text() for p in tmp_path.glob("w*.log"))
    assert f"trial {victim.id} resumes from its checkpoint" in logs


def test_an_experiment_runs_the_fourth_arm_and_reports_its_schedules_and_lineage(
    tmp_path: Path,
) -> None:
    """`autorl run` with `population = "pbt"`: HT, HP and AutoRL as always, and reward PBT of 3
    members at AutoRL's total steps; the report, plots and `autorl best` show the members' θ
    over their steps and the lineage of the best member, as the server recorded them."""
    exp = write_tiny(tmp_path / "four.toml", "four", trials=3, ht_seeds=1, retrain_seeds=1)
    exp.write_text(
        exp.read_text().replace("retrain_seeds = 1\n", 'retrain_seeds = 1\npopulation = "pbt"\n')
    )
    run_dir, env = tmp_path / "run", _env(tmp_path)
    done = subprocess.run(
        autorl("run", str(exp), "--workers", "3", "--out", str(run_dir), "--plain"),
        cwd=tmp_path,
        env=env,
        capture_output=True,
        timeout=600,
    )
    text = done.stdout.decode() + done.stderr.decode()
    assert done.returncode == 0, text
    assert "PBT: the lineage of the best member" in text

    db = run_dir / "autorl.db"
    report = json.loads((run_dir / "report.json").read_text())
    check_report_against_db(report, db, "four", top=5, arms=ARMS)
    studies = dict(db_rows(db, "SELECT name, state FROM studies"))
    # The PBT arm is not re-trained (its policy came from a schedule and copies, not one θ).
    assert set(studies) == {f"four-{a}" for a in ARMS} | {f"four-{a}-retrain" for a in BASE_ARMS}
    assert set(studies.values()) == {"completed"}
    members = trials_by_study(db)["four-pbt"]
    assert [m["metrics"]["train_steps"] for m in members] == [256] * 3  # each its own budget
    assert report["improvement_percent"]["pbt_over_autorl"] is not None

    pbt = report["arms"]["pbt"]["population"]
    rows = db_rows(
        db,
        "SELECT e.trial_id, e.step, e.action, e.source_trial_id, e.source_step "
        "FROM population_events e JOIN trials t ON t.id = e.trial_id "
        "JOIN studies s ON s.id = t.study_id WHERE s.name = 'four-pbt'",
    )
    assert (pbt["rule"], pbt["decisions"]) == ("pbt", len(rows)) and rows
    assert pbt["exploits"] == sum(1 for r in rows if r[2] == "exploit")
    assert set(pbt["schedules"]) == {"0", "1", "2"}
    chain = pbt["best_lineage"]
    best = report["arms"]["pbt"]["best"]
    assert (chain[-1]["trial_id"], chain[-1]["end"]) == (best["trial_id"], 256)
    assert chain[0]["start"] == chain[0]["network_start"] == 0
    exploits = {(r[0], r[1]): (r[3], r[4]) for r in rows if r[2] == "exploit"}
    for before, after in itertools.pairwise(chain):
        # contiguous in the network's steps, and each change of member is an exploit that copied
        # the member before it at the step its stretch ends
        assert after["network_start"] == before["network_start"] + before["end"] - before["start"]
        if after["trial_id"] != before["trial_id"]:
            source = exploits[(after["trial_id"], after["start"])]
            assert source == (before["trial_id"], before["end"])
    png = (run_dir / "plots" / "population_schedule.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 5000

    out = tmp_path / "best"
    saved = subprocess.run(
        autorl("best", "four-pbt", "--run", str(run_dir), "--out", str(out), "--json"),
        cwd=tmp_path,
        env=env,
        capture_output=True,
        timeout=120,
    )
    assert saved.returncode == 0, saved.stderr.decode()
    schedule = json.loads((out / "schedule.json").read_text())
    assert schedule["trial_id"] == best["trial_id"] and schedule["lineage"] == chain
    assert schedule["schedule"][0]["step"] == 0
    assert schedule["schedule"] == [
        {"step": s, "parameters": p} for s, p in pbt["schedules"][str(best["number"])]
    ]
