"""pi(theta) = RL(R(theta)): train one trial's agent (any algorithm of rl/algorithms.py) and
score it.

`train(config, parameters, seed=..., hooks=...)` knows nothing of HTTP: the worker loop passes
TrainingHooks, called from an SB3 callback, to hear of progress and to stop a trial early.
docs/rl.md maps the paper's hand-tuned hyperparameters (Table 5) onto SB3 and gives the reasons.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import math
import platform
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import KVWriter, Logger
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper, VecNormalize

from autorl.rl import algorithms
from autorl.rl.algorithms import get_algorithm, recipe
from autorl.rl.objectives import measure_for
from autorl.rl.rewards import check_action_space, make_env, make_task_env
from autorl.rl.spec import StudyConfig, check_parameters, validate_config
from autorl.rl.studies import eval_seed
from autorl.rl.tasks import Diverged, InvalidConfig, Task, standard_weights

from .algorithms import construct
from .evaluation import Policy, evaluate, load_policy, pack_artifact, trial_metrics

__all__ = [
    "TRAINING_CODE_VERSION",
    "Diverged",
    "InvalidConfig",
    "TrainResult",
    "TrainingHooks",
    "fingerprint",
    "load_policy",
    "resolve_device",
    "train",
]


class TrainingHooks(Protocol):
    """How the worker loop follows a training run. Both calls are made on the training thread.

    `on_step` is called after every environment step (every vectorized step for PPO, so
    num_timesteps grows by n_envs): it must be cheap, no I/O (read a flag another thread sets).
    It is also called between the episodes of every evaluation (the learning-curve points and
    the final one), where its answer is ignored (a stop asked for then lets the evaluation
    finish): to abandon a run at once, e.g. on shutdown, raise from it; the exception leaves
    train() within one evaluation episode.
    """

    def on_step(self, num_timesteps: int) -> bool:
        """False stops training (e.g. the server said should_stop)."""
        ...

    def on_evaluation(self, num_timesteps: int, metrics: dict[str, float]) -> None:
        """A learning-curve point: a short evaluation every `eval_interval` steps."""
        ...


class _NoHooks:
    def on_step(self, num_timesteps: int) -> bool:
        return True

    def on_evaluation(self, num_timesteps: int, metrics: dict[str, float]) -> None:
        pass


@dataclass
class TrainResult:
    metrics: dict[str, float]  # the final evaluation and timings (evaluation.trial_metrics)
    artifact: bytes  # the policy zip (evaluation.pack_artifact / load_policy)
    curve: list[tuple[int, dict[str, float]]] = field(default_factory=list)
    stopped_early: bool = False  # hooks.on_step returned False
    hyperparameters: dict[str, Any] = field(default_factory=dict)  # as trained with
    weights: dict[str, float] = field(default_factory=dict)  # reward multipliers


def _finite(x: Any) -> bool:
    return bool(np.isfinite(x).all())


class _CheckFinite(VecEnvWrapper):
    """Raise Diverged on a NaN/inf action from the policy or observation from the env.

    (Rewards are checked by ReweightedReward.) Sits directly on the DummyVecEnv, so it sees raw
    observations, before any normalization.
    """

    def step_async(self, actions: np.ndarray) -> None:
        if not _finite(actions):
            raise Diverged("the policy produced a non-finite action")
        self.venv.step_async(actions)

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        if not _finite(obs):
            raise Diverged("the environment returned a non-finite observation")
        return obs, rewards, dones, infos

    def reset(self) -> Any:
        obs = self.venv.reset()
        if not _finite(obs):
            raise Diverged("the environment returned a non-finite observation at reset")
        return obs


class _HooksCallback(BaseCallback):
    """Counters only on the per-step path; evaluations every `eval_interval` steps; the losses
    SB3 logged are checked for NaN/inf before each rollout (i.e. after each training phase).

    A learning-curve point falls due during a rollout but is measured when the rollout's update
    is done (at the next rollout's start, or the end of training): so the last point is the
    trained policy, not the one before PPO's last update."""

    def __init__(
        self,
        hooks: TrainingHooks,
        evaluate_now: Callable[[], dict[str, float]],
        eval_interval: int | None,
    ) -> None:
        super().__init__(verbose=0)
        self._step_hook = hooks.on_step
        self._hooks = hooks
        self._evaluate_now = evaluate_now
        self._interval = eval_interval
        self._next_eval = eval_interval if eval_interval else math.inf
        self.curve: list[tuple[int, dict[str, float]]] = []
        self.eval_time_s = 0.0
        self.eval_cpu_s = 0.0
        self.stopped = False

    def _on_step(self) -> bool:
        if self._step_hook(self.num_timesteps):
            return True
        self.stopped = True
        return False

    def _evaluate(self, n: int) -> None:
        assert self._interval
        while self._next_eval <= n:
            self._next_eval += self._interval
        t0, c0 = time.perf_counter(), time.process_time()
        metrics = self._evaluate_now()
        self.eval_time_s += time.perf_counter() - t0
        self.eval_cpu_s += time.process_time() - c0
        self.curve.append((n, metrics))
        self._hooks.on_evaluation(n, metrics)

    def _on_rollout_start(self) -> None:
        check_losses(self.model)
        if self.num_timesteps >= self._next_eval:
            self._evaluate(self.num_timesteps)

    def _on_training_end(self) -> None:
        check_losses(self.model)
        if not self.stopped and self.num_timesteps >= self._next_eval:
            self._evaluate(self.num_timesteps)


def check_losses(model: BaseAlgorithm) -> None:
    """Raise Diverged if a loss SB3 logged since the last log dump is NaN/inf."""
    for key, value in model.logger.name_to_value.items():
        if "loss" in key and not math.isfinite(value):
            raise Diverged(f"{key} is {value} after {model.num_timesteps} steps")


def check_parameters_finite(model: BaseAlgorithm) -> None:
    for name, p in model.policy.named_parameters():
        if not torch.isfinite(p).all():
            raise Diverged(f"policy parameter {name} is not finite")


def resolve_device(device: str, algorithm: str) -> str:
    """auto: CUDA for the replay learners (SAC, TD3, ...) when there is a GPU; the CPU for the
    others, whose small MLP policies run faster there (SB3's own advice: it warns when PPO with
    an MLP is put on a GPU)."""
    if device == "auto":
        gpu = get_algorithm(algorithm).family.prefers_gpu
        return "cuda" if gpu and torch.cuda.is_available() else "cpu"
    if device == "cpu":
        return device
    if device == "cuda" or device.startswith("cuda:"):
        if not torch.cuda.is_available():
            raise InvalidConfig(f"device {device!r} asked for but no CUDA GPU is available")
        return device
    raise InvalidConfig(f"unknown device {device!r}; use auto, cpu or cuda")


def _make_vec_env(task: Task, weights: Mapping[str, float], n_envs: int) -> VecEnv:
    def factory() -> gym.Env:
        env = make_env(task, weights)
        check_action_space(env, task)
        return env

    return _CheckFinite(DummyVecEnv([factory] * n_envs))


def sb3_kwargs(cfg: StudyConfig, hp: Mapping[str, Any]) -> dict[str, Any]:
    """The SB3 constructor's keyword arguments for these hyperparameters (bench/worker.py builds
    its bare-SB3 baseline from the same)."""
    return recipe(cfg.algorithm, hp, cfg.train_steps).kwargs


def effective_hyperparameters(cfg: StudyConfig, parameters: Mapping[str, Any]) -> dict[str, Any]:
    """The preset's hand-tuned values, then the study's fixed overrides, then the trial's HP
    parameters (rl.algorithms.effective_hyperparameters)."""
    overrides = dict(cfg.hyperparameters)
    if cfg.search == "hyperparameters":
        overrides.update(parameters)
    return algorithms.effective_hyperparameters(
        cfg.algorithm, cfg.preset, overrides, cfg.train_steps
    )


# What train() makes of the same inputs changes only when this changes: bump it with any change
# to training or evaluation that alters a result for the same config, parameters and seed, so
# that results of the old code are never reused for the new (server/reuse.py).
TRAINING_CODE_VERSION = 1


def fingerprint(
    config: Mapping[str, Any],
    parameters: Mapping[str, Any],
    *,
    seed: int,
    device: str = "auto",
    torch_threads: int | None = 1,
) -> str:
    """The digest of what train() would train and how its result is scored: two trials with
    the same fingerprint have the same outcome, so the second reuses the first's.

    It holds the task, the algorithm, the effective hyperparameters (the preset's, the study's
    fixed ones and the trial's), the reward weights, the training budget and seed, the
    evaluation (episodes, seeds, objective), the device and torch threads (floating-point
    results differ between them), and the versions of the code and libraries that compute it.
    It leaves out what does not change the result: the study's name and experiment tag, its
    early-stopping rule (a result that stopped early is never reused: the worker completes it
    without its fingerprint) and its learning-curve settings (a reused trial carries the curve
    its source drew). Raises InvalidConfig as train() would."""
    cfg = validate_config(config)
    params = check_parameters(cfg, parameters)
    hp = effective_hyperparameters(cfg, params)
    weights = params if cfg.search == "reward" else standard_weights(cfg.task)
    spec = {
        "code": TRAINING_CODE_VERSION,
        "task": cfg.task,
        "algorithm": cfg.algorithm,
        "hyperparameters": hp,
        "weights": weights,
        "train_steps": cfg.train_steps,
        "seed": seed,
        "evaluation": {
            "episodes": cfg.eval_episodes,
            "first_seed": eval_seed(cfg.seed),
            "objective": cfg.objective,
        },
        "device": resolve_device(device, cfg.algorithm),
        "torch_threads": torch_threads,
        "versions": {
            "stable_baselines3": stable_baselines3.__version__,
            "gymnasium": gym.__version__,
            "mujoco": _version("mujoco"),
            "torch": torch.__version__,
            "numpy": np.__version__,
        },
    }
    text = json.dumps(spec, sort_keys=True, separators=(",", ":"), default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


def _version(package: str) -> str:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return "none"


def train(
    config: Mapping[str, Any],
    parameters: Mapping[str, Any],
    *,
    seed: int,
    hooks: TrainingHooks | None = None,
    device: str = "auto",
    torch_threads: int | None = 1,
    log_outputs: Sequence[KVWriter] = (),
) -> TrainResult:
    """Train one trial and evaluate it.

    `parameters` are the trial's: reward multipliers (search=reward), hyperparameters
    (search=hyperparameters) or nothing (search=none). `seed` is the trial seed
    (studies.trial_seed). `torch_threads` None leaves torch's thread count alone; the default 1
    keeps N workers on N cores from fighting. Raises InvalidConfig before training starts, and
    Diverged when training or evaluation meets NaN/inf. `log_outputs` are SB3 logger outputs
    the run's logger writes to (a tracker's TensorBoard files); SB3's logger records and dumps
    the same with or without them, so they change nothing in training.
    """
    t_start = time.perf_counter()
    cfg = validate_config(config)
    params = check_parameters(cfg, parameters)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InvalidConfig(f"seed={seed!r} must be a non-negative integer")
    task = cfg.resolved_task
    measure_for(task.objective)  # a function objective imports now, not after training
    hp = effective_hyperparameters(cfg, params)
    weights = params if cfg.search == "reward" else standard_weights(task)
    device = resolve_device(device, cfg.algorithm)
    if torch_threads is not None:
        torch.set_num_threads(torch_threads)

    how = recipe(cfg.algorithm, hp, cfg.train_steps)
    venv = _make_vec_env(task, weights, how.n_envs)
    normalizer: VecNormalize | None = None
    if how.normalize:
        normalizer = VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=how.gamma)
        venv = normalizer
    model = construct(how, venv, seed=seed, device=device)
    if log_outputs:
        model.set_logger(Logger(folder=None, output_formats=list(log_outputs)))
    meta = {
        "task": task.env_id,
        "algorithm": cfg.algorithm,
        "config": cfg.to_dict(),
        "weights": weights,
        "hyperparameters": hp,
        "seed": seed,
        "device": device,
        "versions": {
            "python": platform.python_version(),
            "stable_baselines3": stable_baselines3.__version__,
            "gymnasium": gym.__version__,
            "torch": torch.__version__,
        },
    }
    policy = Policy(model, normalizer, meta)
    eval_env = make_task_env(task)
    first_eval_seed = eval_seed(cfg.seed)

    follow: TrainingHooks = hooks or _NoHooks()

    def between_episodes() -> None:
        follow.on_step(model.num_timesteps)  # may raise (shutdown); a stop waits for the end

    def evaluate_now(episodes: int) -> dict[str, float]:
        return evaluate(
            policy,
            cfg,
            episodes=episodes,
            seed=first_eval_seed,
            env=eval_env,
            before_episode=between_episodes,
        )

    callback = _HooksCallback(follow, lambda: evaluate_now(cfg.curve_episodes), cfg.eval_interval)
    try:
        # process_time: the CPU time of the whole process (all threads, e.g. the worker's
        # heartbeat thread too), so a loaded machine's lost wall time shows apart from overhead.
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            model.learn(total_timesteps=cfg.train_steps, callback=callback, progress_bar=False)
        except ValueError as e:
            # torch.distributions validates its arguments: a NaN mean or a zero/inf scale of the
            # action distribution (the network's weights blew up) arrives as this ValueError.
            if "found invalid values" not in str(e):
                raise
            first_line = str(e).splitlines()[0] if str(e) else repr(e)
            raise Diverged(f"the policy's action distribution became invalid: {first_line}") from e
        train_time_s = time.perf_counter() - t0 - callback.eval_time_s
        train_cpu_time_s = time.process_time() - c0 - callback.eval_cpu_s
        check_parameters_finite(model)
        meta["num_timesteps"] = int(model.num_timesteps)
        t0 = time.perf_counter()
        final = evaluate_now(cfg.eval_episodes)
        eval_time_s = time.perf_counter() - t0
    finally:
        eval_env.close()
        venv.close()
    artifact = pack_artifact(policy)
    metrics = trial_metrics(
        final,
        train_steps=model.num_timesteps,
        train_time_s=train_time_s,
        train_cpu_time_s=train_cpu_time_s,
        eval_time_s=eval_time_s + callback.eval_time_s,
        wall_time_s=time.perf_counter() - t_start,
    )
    return TrainResult(
        metrics=metrics,
        artifact=artifact,
        curve=callback.curve,
        stopped_early=callback.stopped,
        hyperparameters=hp,
        weights=weights,
    )
