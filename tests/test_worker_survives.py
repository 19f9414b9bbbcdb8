"""A worker survives every study (issue 18, item 4): whatever a trial's training raises ends
that trial as infeasible, with the reason, and the same worker goes on to the next study's
trial. A real server, a real `autorl-worker` process, real SB3.

The worker runs under an address-space limit (RLIMIT_AS, 4 GiB; a training worker peaks near
1.1 GiB), so that an allocation past it fails with MemoryError on any machine, whatever its RAM:
as a size past a machine's memory does (numpy's `Unable to allocate ...`)."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from test_worker import create

from autorl.client import Client
from helpers import ROOT, server_process, stop_process

pytestmark = pytest.mark.slow

_LIMIT = 4 << 30


def _limit_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (_LIMIT, _LIMIT))


def _raw_study(c: Client, name: str, config: dict[str, Any]) -> int:
    """A study as the API takes it: the server stores an RL config without checking it (an
    older client, or a study stored before the size bounds)."""
    spec = {"name": name, "algorithm": "random", "max_trials": 1, "executor": "autorl-worker"}
    return c.create_study({**spec, "config": config}).id


def test_a_study_that_cannot_be_trained_stops_no_worker(sqlite_url: str, tmp_path: Path) -> None:
    tiny = {"search": "none", "algorithm": "ppo", "train_steps": 256, "eval_episodes": 1}
    with server_process(sqlite_url) as url, Client(url) as c:
        # The case: passed validation, then asked numpy for TiBs. Refused now where a
        # study is made; the worker refuses it too (a server may hold one from before).
        absurd = _raw_study(
            c,
            "absurd-rollout",
            {**tiny, "task": "Hopper-v5", "hyperparameters": {"n_steps": 10**10, "batch_size": 64}},
        )
        # Within every bound, and still past this worker: PPO's 2M-step rollout buffer of
        # Humanoid's 348 float64 dimensions is 5.2 GiB, over the worker's 4 GiB.
        too_big = _raw_study(
            c,
            "too-big-here",
            {
                **tiny,
                "task": "Humanoid-v5",
                "hyperparameters": {"n_envs": 1, "n_steps": 2_000_000, "batch_size": 64},
            },
        )
        fine = create(
            url,
            search="none",
            trials=1,
            parallel=1,
            eval_episodes=1,
            hyperparameters={"n_steps": 16, "batch_size": 64},
            name="fine",
        )
        log = open(tmp_path / "worker.log", "w")  # noqa: SIM115 - closed below
        worker = subprocess.Popen(
            [
                *(sys.executable, "-m", "autorl.worker.cli", "--server", url),
                *("--worker-id", "survivor", "--outbox", str(tmp_path / "outbox")),
                *("--device", "cpu", "--poll-max", "1", "--exit-when-idle"),
            ],
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "MUJOCO_GL": "egl"},
            preexec_fn=_limit_memory,
        )
        try:
            code = worker.wait(timeout=240)
        finally:
            stop_process(worker)
            log.close()
        shown = (tmp_path / "worker.log").read_text()
        assert code == 0, shown[-3000:]
        ((a,), (b,), (ok,)) = (c.all_trials(s) for s in (absurd, too_big, fine))
    assert a.state == "infeasible" and "n_steps * n_envs = 10000000000 * 8" in (
        a.infeasible_reason or ""
    )
    assert b.state == "infeasible", b
    assert "training failed: " in (b.infeasible_reason or "")
    assert "MemoryError" in (b.infeasible_reason or ""), b.infeasible_reason
    assert ok.state == "completed" and ok.worker_id == "survivor" and ok.has_artifact
    assert {t.worker_id for t in (a, b, ok)} == {"survivor"}
