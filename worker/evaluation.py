"""J(pi): deterministic Monte Carlo rollouts of a policy, scored on both objectives.

The trained artifact and its loader live in policies.py (tensors and plain data only; loading
runs nothing from it); their names are kept here too.

Evaluation episodes run on the raw gymnasium env (standard reward, no proxy weights), seeded
eval_seed(study seed) + k: the same start states for every trial of a study, and disjoint from
the training seeds (rl/studies.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm

from autorl.rl.objectives import EpisodeOutcome, EpisodeRecorder, summarize
from autorl.rl.rewards import make_task_env
from autorl.rl.studies import StudyConfig, eval_seed, validate_config
from autorl.rl.tasks import Diverged, Task

from .artifact import POLICY_FORMAT as ARTIFACT_FORMAT
from .policies import Policy, load_policy, pack_artifact

__all__ = [
    "ARTIFACT_FORMAT",
    "Policy",
    "evaluate",
    "load_policy",
    "pack_artifact",
    "run_episodes",
    "trial_metrics",
]


def run_episodes(
    policy: Policy,
    env: gym.Env,
    task: Task,
    *,
    episodes: int,
    seed: int,
    before_episode: Callable[[], object] | None = None,
) -> list[EpisodeOutcome]:
    """Roll the deterministic policy out for `episodes` episodes seeded seed, seed+1, ...,
    scored on the task's objective (and, for a task not declared complete, the residual's
    return: what its components leave out).

    `before_episode` is called before each episode: an exception from it abandons the rollouts
    (the worker's shutdown; an episode is at most ~1000 steps, a second or so)."""
    recorder = EpisodeRecorder(task.objective, residual=None if task.complete else task.components)
    outcomes = []
    for k in range(episodes):
        if before_episode is not None:
            before_episode()
        obs, info = env.reset(seed=seed + k)
        policy.reset()
        recorder.reset(info, recorder.read_probe(env))
        done = False
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy.act(obs))
            if not np.isfinite(obs).all():
                raise Diverged("non-finite observation while evaluating the policy")
            recorder.step(info, float(reward), recorder.read_probe(env))
            done = terminated or truncated
        outcomes.append(recorder.outcome())
    return outcomes


def evaluate(
    policy: Policy | BaseAlgorithm | bytes,
    config: StudyConfig | Mapping[str, Any],
    *,
    episodes: int | None = None,
    seed: int | None = None,
    env: gym.Env | None = None,
    device: str = "cpu",
    before_episode: Callable[[], object] | None = None,
) -> dict[str, float]:
    """Score a policy (an artifact, or an SB3 model) on both objectives; `fitness` is the
    study's chosen one. An SB3 model is used with the VecNormalize of its env, if any.

    Defaults: the config's eval_episodes, on the study's evaluation seeds. Keys:
    task_objective_mean/std, standard_return_mean/std, episode_length_mean/std, fitness, and for
    HumanoidStandup height_final_mean/std and height_max_mean/std (the objective is the final
    height). `env` lets a caller reuse one env across evaluations; `before_episode` is called
    before each episode (run_episodes).
    """
    cfg = config if isinstance(config, StudyConfig) else validate_config(config)
    if isinstance(policy, (bytes, bytearray)):
        policy = load_policy(bytes(policy), device=device)
    elif isinstance(policy, BaseAlgorithm):
        policy = Policy(policy, policy.get_vec_normalize_env())
    task = cfg.resolved_task
    own_env = env is None
    env = make_task_env(task) if env is None else env
    try:
        outcomes = run_episodes(
            policy,
            env,
            task,
            episodes=cfg.eval_episodes if episodes is None else episodes,
            seed=eval_seed(cfg.seed) if seed is None else seed,
            before_episode=before_episode,
        )
    finally:
        if own_env:
            env.close()
    metrics = summarize(outcomes, cfg.objective)
    bad = {k: v for k, v in metrics.items() if not math.isfinite(v)}
    if bad:
        raise Diverged(f"non-finite evaluation metrics {bad}")
    return metrics


def trial_metrics(
    evaluation: Mapping[str, float],
    *,
    train_steps: int,
    train_time_s: float,
    eval_time_s: float,
    wall_time_s: float,
    train_cpu_time_s: float | None = None,
) -> dict[str, float]:
    """A finished trial's metrics: the final evaluation plus the cost of getting it.

    `train_time_s` excludes the learning-curve evaluations, so `steps_per_second` is the
    training throughput; `wall_time_s` is everything (set-up, training, evaluations, saving).
    `train_cpu_time_s` is the training process's CPU time over the same span (all its threads):
    on a shared machine, train_steps / train_cpu_time_s is the throughput that other jobs
    disturb far less than the wall-clock one.
    """
    out = {
        **evaluation,
        "train_steps": float(train_steps),
        "train_time_s": train_time_s,
        "eval_time_s": eval_time_s,
        "wall_time_s": wall_time_s,
        "steps_per_second": train_steps / train_time_s if train_time_s > 0 else 0.0,
    }
    if train_cpu_time_s is not None:
        out["train_cpu_time_s"] = train_cpu_time_s
    return out
