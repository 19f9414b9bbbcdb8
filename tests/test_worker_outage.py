"""Nothing a worker produced is lost: learning-curve points survive a server killed outright,
and workers on one machine each keep their own outbox."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest
from test_worker import create, start_worker, wait_for

from autorl.client import Client
from autorl.server.process import server_command, spawn
from helpers import ROOT, free_port, server_process, stop_process, wait_http

pytestmark = pytest.mark.slow

# One PPO update per 64 steps, a curve point every 64 steps: 10 points in 640 steps, in seconds.
TINY = {"n_envs": 1, "n_steps": 64, "batch_size": 64}


def _server(db: Path, port: int) -> subprocess.Popen:
    """`autorl server` that the test may SIGKILL (helpers.server_process stops it politely)."""
    proc = spawn(server_command(f"sqlite:///{db}", port=port), cwd=ROOT)
    wait_http(f"http://127.0.0.1:{port}/healthz", proc=proc)
    return proc


def test_the_learning_curve_survives_a_killed_server(tmp_path: Path) -> None:
    db, port = tmp_path / "autorl.db", free_port()
    url = f"http://127.0.0.1:{port}"
    server = _server(db, port)
    try:
        study = create(
            url,
            search="none",
            trials=2,
            parallel=1,
            train_steps=640,
            eval_interval=64,
            eval_episodes=2,
            hyperparameters=TINY,
            name="curves",
        )
        w = start_worker(url, tmp_path, "steady", "--exit-when-idle")
        with Client(url, retries=0) as c:
            wait_for(
                lambda: any(c.get_trial(t.id).measurements for t in c.all_trials(study)),
                what="the first curve point",
            )
        os.killpg(server.pid, signal.SIGKILL)
        server.wait()
        time.sleep(15)  # the worker trains on (and finishes the trial) while nobody listens
        server = _server(db, port)
        assert w.wait(timeout=240) == 0
        with Client(url) as c:
            trials = c.all_trials(study)
            assert [t.state for t in trials] == ["completed", "completed"]
            for t in trials:
                steps = [m.step for m in c.get_trial(t.id).measurements]
                assert steps == list(range(64, 641, 64)), f"trial {t.id}: {steps}"
        assert not list((tmp_path / "outbox-steady").rglob("*.json"))
    finally:
        stop_process(server)


def test_two_workers_on_one_machine_keep_their_own_outboxes(
    sqlite_url: str, tmp_path: Path
) -> None:
    env = {"XDG_STATE_HOME": str(tmp_path / "state")}
    root = tmp_path / "state" / "autorl" / "outbox"
    with server_process(sqlite_url) as url, Client(url) as c:
        study = create(
            url,
            search="none",
            trials=4,
            parallel=2,
            train_steps=256,
            eval_interval=128,
            eval_episodes=2,
            hyperparameters=TINY,
            name="twins",
        )
        a = start_worker(url, tmp_path, "twin-a", outbox=False, env=env)
        wait_for(lambda: "polling" in (tmp_path / "twin-a.log").read_text(), what="twin-a")
        # The same worker id on the same machine would share twin-a's outbox: refused.
        again = start_worker(url, tmp_path, "twin-a", log_name="again", outbox=False, env=env)
        assert again.wait(timeout=120) == 2
        assert "in use by pid" in (tmp_path / "again.log").read_text()
        b = start_worker(url, tmp_path, "twin-b", "--exit-when-idle", outbox=False, env=env)
        wait_for(lambda: c.get_study(study).state == "completed", timeout=300, what="the study")
        assert b.wait(timeout=120) == 0
        stop_process(a)
        assert a.returncode == 0
        trials = c.all_trials(study)
        assert {t.state for t in trials} == {"completed"}
        owner = {t.id: t.worker_id for t in trials}
        delivered: dict[int, str] = {}
        for name in ("twin-a", "twin-b"):
            log = (tmp_path / f"{name}.log").read_text()
            assert f"outbox {root / name})" in log
            for n in re.findall(r"delivered the result of trial (\d+)", log):
                delivered[int(n)] = name
        assert delivered == owner  # each result posted by the worker that made it, once
        # Nothing left behind (twin-b's folder, empty and unlocked once it exits, may already
        # have been tidied away by twin-a).
        assert (root / "twin-a").is_dir() and not list(root.glob("*/*.json"))


def test_what_a_killed_worker_left_is_delivered_by_the_next(tmp_path: Path) -> None:
    db, port = tmp_path / "autorl.db", free_port()
    url = f"http://127.0.0.1:{port}"
    server = _server(db, port)
    try:
        study = create(
            url,
            search="none",
            trials=1,
            parallel=1,
            train_steps=640,
            eval_interval=64,
            eval_episodes=2,
            hyperparameters=TINY,
            name="orphan",
        )
        root = tmp_path / "outboxes"
        w = start_worker(url, tmp_path, "mortal", "--outbox", str(root), outbox=False)
        with Client(url, retries=0) as c:
            wait_for(lambda: c.get_study(study).counts.get("active"), what="an active trial")
        os.killpg(server.pid, signal.SIGKILL)
        server.wait()
        wait_for(lambda: list(root.glob("mortal/trial-*.json")), what="the result on disk")
        os.killpg(w.pid, signal.SIGKILL)  # it dies with its result and curve undelivered
        w.wait()
        server = _server(db, port)
        heir = start_worker(
            url, tmp_path, "heir", "--exit-when-idle", "--outbox", str(root), outbox=False
        )
        assert heir.wait(timeout=120) == 0
        assert "a stopped worker left in" in (tmp_path / "heir.log").read_text()
        with Client(url) as c:
            (trial,) = c.all_trials(study)
            assert trial.state == "completed" and trial.worker_id == "mortal"
            assert trial.attempt == 1 and trial.has_artifact
            assert [m.step for m in c.get_trial(trial.id).measurements] == list(range(64, 641, 64))
        assert [p.name for p in root.iterdir()] == ["heir"]
    finally:
        stop_process(server)
