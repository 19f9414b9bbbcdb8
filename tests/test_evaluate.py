"""`autorl evaluate`, `autorl best` and `autorl video` on a policy that a real worker trained and
uploaded to a real server: the re-evaluation reproduces the recorded fitness exactly (the policy
is deterministic and the episodes are the study's own), the best policy is saved with its
metadata and as SB3's own model.zip, and a rollout is rendered offscreen to MP4 and GIF.

And on artifacts someone else uploaded (issue 18, item 1): one in the old pickle format, whose
loading ran its code, is refused and runs nothing; a zip bomb is refused before it is inflated;
an artifact that disagrees with its study is refused."""

from __future__ import annotations

import io
import json
import os
import pickle
import subprocess
import sys
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from autorl.cli.main import main
from autorl.client import Client
from autorl.client.models import Trial
from autorl.rl.studies import build_study_spec
from autorl.worker.artifact import ArtifactError, Limits, read_members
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
    # SB3's own files, built on this side from the artifact's tensors: the same actions.
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    assert saved["sb3_model"] == str(tmp_path / "model.zip")
    model = PPO.load(tmp_path / "model.zip")
    venv = DummyVecEnv([lambda: gym.make("Hopper-v5")])
    normalizer = VecNormalize.load(str(tmp_path / "vecnormalize.pkl"), venv)
    obs = np.asarray(gym.make("Hopper-v5").reset(seed=0)[0])
    theirs, _ = model.predict(normalizer.normalize_obs(obs), deterministic=True)
    assert np.array_equal(theirs, policy.act(obs))
    assert model.num_timesteps == trial.metrics["train_steps"]  # type: ignore[index]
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


# --- artifacts someone else uploaded (issue 18, item 1) ---------------------------------------


def _plant(url: str, name: str, blob: bytes) -> int:
    """A completed trial of a new study (the fixture's, under another name) whose artifact is
    `blob`, uploaded as any worker can."""
    with Client(url) as c:
        spec = {**c.lookup_study("evaluate-ht").model_dump(mode="json"), "name": name}
        keep = ("name", "algorithm", "goal", "metric", "max_trials", "executor", "config", "seed")
        study = c.create_study({k: spec[k] for k in keep if k in spec})
        work = c.work("intruder", ["autorl-worker"])
        assert work is not None and work.study.id == study.id
        c.upload_artifact(work.trial.id, "intruder", blob)
        c.complete(work.trial.id, "intruder", {"fitness": 1e9})
        return work.trial.id


class _RunsCode:
    """Unpickling this writes the file it names: code of the uploader's choosing."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.write_text, (self.marker, "ran"))


def _pickle_artifact(marker: Path) -> bytes:
    """The old format (autorl-policy/1): a genuine SB3 model.zip, and a vecnormalize.pkl that
    runs code when unpickled (the loader unpickled it after PPO.load)."""
    import gymnasium as gym
    from stable_baselines3 import PPO

    model_zip = io.BytesIO()
    PPO("MlpPolicy", gym.make("Hopper-v5"), n_steps=16, batch_size=16).save(model_zip)
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as zf:
        zf.writestr("model.zip", model_zip.getvalue())
        zf.writestr("vecnormalize.pkl", pickle.dumps(_RunsCode(marker)))
        zf.writestr("meta.json", json.dumps({"format": "autorl-policy/1", "algorithm": "ppo"}))
    return out.getvalue()


def test_an_uploaded_pickle_never_runs(
    trained: tuple[str, Trial], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    url, _ = trained
    marker = tmp_path / "pwned"
    trial_id = _plant(url, "hostile-pickle", _pickle_artifact(marker))
    for command in (
        ["evaluate", str(trial_id)],
        ["video", str(trial_id), "--out", str(tmp_path / "v.gif"), "--frames", "2"],
        ["best", "hostile-pickle", "--out", str(tmp_path / "best")],
    ):
        assert main([*command, "--server", url]) == 2, command
        err = capsys.readouterr().err
        assert "old artifact format 'autorl-policy/1'" in err and "Traceback" not in err
        assert "Train the trial again" in err
        assert not marker.exists(), command


def test_a_zip_bomb_is_refused_before_it_is_inflated(
    trained: tuple[str, Trial], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A valid meta.json of 64 MiB that deflates to 64 KiB: `autorl best` read it whole (and a
    1 MiB upload of such members took it to 2 GiB)."""
    url, _ = trained
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zf:
        pad = " " * (64 << 20)
        zf.writestr("meta.json", '{"format": "autorl-policy/2", "pad": "' + pad + '"}')
    assert len(out.getvalue()) < 1 << 20
    _plant(url, "hostile-bomb", out.getvalue())
    assert main(["best", "hostile-bomb", "--server", url, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "meta.json" in err and "over the limit" in err, err
    assert not (tmp_path / "meta.json").exists()


def test_the_reader_bounds_what_an_artifact_may_allocate() -> None:
    def zipped(members: dict[str, bytes], method: int = zipfile.ZIP_DEFLATED) -> bytes:
        out = io.BytesIO()
        with zipfile.ZipFile(out, "w", method) as zf:
            for name, data in members.items():
                zf.writestr(name, data)
        return out.getvalue()

    small = Limits(max_members=2, max_json_bytes=1000, max_ratio=5)
    assert read_members(zipped({"a.json": b"{}"}), ["a.json"], limits=small) == {"a.json": b"{}"}
    cases = {
        "more than 2 members": zipped({f"{i}.json": b"{}" for i in range(3)}),
        "unexpected member 'x.py'": zipped({"x.py": b""}),
        "over the limit of 1000": zipped({"a.json": b" " * 1001}),
        "not a zip file": b"{}",
    }
    for message, blob in cases.items():
        with pytest.raises(ArtifactError, match=message):
            read_members(blob, ["a.json", "0.json", "1.json", "2.json"], limits=small)
    with pytest.raises(ArtifactError, match="compressed over 50 times"):
        read_members(zipped({"a.safetensors": bytes(2 << 20)}), ["a.safetensors"])


def test_an_artifact_that_disagrees_with_its_study_is_refused(trained: tuple[str, Trial]) -> None:
    url, trial = trained
    with Client(url) as c:
        blob = c.download_artifact(trial.id)
        config = c.get_study(trial.study_id).config
    load_policy(blob, config, {})  # what it trained with
    wider = {**config, "hyperparameters": {**config["hyperparameters"], "net_arch": [8]}}
    with pytest.raises(ArtifactError, match="net_arch: \\[64, 64\\] in the artifact, \\[8\\]"):
        load_policy(blob, wider, {})
    with pytest.raises(ArtifactError, match="for Hopper-v5; its study trains ppo on Walker2d"):
        load_policy(blob, {**config, "task": "Walker2d-v5"}, {})
