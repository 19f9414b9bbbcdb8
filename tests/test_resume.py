"""A trial whose worker is SIGKILLed part-way resumes from its latest checkpoint on the next
worker: real server, real `autorl-worker` processes, real PPO training on a tiny budget."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import pytest
from test_checkpoints import policy_state
from test_worker import create, start_worker, wait_for

from autorl.client import Client
from autorl.rl.studies import trial_seed
from autorl.worker.training import train
from helpers import server_process, stop_process

pytestmark = pytest.mark.slow

BUDGET = 2048
EVERY = 256


def test_a_worker_killed_at_60_percent_is_resumed_by_the_next(
    sqlite_url: str, tmp_path: Path
) -> None:
    with server_process(sqlite_url, lease_seconds=6) as url, Client(url) as c:
        study_id = create(
            url,
            trials=1,
            parallel=1,
            train_steps=BUDGET,
            eval_interval=EVERY,
            checkpoint_every=EVERY,
            hyperparameters={"n_steps": 32, "batch_size": 64, "n_epochs": 2},
        )
        (trial,) = c.all_trials(study_id)
        first = start_worker(url, tmp_path, "w1")
        try:

            def far_enough() -> bool:
                kept = c.get_trial(trial.id).checkpoint
                return kept is not None and kept.step >= 0.6 * BUDGET

            wait_for(far_enough, timeout=300, what="a checkpoint at 60% of the budget")
            os.killpg(first.pid, signal.SIGKILL)  # no SIGTERM: no release, no last words
            first.wait(timeout=30)
        finally:
            stop_process(first)
        kept = c.get_trial(trial.id).checkpoint
        assert kept is not None and kept.attempt == 1 and kept.step < BUDGET
        second = start_worker(url, tmp_path, "w2", "--exit-when-idle")
        assert second.wait(timeout=300) == 0
        done = c.get_trial(trial.id)
        study = c.get_study(study_id)
        policy = policy_state(c.download_artifact(trial.id))

    assert done.state == "completed" and done.attempt == 2 and done.worker_id == "w2"
    m = done.metrics or {}
    # It went on from the last checkpoint: the budget trained once, not 160% of it.
    assert m["resumed_from_step"] == kept.step and m["train_steps"] == BUDGET
    assert m["resumed_exact"] == 1.0
    # One curve: the first worker's points up to the checkpoint, the second's after it.
    assert [p.step for p in done.measurements] == list(range(EVERY, BUDGET + 1, EVERY))
    assert done.checkpoint is None  # completed: its checkpoint went with its training
    log = (tmp_path / "w2.log").read_text()
    assert f"resumes from its checkpoint at step {kept.step} (exactly)" in log

    # The same training in one piece, here: the same curve, fitness and weights, bit for bit.
    whole = train(study.config, trial.parameters, seed=trial_seed(study.seed, trial.number))
    assert whole.metrics["fitness"] == m["fitness"]
    assert [(step, p["fitness"]) for step, p in whole.curve] == [
        (p.step, p.metrics["fitness"]) for p in done.measurements
    ]
    ours = policy_state(whole.artifact)
    assert ours.keys() == policy.keys()
    assert all(np.array_equal(ours[k].numpy(), policy[k].numpy()) for k in ours)
