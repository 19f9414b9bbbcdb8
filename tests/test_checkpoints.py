"""Checkpoints and resume (worker/checkpoints.py, worker/envstate.py): real SB3 runs on tiny
budgets, in this process.

Exactness: a run resumed from a checkpoint ends with the weights of the uninterrupted run bit
for bit (np.array_equal, tolerance 0), on the same machine, software and torch thread count.
That is what the checkpoint holds everything for (RNG states, env simulation states, the
VecNormalize statistics and running returns, SAC's replay buffer); across machines or
library versions float results may differ in the last bits, as any two SB3 runs may.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from stable_baselines3.common.policies import BasePolicy
from test_worker import FakeClient, _trial

from autorl.client.models import CheckpointInfo
from autorl.worker.artifact import ArtifactError, pack, read_checkpoint_meta
from autorl.worker.checkpoints import read_checkpoint
from autorl.worker.loop import _Follower
from autorl.worker.outbox import Outbox
from autorl.worker.policies import load_policy
from autorl.worker.training import TrainResult, train

pytestmark = pytest.mark.slow

WEIGHTS = {"achievement": 1.5, "cost": 0.1, "survival": 0.5}
PPO: dict[str, Any] = {
    "task": "Hopper-v5",
    "algorithm": "ppo",
    "search": "reward",
    "train_steps": 512,
    "eval_episodes": 1,
    "eval_interval": 128,
    "hyperparameters": {"n_steps": 16, "batch_size": 64, "n_epochs": 2},
}
SAC: dict[str, Any] = {
    "task": "Hopper-v5",
    "algorithm": "sac",
    "search": "reward",
    "train_steps": 300,
    "eval_episodes": 1,
    "eval_interval": 100,
    "hyperparameters": {"learning_starts": 50, "batch_size": 32, "net_arch": [32, 32]},
}


def policy_state(artifact: bytes) -> dict[str, Any]:
    """The state dict of an artifact's policy network."""
    net = load_policy(artifact).model
    assert isinstance(net, BasePolicy)
    return net.state_dict()


def _weights(result: TrainResult) -> list[np.ndarray]:
    state = policy_state(result.artifact)
    return [v.numpy() for _, v in sorted(state.items())]


def _same_weights(a: TrainResult, b: TrainResult) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(_weights(a), _weights(b), strict=True))


def _run(config: dict[str, Any], **kw: Any) -> tuple[TrainResult, list[tuple[int, bytes]]]:
    kept: list[tuple[int, bytes]] = []
    result = train(config, WEIGHTS, seed=7, on_checkpoint=lambda s, b: kept.append((s, b)), **kw)
    return result, kept


def test_ppo_resumes_bit_for_bit_and_checkpoints_change_nothing() -> None:
    plain = train(PPO, WEIGHTS, seed=7)  # no checkpoints: the run as it always was
    full, kept = _run({**PPO, "checkpoint_every": 128})
    assert [s for s, _ in kept] == [128, 256, 384]  # rollout starts at or past each multiple
    assert _same_weights(plain, full) and plain.metrics["fitness"] == full.metrics["fitness"]
    assert "resumed_from_step" not in full.metrics  # a plain run's metrics are as before

    seen = []
    resumed = train(
        {**PPO, "checkpoint_every": 128},
        WEIGHTS,
        seed=7,
        resume_from=kept[1][1],
        on_resume=lambda step, error, exact: seen.append((step, error, exact)),
    )
    assert seen == [(256, None, True)]
    assert _same_weights(full, resumed)
    assert resumed.metrics["fitness"] == full.metrics["fitness"]
    assert resumed.metrics["train_steps"] == 512 and resumed.metrics["resumed_from_step"] == 256
    assert resumed.metrics["resumed_exact"] == 1.0
    # Its curve goes on after the checkpoint, point for point the uninterrupted run's.
    assert resumed.curve == [p for p in full.curve if p[0] > 256]


def test_sac_resumes_bit_for_bit_with_its_replay_buffer() -> None:
    config = {**SAC, "checkpoint_every": 100, "checkpoint_replay_buffer": True}
    full, kept = _run(config)
    assert [s for s, _ in kept] == [100, 200]
    meta = read_checkpoint_meta(kept[1][1])
    assert (meta["replay_buffer"], meta["envs"], meta["exact"]) == ("kept", "kept", True)
    resumed = train(config, WEIGHTS, seed=7, resume_from=kept[1][1])
    assert _same_weights(full, resumed)
    assert resumed.metrics["fitness"] == full.metrics["fitness"]
    assert resumed.metrics["train_steps"] == 300 and resumed.metrics["resumed_exact"] == 1.0


def test_sac_without_its_replay_buffer_refills_it_and_says_so() -> None:
    config = {**SAC, "checkpoint_every": 100}
    _, kept = _run(config)
    meta = read_checkpoint_meta(kept[0][1])
    assert (meta["replay_buffer"], meta["exact"]) == ("dropped", False)
    small = max(len(b) for _, b in kept)
    assert small < min(len(b) for _, b in _run({**config, "checkpoint_replay_buffer": True})[1])
    resumed = train(config, WEIGHTS, seed=7, resume_from=kept[0][1])
    assert resumed.resumed is not None and resumed.resumed.replay_buffer == "dropped"
    assert resumed.metrics["train_steps"] == 300 and resumed.metrics["resumed_exact"] == 0.0
    assert np.isfinite(resumed.metrics["fitness"])


def test_a_checkpoint_that_cannot_be_used_starts_the_run_over() -> None:
    config = {**PPO, "checkpoint_every": 256}
    fresh, kept = _run(config)
    other = {**config, "hyperparameters": {**PPO["hyperparameters"], "n_epochs": 3}}
    with pytest.raises(ArtifactError, match="hyperparameters"):
        read_checkpoint(
            kept[0][1],
            algorithm="ppo",
            task="Hopper-v5",
            hyperparameters={"n_epochs": 3},
        )
    not_a_zip = b"PK\x05\x06 not a checkpoint"
    hollow = pack({"meta.json": read_checkpoint_meta(kept[0][1])}, {})  # no state in it
    for blob, why in ((not_a_zip, "zip"), (hollow, "state.json"), (_run(other)[1][0][1], "hyper")):
        seen: list[Any] = []

        def heard(step: int | None, error: str | None, exact: bool, seen: list[Any] = seen) -> None:
            seen.append((step, error))

        out = train(config, WEIGHTS, seed=7, resume_from=blob, on_resume=heard)
        assert out.resumed is None and out.resume_error is not None and why in out.resume_error
        assert seen == [(None, out.resume_error)]
        # It started over: the very run a fresh start makes.
        assert _same_weights(fresh, out) and "resumed_from_step" not in out.metrics


class CheckpointClient(FakeClient):
    """test_worker's stand-in for the client, with the checkpoint calls."""

    def upload_checkpoint(
        self, trial_id: int, worker_id: str, step: int, data: bytes, **kw: Any
    ) -> None:
        self._call(f"checkpoint {step}", trial_id)

    def delete_checkpoint(self, trial_id: int, worker_id: str, **kw: Any) -> None:
        self._call("drop checkpoint", trial_id)


def test_the_follower_sends_checkpoints_in_order_and_only_the_latest_waiting(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    client = CheckpointClient(down=2)
    trial = _trial().model_copy(
        update={
            "checkpoint": CheckpointInfo(
                trial_id=7, step=50, size=1, sha256="", attempt=1, worker_id="w0"
            )
        }
    )
    follower = _Follower(client, trial, "w", threading.Event(), Outbox(tmp_path / "box"))  # type: ignore[arg-type]
    with caplog.at_level(logging.INFO, logger="autorl.worker"):
        follower.on_resume(None, "not a zip file", False)  # it starts over
        follower.on_evaluation(100, {"fitness": 1.0})
        follower.on_checkpoint(100, b"first")
        follower.on_checkpoint(200, b"second")  # before the first could go: it replaces it
        follower.on_evaluation(200, {"fitness": 2.0})
        follower.start()
        follower.done.set()
        follower.join(timeout=20)
    assert not follower.is_alive()
    sent = [c for c, _ in client.calls if c != "heartbeat"]
    assert sent == ["drop checkpoint", "measurement 100", "checkpoint 200", "measurement 200"]
    lines = [r.getMessage() for r in caplog.records if "cannot be resumed" in r.getMessage()]
    assert lines == [
        "trial 7: its checkpoint at step 50 cannot be resumed (not a zip file); training "
        "starts over"
    ]
