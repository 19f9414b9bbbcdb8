"""`autorl evaluate`, `autorl best` and `autorl video` on a policy that a real worker trained and
uploaded to a real server: the re-evaluation reproduces the recorded fitness exactly (the policy
is deterministic and the episodes are the study's own), the best policy is saved with its
metadata, and a rollout is rendered offscreen to MP4 and GIF."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from autorl.cli.main import main
from autorl.client import Client
from autorl.client.models import Trial
from autorl.rl.studies import build_study_spec
from autorl.worker.evaluation import load_policy
from helpers import server_process, stop_process

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Trial]]:
    """A server holding one completed HT trial (tiny PPO on Hopper), with its policy."""
    tmp = tmp_path_factory.mktemp("evaluate")
    with server_process(f"sqlite:///{tmp / 'autorl.db'}") as url:
        spec, _ = build_study_spec(
            task="Hopper-v5",
            algorithm="ppo",
            search="none",
            objective="task",
            train_steps=256,
            eval_episodes=3,
            eval_interval=128,
            trials=1,
            parallel=1,
            seed=11,
            name="evaluate-ht",
            hyperparameters={"n_steps": 16, "batch_size": 64},
        )
        with Client(url) as c:
            study = c.create_study(spec)
            worker = subprocess.Popen(
                [sys.executable, "-m", "autorl.worker.cli", "--server", url, "--exit-when-idle"],
                env={**os.environ, "XDG_STATE_HOME": str(tmp / "state")},
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            try:
                assert worker.wait(timeout=180) == 0
            finally:
                stop_process(worker)
            deadline = time.monotonic() + 30
            while c.get_study(study.id).state != "completed" and time.monotonic() < deadline:
                time.sleep(0.2)
            (trial,) = c.all_trials(study.id)
            assert trial.state == "completed" and trial.has_artifact
            yield url, c.get_trial(trial.id)


def test_evaluate_reproduces_the_recorded_fitness(
    trained: tuple[str, Trial], capsys: pytest.CaptureFixture[str]
) -> None:
    url, trial = trained
    assert main(["evaluate", str(trial.id), "--server", url, "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["same_episodes"] is True and result["episodes"] == 3
    for key in ("fitness", "task_objective_mean", "standard_return_mean", "episode_length_mean"):
        row = result["comparison"][key]
        assert row["recorded"] == trial.metrics[key]  # type: ignore[index]
        assert row["evaluated"] == pytest.approx(row["recorded"], rel=1e-9, abs=1e-9)

    # Other episodes: a fresh estimate of the same policy, on another number of episodes.
    assert main(["evaluate", "evaluate-ht", "--server", url, "--episodes", "2", "--seed", "5"]) == 0
    shown = capsys.readouterr().out
    assert "2 episodes, other episodes" in shown and "fitness" in shown


def test_best_saves_the_policy_and_its_metadata(
    trained: tuple[str, Trial], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    url, trial = trained
    assert main(["best", "evaluate-ht", "--server", url, "--out", str(tmp_path), "--json"]) == 0
    (saved,) = json.loads(capsys.readouterr().out)
    assert saved["trial_id"] == trial.id and saved["fitness"] == trial.value
    policy = load_policy((tmp_path / "policy.zip").read_bytes())
    assert policy.meta["task"] == "Hopper-v5" and policy.normalizer is not None
    record = json.loads((tmp_path / "trial.json").read_text())
    assert record["trial"]["metrics"] == trial.metrics
    assert record["study"]["config"]["train_steps"] == 256
    assert len(record["trial"]["measurements"]) == len(trial.measurements) >= 2
    assert json.loads((tmp_path / "meta.json").read_text())["algorithm"] == "ppo"


def test_video_renders_a_rollout_offscreen(
    trained: tuple[str, Trial], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    url, trial = trained
    mp4 = tmp_path / "best.mp4"
    args = ["video", str(trial.id), "--server", url, "--frames", "4", "--every", "2", "--json"]
    assert main([*args, "--out", str(mp4)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["path"] == str(mp4) and 2 <= out["frames"] <= 4
    assert mp4.read_bytes()[4:8] == b"ftyp"  # an MP4 container
    gif = tmp_path / "best.gif"
    assert main([*args, "--out", str(gif)]) == 0
    played = json.loads(capsys.readouterr().out)
    assert gif.read_bytes()[:6] == b"GIF89a"
    from PIL import Image

    with Image.open(gif) as im:  # a delay browsers honour, and the rate it plays at reported
        assert im.info["duration"] >= 20 and played["fps"] == 1000 / im.info["duration"]


def test_a_gif_plays_in_about_real_time() -> None:
    from autorl.experiments.video import gif_timing

    assert gif_timing(125) == (4, 30)  # Hopper's 8 ms steps: browsers would show 100 ms each
    assert gif_timing(125 / 4) == (1, 30)  # --every 4 (the default)
    for fps in (10, 24, 25, 30, 50, 60, 62.5, 125, 500, 1000):
        k, delay = gif_timing(fps)
        assert delay >= 20 and delay % 10 == 0
        assert abs(delay - 1000 * k / fps) <= 0.1 * 1000 * k / fps + 1e-9
