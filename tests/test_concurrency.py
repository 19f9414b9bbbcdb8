"""No trial is ever leased to two workers at once: under 64 concurrent clients, on SQLite and
PostgreSQL, from several processes, and with several server processes sharing one PostgreSQL."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from autorl.client import Client, Conflict
from autorl.server.testing import run_threads
from helpers import PostgresCluster, server_process


def make_study(url: str, max_trials: int, parallel: int) -> int:
    with Client(url) as c:
        study = c.create_study(
            {
                "name": f"hammer-{time.monotonic_ns()}",
                "algorithm": "random",
                "parameters": [{"name": "x", "type": "float", "min": 0, "max": 1}],
                "max_trials": max_trials,
                "parallel_trials": parallel,
            }
        )
        return study.id


def check_exclusive(url: str, study_id: int, leases: list, max_trials: int) -> None:
    per_trial = Counter(trial_id for trial_id, _, _ in leases)
    assert [t for t, n in per_trial.items() if n > 1] == [], "a trial was leased twice"
    assert len(per_trial) == max_trials
    with Client(url) as c:
        study = c.get_study(study_id)
        trials = c.all_trials(study_id)
    assert study.state == "completed" and study.counts == {"completed": max_trials}
    assert all(t.attempt == 1 for t in trials)
    holder = {trial_id: worker for trial_id, _, worker in leases}
    assert all(t.worker_id == holder[t.id] for t in trials)


def test_64_threads_one_server(server: str) -> None:
    study = make_study(server, max_trials=300, parallel=64)
    tally = run_threads([server], study, 64, "thread")
    assert tally.errors == []
    check_exclusive(server, study, tally.leases, 300)


def _spawn(urls: str, study: int, threads: int, prefix: str, out: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "autorl.server.testing",
            urls,
            str(study),
            str(threads),
            prefix,
            str(out),
        ]
    )


def _gather(procs: list[subprocess.Popen], outs: list[Path]) -> list:
    leases: list = []
    for p, out in zip(procs, outs, strict=True):
        assert p.wait(timeout=600) == 0
        data = json.loads(out.read_text())
        assert data["errors"] == []
        leases += data["leases"]
    return leases


def test_four_client_processes(server: str, tmp_path: Path) -> None:
    study = make_study(server, max_trials=200, parallel=32)
    outs = [tmp_path / f"p{i}.json" for i in range(4)]
    procs = [_spawn(server, study, 16, f"proc{i}", out) for i, out in enumerate(outs)]
    check_exclusive(server, study, _gather(procs, outs), 200)


@pytest.mark.postgres
def test_two_servers_and_uvicorn_workers_share_postgres(
    postgres: PostgresCluster, tmp_path: Path
) -> None:
    db = postgres.new_database()
    with server_process(db) as a, server_process(db, extra=["--workers", "3"]) as b:
        study = make_study(a, max_trials=240, parallel=48)
        outs = [tmp_path / f"p{i}.json" for i in range(4)]
        procs = [_spawn(f"{a},{b}", study, 16, f"srv{i}", out) for i, out in enumerate(outs)]
        check_exclusive(a, study, _gather(procs, outs), 240)


def test_lease_expiry_hands_the_trial_to_another_worker(sqlite_url: str) -> None:
    with server_process(sqlite_url, lease_seconds=1) as url, Client(url) as c:
        study = c.create_study(
            {
                "name": "expiry",
                "algorithm": "random",
                "max_trials": 1,
                "parallel_trials": 1,
                "parameters": [{"name": "x", "type": "float", "min": 0, "max": 1}],
            }
        )
        (t,) = c.suggest(study.id, "crashed", 1)
        assert c.suggest(study.id, "other", 1) == []  # still leased
        time.sleep(1.5)
        (again,) = c.suggest(study.id, "other", 1)
        assert again.id == t.id and again.parameters == t.parameters and again.attempt == 2
        with pytest.raises(Conflict):
            c.heartbeat(t.id, "crashed")
        done = c.complete(t.id, "other", {"fitness": 1.0})
        assert done.state == "completed" and done.worker_id == "other"
