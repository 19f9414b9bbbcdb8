"""Trackers (worker/trackers.py) with the real libraries, read back with their own readers:
TensorBoard's EventAccumulator, MLflow's MlflowClient, W&B's offline run folder."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import pytest
from mlflow.tracking import MlflowClient
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from autorl.rl.spec import TrackerConfig, validate_config
from autorl.worker.trackers import RunInfo, Trackers, parse_tracker
from autorl.worker.training import train

pytestmark = pytest.mark.slow

CONFIG: dict[str, Any] = {
    "task": "Hopper-v5",
    "algorithm": "td3",
    "search": "reward",
    "train_steps": 300,
    "eval_episodes": 1,
    "eval_interval": 150,
    "curve_episodes": 1,
    "hyperparameters": {"learning_starts": 100, "batch_size": 32, "net_arch": [16]},
}
WEIGHTS = {"achievement": 1.0, "cost": 0.5, "survival": 1.0}


class _Forward:
    """The worker loop's part: curve points go to the trackers as they are made."""

    def __init__(self, trackers: Trackers) -> None:
        self.trackers = trackers

    def on_step(self, num_timesteps: int) -> bool:
        return True

    def on_evaluation(self, num_timesteps: int, metrics: dict[str, float]) -> None:
        self.trackers.log(num_timesteps, metrics)


def _run(number: int = 3, attempt: int = 1) -> RunInfo:
    return RunInfo(
        study="hopper-td3",
        study_id=7,
        trial_id=42,
        trial_number=number,
        attempt=attempt,
        worker_id="w1",
        algorithm="td3",
        task="Hopper-v5",
        search="reward",
        weights=WEIGHTS,
        hyperparameters={"learning_rate": 1e-3, "net_arch": [16]},
    )


def test_a_trial_is_read_back_from_tensorboard_and_mlflow(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_DIR", str(tmp_path))
    monkeypatch.setenv("WANDB_SILENT", "true")
    configs = [
        parse_tracker(f"tensorboard:{tmp_path / 'tb'}"),
        parse_tracker(f"mlflow:{tmp_path / 'mlruns'}"),
        parse_tracker("wandb:autorl-test"),
    ]
    trackers = Trackers(configs, _run())
    result = train(
        CONFIG, WEIGHTS, seed=5, hooks=_Forward(trackers), log_outputs=trackers.sb3_outputs
    )
    trackers.finish(result.metrics)
    assert trackers  # none failed

    events = EventAccumulator(str(tmp_path / "tb" / "hopper-td3-trial-3"))
    events.Reload()
    scalars = set(events.Tags()["scalars"])
    assert {"train/actor_loss", "train/critic_loss", "eval/fitness", "final/fitness"} <= scalars
    assert [e.step for e in events.Scalars("eval/fitness")] == [150, 300]
    (final,) = events.Scalars("final/fitness")
    assert final.value == pytest.approx(result.metrics["fitness"])
    assert "autorl/run/text_summary" in events.Tags()["tensors"]

    client = MlflowClient(tracking_uri=(tmp_path / "mlruns").as_uri())
    experiment = client.get_experiment_by_name("hopper-td3")
    assert experiment is not None
    (run,) = client.search_runs([experiment.experiment_id])
    assert run.info.run_name == "hopper-td3-trial-3" and run.info.status == "FINISHED"
    assert run.data.tags["autorl.trial_id"] == "42" and run.data.tags["autorl.algorithm"] == "td3"
    assert run.data.params["theta.cost"] == "0.5" and run.data.params["hp.net_arch"] == "[16]"
    assert run.data.metrics["fitness"] == pytest.approx(result.metrics["fitness"])
    curve = client.get_metric_history(run.info.run_id, "eval/fitness")
    assert [m.step for m in curve] == [150, 300]

    # W&B offline: the run's records, for `wandb sync` (no reader ships with wandb; the
    # records hold the run's name, config keys and metric names as they are).
    (records,) = (tmp_path / "wandb").glob("offline-run-*/run-*.wandb")
    data = records.read_bytes()
    for text in (b"hopper-td3-trial-3", b"autorl.trial_id", b"theta.cost", b"eval/fitness"):
        assert text in data


def test_a_failing_tracker_does_not_fail_the_trial(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the store's folder should be")
    caplog.set_level(logging.WARNING, "autorl.worker.trackers")
    trackers = Trackers([TrackerConfig(kind="mlflow", target=str(blocker / "mlruns"))], _run(4, 2))
    trackers.log(10, {"fitness": 1.0})
    trackers.finish({"fitness": 1.0, "train_steps": 10.0})
    assert not trackers
    assert "tracker mlflow failed" in caplog.text and "hopper-td3-trial-4-a2" in caplog.text


def test_trackers_are_checked_where_they_are_declared() -> None:
    config = validate_config({**CONFIG, "trackers": [{"kind": "tensorboard", "target": "tb"}]})
    assert config.to_dict()["trackers"] == [{"kind": "tensorboard", "target": "tb"}]
    assert "trackers" not in validate_config(CONFIG).to_dict()  # earlier configs compare equal
    with pytest.raises(ValueError, match="kind"):
        parse_tracker("comet:x")
    with pytest.raises(ValueError, match=r"trackers\.0\.kind"):
        validate_config({**CONFIG, "trackers": [{"kind": "neptune"}]})
