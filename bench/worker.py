"""Training throughput through the worker against bare stable-baselines3, in the same run.

Worker: a live `autorl server` and one `autorl-worker` process train one trial of a reward study
(the re-weighted reward wrapper, the NaN checks, the hooks callback, heartbeats, learning-curve
measurements posted to the server). Its `steps_per_second` counts training time only (the
learning-curve evaluations are timed apart and excluded, and reported as wall time).
Bare: SB3's own SAC/PPO with the same hyperparameters on the plain gymnasium env, no callbacks.
Target: the worker keeps at least 95% of bare SB3's speed.

    .venv/bin/python bench/worker.py [--task Walker2d-v5] [--sac-steps 3000] [--ppo-steps 20000]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from autorl.client import Client  # noqa: E402
from autorl.worker.studies import build_study_spec, validate_config  # noqa: E402
from autorl.worker.training import effective_hyperparameters  # noqa: E402
from helpers import server_process  # noqa: E402


def bare_sb3(task: str, algorithm: str, steps: int, config: dict) -> float:
    """Steps per second of plain SB3 with the worker's hyperparameters."""
    torch.set_num_threads(1)
    hp = effective_hyperparameters(validate_config(config), {})
    venv = DummyVecEnv([lambda: gym.make(task)] * hp.get("n_envs", 1))
    common = {"policy_kwargs": {"net_arch": list(hp["net_arch"])}, "seed": 0, "device": "cpu"}
    if algorithm == "sac":
        keys = (
            "learning_rate",
            "learning_starts",
            "batch_size",
            "tau",
            "gamma",
            "train_freq",
            "gradient_steps",
            "ent_coef",
        )
        model = SAC(
            "MlpPolicy",
            venv,
            buffer_size=min(hp["buffer_size"], steps),
            **{k: hp[k] for k in keys},
            **common,
        )
    else:
        if hp["normalize"]:
            venv = VecNormalize(venv, gamma=hp["gamma"])
        keys = (
            "learning_rate",
            "n_steps",
            "batch_size",
            "n_epochs",
            "gamma",
            "gae_lambda",
            "clip_range",
            "ent_coef",
            "vf_coef",
            "max_grad_norm",
            "target_kl",
        )
        model = PPO("MlpPolicy", venv, **{k: hp[k] for k in keys}, **common)
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    return model.num_timesteps / (time.perf_counter() - t0)


def through_worker(task: str, algorithm: str, steps: int, tmp: Path) -> dict[str, float]:
    spec, seeds = build_study_spec(
        task=task,
        algorithm=algorithm,
        search="reward",
        objective="task",
        train_steps=steps,
        eval_episodes=2,
        trials=1,
        parallel=1,
        eval_interval=max(steps // 4, 1),
        name=f"bench-{algorithm}",
    )
    with server_process(f"sqlite:///{tmp / f'{algorithm}.db'}") as url, Client(url) as c:
        study = c.create_study(spec)
        for body in seeds:
            c.add_trial(study.id, body["parameters"])
        worker = subprocess.run(
            [
                sys.executable,
                "-m",
                "autorl.worker.cli",
                "--server",
                url,
                "--exit-when-idle",
                "--device",
                "cpu",
                "--outbox",
                str(tmp / "outbox"),
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            env={**os.environ, "MUJOCO_GL": "egl"},
        )
        if worker.returncode != 0:
            raise RuntimeError(worker.stdout[-3000:])
        (trial,) = c.all_trials(study.id)
        return dict(trial.metrics or {})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--task", default="Walker2d-v5")
    ap.add_argument("--sac-steps", type=int, default=3000)
    ap.add_argument("--ppo-steps", type=int, default=20480)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    print(f"{args.task}, 1 torch thread, CPU")
    print(
        f"{'algorithm':<9} {'steps':>7} {'bare SB3':>10} {'worker':>10} {'ratio':>7} "
        f"{'worker wall':>12}"
    )
    for algorithm, steps in (("sac", args.sac_steps), ("ppo", args.ppo_steps)):
        config = {
            "task": args.task,
            "algorithm": algorithm,
            "search": "reward",
            "objective": "task",
            "train_steps": steps,
            "eval_episodes": 2,
        }
        bare = bare_sb3(args.task, algorithm, steps, config)
        m = through_worker(args.task, algorithm, steps, tmp)
        ours = m["steps_per_second"]
        print(
            f"{algorithm:<9} {steps:7d} {bare:8.0f}/s {ours:8.0f}/s {ours / bare:6.1%} "
            f"{m['wall_time_s']:10.1f}s"
        )


if __name__ == "__main__":
    main()
