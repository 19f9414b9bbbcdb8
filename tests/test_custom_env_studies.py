"""Reward studies on envs that are not built-in tasks, end to end: a real server process, a real
`autorl-worker` that has the example package (examples/pointmass, on its PYTHONPATH) and the
Worker class in this process, which has not. The worker without the package trains Pusher-v5
(gymnasium's own) and never leases a point-mass trial; the study says what it waits for until a
worker with the package comes. A components table with a term left out, declared complete, is
refused by the worker that runs it, naming the term."""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path
from typing import Any

import pytest
from test_envs import PM_ENV, PM_ID, POINTMASS, PUSHER_ENV
from test_worker import create, start_worker

from autorl.client import Client
from autorl.worker.evaluation import evaluate
from autorl.worker.loop import Worker, WorkerOptions
from helpers import server_process

pytestmark = pytest.mark.slow


TINY: dict[str, Any] = {
    "eval_interval": 128,
    "trials": 1,
    "parallel": 1,
    "hyperparameters": {"n_steps": 16, "batch_size": 64},
}


def test_reward_studies_on_declared_envs_through_real_workers(
    sqlite_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for name in [m for m in sys.modules if m.split(".")[0] == "autorl_pointmass"]:
        monkeypatch.delitem(sys.modules, name)  # imported by another test of this process
    if importlib.util.find_spec("autorl_pointmass") is not None:
        pytest.skip("autorl_pointmass is installed here: no worker can be without it")
    # The control cost left out, not declared complete: it is the residual, with weight 1.
    terms = {"distance": "reward_distance", "bonus": "reward_bonus"}
    partial = {**PM_ENV, "complete": False, "components": terms}
    with server_process(sqlite_url) as url, Client(url) as c:
        pointmass = create(url, **{**TINY, "trials": 2}, task=PM_ID, env=partial, name="pointmass")
        pusher = create(url, **TINY, task="Pusher-v5", env=PUSHER_ENV, name="pusher")
        left_out = {**PUSHER_ENV, "components": {"dist": "reward_dist", "ctrl": "reward_ctrl"}}
        incomplete = create(url, **TINY, task="Pusher-v5", env=left_out, name="incomplete")

        options = WorkerOptions(
            worker_id="without", device="cpu", exit_when_idle=True, outbox_root=tmp_path / "ob"
        )
        options.poll_max_s = 1.0
        assert Worker(c, options).run() == 0  # exits: nothing left that it can run

        (trained,) = c.all_trials(pusher)
        assert trained.state == "completed" and trained.worker_id == "without"
        m = trained.metrics or {}
        assert m["fitness"] == m["task_objective_mean"] < 0  # the final reward_dist
        assert m["episode_length_mean"] == 100 and "residual_return_mean" not in m
        (refused,) = c.all_trials(incomplete)
        assert refused.state == "infeasible"
        assert "info key 'reward_near'" in (refused.infeasible_reason or "")
        assert "declared complete" in (refused.infeasible_reason or "")
        assert [t.state for t in c.all_trials(pointmass)] == ["queued"]  # never leased
        status = {s.id: s.waiting_for for s in c.status().studies}
        assert status[pointmass] == ["package:autorl_pointmass"]

        path = os.pathsep.join(filter(None, [str(POINTMASS), os.environ.get("PYTHONPATH")]))
        worker = start_worker(url, tmp_path, "with", "--exit-when-idle", env={"PYTHONPATH": path})
        assert worker.wait(timeout=300) == 0, (tmp_path / "with.log").read_text()
        trials = c.all_trials(pointmass)
        assert [(t.state, t.worker_id) for t in trials] == [("completed", "with")] * 2
        assert trials[0].is_seed and trials[0].parameters == {"distance": 1.0, "bonus": 1.0}
        for t in trials:
            m = t.metrics or {}
            assert m["fitness"] == m["task_objective_mean"] <= 0  # minus the final distance
            assert m["residual_return_mean"] < 0  # the control cost
            assert t.has_artifact
        assert c.get_trial(trials[0].id).measurements  # the learning curve
        assert {s.id: s.waiting_for for s in c.status().studies}[pointmass] == []
        study = c.get_study(pointmass)
        assert study.state == "completed"
        # Its policy loads where the package is (the env is made to rebuild the network) and
        # scores as the worker scored it.
        monkeypatch.syspath_prepend(str(POINTMASS))
        again = evaluate(c.download_artifact(trials[0].id), study.config)
        assert again["fitness"] == (trials[0].metrics or {})["fitness"]
