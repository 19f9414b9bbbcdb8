"""Training throughput through the worker against bare stable-baselines3, in the same run.

Worker: a live `autorl server` (leases of 20 s, so a heartbeat every 5 s) and one `autorl-worker`
process train one trial of a reward study: the re-weighted reward wrapper, the NaN checks, the
hooks callback, the heartbeat thread, learning-curve measurements posted to the server. Its
time counts training only: the learning-curve evaluations are timed apart and excluded.
Bare: SB3's own SAC/PPO in a process of its own, on the plain gymnasium env (PPO: the same 8 envs
and VecNormalize), no callbacks, the same seed. The bench checks that both trained with the same
hyperparameters (the worker's policy artifact against the bare model) and stops if not.

On a shared machine wall-clock speed swings with whatever else runs, so the runs are repeated and
interleaved (bare, worker, worker, bare, bare, worker, ...: each pair in alternating order, so a
drifting load favours neither), and each is also measured in steps per CPU-second of the training
process (for the worker, all its threads: training, heartbeats, HTTP), which other jobs disturb
far less. The ratios are the medians of the pairs' ratios.
Target: the worker keeps at least 95% of bare SB3's speed.

    .venv/bin/python bench/worker.py [--task Walker2d-v5] [--sac-steps 3000] [--ppo-steps 20480]
        [--repeats 3] [--algorithms sac,ppo]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from autorl.client import Client
from autorl.rl.algorithms import ALGORITHMS
from autorl.rl.studies import build_study_spec, trial_seed
from autorl.server.process import server_process

ROOT = Path(__file__).resolve().parents[1]
LEASE_S = 20.0

# What signature() reads off a model besides the common attributes.
SAC_SIGNATURE = (*ALGORITHMS["sac"].constructor, "target_entropy", "target_update_interval")
PPO_SIGNATURE = (*ALGORITHMS["ppo"].constructor, "clip_range_vf", "normalize_advantage")

# --- bare SB3 (run in a child process: `bench/worker.py --bare-child JSON`) --------------------


def signature(model: Any, normalizer: Any) -> dict[str, Any]:
    """What a run trains with, read off the SB3 model (and its VecNormalize) themselves."""

    def plain(v: Any) -> Any:
        if callable(v):  # an SB3 schedule (learning rate, clip range): its value at the start
            v = v(1.0)
        if hasattr(v, "frequency"):  # TrainFreq
            return [v.frequency, v.unit.value]
        return v if isinstance(v, (str, int, float, bool, type(None))) else repr(v)

    out: dict[str, Any] = {
        "class": type(model).__name__,
        "n_envs": model.n_envs,
        "seed": model.seed,
        "net_arch": model.policy_kwargs.get("net_arch"),
        "learning_rate": plain(model.lr_schedule),
    }
    names = SAC_SIGNATURE if type(model).__name__ == "SAC" else PPO_SIGNATURE
    out.update({k: plain(getattr(model, k)) for k in names})
    out["normalizer"] = (
        None
        if normalizer is None
        else {
            k: plain(getattr(normalizer, k))
            for k in ("norm_obs", "norm_reward", "gamma", "clip_obs", "clip_reward", "epsilon")
        }
    )
    return out


def bare_child(spec: dict[str, Any]) -> dict[str, Any]:
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from autorl.rl.studies import validate_config
    from autorl.worker.training import effective_hyperparameters, sb3_kwargs

    torch.set_num_threads(1)  # the worker's default (--torch-threads 1)
    cfg = validate_config(spec["config"])
    hp = effective_hyperparameters(cfg, {})
    task, steps = cfg.task, cfg.train_steps
    venv: Any = DummyVecEnv([lambda: gym.make(task)] * hp.get("n_envs", 1))
    normalizer = None
    if cfg.algorithm == "ppo" and hp["normalize"]:
        venv = normalizer = VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=hp["gamma"])
    cls = SAC if cfg.algorithm == "sac" else PPO
    model: Any = cls("MlpPolicy", venv, seed=spec["seed"], device="cpu", **sb3_kwargs(cfg, hp))
    t0, c0 = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=steps)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "steps": model.num_timesteps,
        "wall_s": wall,
        "cpu_s": cpu,
        "signature": signature(model, normalizer),
    }


def run_bare(spec: dict[str, Any]) -> dict[str, Any]:
    out = subprocess.run(
        [sys.executable, __file__, "--bare-child", json.dumps(spec)],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    if out.returncode != 0:
        raise RuntimeError(f"bare SB3 failed:\n{out.stderr[-3000:]}")
    return dict(json.loads(out.stdout.splitlines()[-1]))


# --- through the worker -----------------------------------------------------------------------


def run_worker(url: str, spec: dict[str, Any], seeds: list[dict[str, Any]], tmp: Path) -> Any:
    with Client(url) as c:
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
                "--max-trials",
                "1",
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
            raise RuntimeError(
                f"the worker failed:\n{worker.stdout[-3000:]}{worker.stderr[-3000:]}"
            )
        (trial,) = c.all_trials(study.id)
        if trial.state != "completed":
            raise RuntimeError(f"trial {trial.id} is {trial.state}: {trial.infeasible_reason}")
        trial = c.get_trial(trial.id)  # with its measurements
        return trial, c.download_artifact(trial.id)


def worker_signature(artifact: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
    from autorl.worker.policies import load_model

    model, normalizer, meta = load_model(artifact)
    return signature(model, normalizer), meta


# --- the bench --------------------------------------------------------------------------------


@dataclass
class Pair:
    bare_wall: float  # steps/s
    bare_cpu: float  # steps per CPU-second
    worker_wall: float
    worker_cpu: float
    worker_total_s: float  # the worker's wall time for the trial (set-up, evaluations, saving)


def bench(url: str, task: str, algorithm: str, steps: int, repeats: int, tmp: Path) -> list[Pair]:
    pairs: list[Pair] = []
    checked = False
    for r in range(repeats):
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
            name=f"bench-{algorithm}-{r}",
        )
        bare_spec = {"config": spec["config"], "seed": trial_seed(spec["seed"], 0)}
        results: dict[str, Any] = {}
        for which in ("bare", "worker") if r % 2 == 0 else ("worker", "bare"):
            load = os.getloadavg()[0]
            if which == "bare":
                results["bare"] = run_bare(bare_spec)
            else:
                results["worker"] = run_worker(url, spec, seeds, tmp)
            print(f"  {algorithm} #{r + 1} {which:<6} done (load average {load:.1f} before)")
        b = results["bare"]
        trial, artifact = results["worker"]
        if not checked:
            theirs, meta = worker_signature(artifact)
            if meta["seed"] != bare_spec["seed"] or theirs != b["signature"]:
                diff = {
                    k: (b["signature"].get(k), theirs.get(k))
                    for k in sorted(set(theirs) | set(b["signature"]))
                    if theirs.get(k) != b["signature"].get(k)
                }
                raise SystemExit(f"bare SB3 and the worker differ (bare, worker): {diff}")
            print(f"  {algorithm}: bare SB3 and the worker train with the same settings: {theirs}")
            checked = True
        m = trial.metrics or {}
        pairs.append(
            Pair(
                bare_wall=b["steps"] / b["wall_s"],
                bare_cpu=b["steps"] / b["cpu_s"],
                worker_wall=m["train_steps"] / m["train_time_s"],
                worker_cpu=m["train_steps"] / m["train_cpu_time_s"],
                worker_total_s=m["wall_time_s"],
            )
        )
        p = pairs[-1]
        print(
            f"  {algorithm} #{r + 1}: bare {p.bare_wall:.1f}/s ({p.bare_cpu:.1f}/cpu-s), "
            f"worker {p.worker_wall:.1f}/s ({p.worker_cpu:.1f}/cpu-s): "
            f"{p.worker_wall / p.bare_wall:.1%} wall, {p.worker_cpu / p.bare_cpu:.1%} CPU "
            f"({len(trial.measurements)} learning-curve points posted)",
            flush=True,
        )
    return pairs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--task", default="Walker2d-v5")
    ap.add_argument("--sac-steps", type=int, default=3000)
    ap.add_argument("--ppo-steps", type=int, default=20480)
    ap.add_argument("--repeats", type=int, default=3, help="bare/worker pairs per algorithm")
    ap.add_argument("--algorithms", default="sac,ppo")
    ap.add_argument("--bare-child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.bare_child:
        print(json.dumps(bare_child(json.loads(args.bare_child))))
        return
    tmp = Path(tempfile.mkdtemp())
    budgets = {"sac": args.sac_steps, "ppo": args.ppo_steps}
    algorithms = [a.strip() for a in args.algorithms.split(",") if a.strip()]
    print(
        f"{args.task}, 1 torch thread, CPU ({os.cpu_count()} cores), {args.repeats} interleaved "
        f"bare/worker pairs per algorithm, load average {os.getloadavg()[0]:.1f} at the start",
        flush=True,
    )
    rows = []
    with server_process(f"sqlite:///{tmp / 'bench.db'}", lease_seconds=LEASE_S) as url:
        for algorithm in algorithms:
            pairs = bench(url, args.task, algorithm, budgets[algorithm], args.repeats, tmp)
            rows.append((algorithm, budgets[algorithm], pairs))
    med = statistics.median
    print()
    print(
        f"{'algorithm':<9} {'steps':>6} | {'steps/s (wall)':^25} | {'steps per CPU-second':^25} |"
        f" {'worker':>7}"
    )
    print(
        f"{'':<9} {'':>6} | {'bare':>7} {'worker':>7} {'ratio':>9} | {'bare':>7} {'worker':>7} "
        f"{'ratio':>9} | {'trial':>7}"
    )
    for algorithm, steps, pairs in rows:
        print(
            f"{algorithm:<9} {steps:6d} | {med(p.bare_wall for p in pairs):7.1f} "
            f"{med(p.worker_wall for p in pairs):7.1f} "
            f"{med(p.worker_wall / p.bare_wall for p in pairs):9.1%} | "
            f"{med(p.bare_cpu for p in pairs):7.1f} {med(p.worker_cpu for p in pairs):7.1f} "
            f"{med(p.worker_cpu / p.bare_cpu for p in pairs):9.1%} | "
            f"{med(p.worker_total_s for p in pairs):6.1f}s"
        )
        ratios = ", ".join(
            f"{p.worker_wall / p.bare_wall:.0%}/{p.worker_cpu / p.bare_cpu:.0%}" for p in pairs
        )
        print(f"{'':<9} {'':>6}   pairs (wall/CPU): {ratios}")
    print(
        "medians over the pairs; ratio = worker / bare, per pair; 'trial' is the worker's whole "
        "trial (set-up, learning-curve and final evaluations, saving)"
    )


if __name__ == "__main__":
    main()
