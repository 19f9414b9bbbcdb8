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
from stable_baselines3.common.utils import FloatSchedule
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper, VecNormalize

from autorl.rl import algorithms
from autorl.rl.algorithms import Recipe, get_algorithm, recipe
from autorl.rl.objectives import measure_for
from autorl.rl.rewards import ReweightedReward, check_action_space, make_env, make_task_env
from autorl.rl.spec import (
    StudyConfig,
    check_parameters,
    parameter_hyperparameters,
    reward_weights,
    validate_config,
)
from autorl.rl.studies import eval_seed, exploit_seed
from autorl.rl.tasks import Diverged, InvalidConfig, Task, standard_weights

from .algorithms import construct
from .artifact import ArtifactError
from .checkpoints import Resumed, pack_checkpoint, read_checkpoint, reseed, resume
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
    resumed: Resumed | None = None  # the checkpoint the run went on from, if it did
    # Why the checkpoint given to resume from could not be used (the run started over), if so.
    resume_error: str | None = None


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
        checkpoint: Callable[[], None] | None = None,
        checkpoint_every: int | None = None,
        report: Callable[[int], object] | None = None,
    ) -> None:
        super().__init__(verbose=0)
        # A population member: each learning-curve point waits for the server's decision.
        self._report = report
        self._step_hook = hooks.on_step
        self._hooks = hooks
        self._evaluate_now = evaluate_now
        self._interval = eval_interval
        self._next_eval: float = eval_interval if eval_interval else math.inf
        # Checkpoints (off unless both are given): at the first rollout start at or past each
        # multiple of `checkpoint_every`, after that rollout start's learning-curve point.
        self._checkpoint = checkpoint if checkpoint_every else None
        self._every = checkpoint_every or 0
        self.next_checkpoint = float(self._every) if self._checkpoint else math.inf
        self.curve: list[tuple[int, dict[str, float]]] = []
        self.eval_time_s = 0.0
        self.eval_cpu_s = 0.0
        self.stopped = False

    @property
    def next_eval(self) -> float:
        return self._next_eval

    def resume_at(self, next_eval: float, next_checkpoint: float) -> None:
        """Go on with the schedules of the run a checkpoint was taken from."""
        if self._interval:
            self._next_eval = next_eval
        if self._checkpoint is not None:
            self.next_checkpoint = next_checkpoint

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
        if self._report is not None:
            self._report(n)

    def _on_rollout_start(self) -> None:
        check_losses(self.model)
        if self.num_timesteps >= self._next_eval:
            self._evaluate(self.num_timesteps)
        if self._checkpoint is not None and self.num_timesteps >= self.next_checkpoint:
            while self.next_checkpoint <= self.num_timesteps:
                self.next_checkpoint += self._every
            self._checkpoint()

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
    overrides = {**cfg.hyperparameters, **parameter_hyperparameters(cfg, parameters)}
    return algorithms.effective_hyperparameters(
        cfg.algorithm, cfg.preset, overrides, cfg.train_steps
    )


@dataclass(frozen=True)
class Exploit:
    """A population study's exploit, for the member to follow: load `checkpoint` (another
    member's, now this one's), go on at its own `step` with `parameters` (θ' and the explored
    hyperparameters)."""

    step: int
    parameters: Mapping[str, Any]
    checkpoint: bytes


# What a population member asks at each learning-curve point (step, diverged): an Exploit to
# follow, or None to go on. It may wait for the server.
Report = Callable[[int, bool], Exploit | None]
# Divergences a member may be rescued from by exploit in one run, before it is infeasible.
_RESCUES = 10


def set_parameters(
    model: BaseAlgorithm, venv: VecEnv, weights: Mapping[str, float] | None, hp: Mapping[str, Any]
) -> None:
    """Switch a running model to new reward weights and (mutable) hyperparameters."""
    from .envstate import dummy_vec_env

    dummy = dummy_vec_env(venv)
    if weights is not None and dummy is not None:
        for env in dummy.envs:
            layer: Any = env
            while not isinstance(layer, ReweightedReward) and isinstance(layer, gym.Wrapper):
                layer = layer.env
            if isinstance(layer, ReweightedReward):
                layer.set_weights(weights)
    for name, value in hp.items():
        MUTABLE[name](model, value)


def _set_learning_rate(model: BaseAlgorithm, value: Any) -> None:
    # SB3 sets every optimizer's rate from lr_schedule at each update (_update_learning_rate).
    model.learning_rate = float(value)
    model.lr_schedule = FloatSchedule(float(value))


# How each of rl.spec.MUTABLE_HYPERPARAMETERS is set on a running model.
MUTABLE: dict[str, Callable[[BaseAlgorithm, Any], None]] = {"learning_rate": _set_learning_rate}


@dataclass
class _Run:
    """One run's envs and model, as the trial's settings build them."""

    venv: VecEnv
    normalizer: VecNormalize | None
    model: BaseAlgorithm


def _build(
    how: Recipe,
    task: Task,
    weights: Mapping[str, float],
    *,
    seed: int,
    device: str,
    log_outputs: Sequence[KVWriter],
) -> _Run:
    venv = _make_vec_env(task, weights, how.n_envs)
    normalizer: VecNormalize | None = None
    if how.normalize:
        normalizer = VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=how.gamma)
        venv = normalizer
    model = construct(how, venv, seed=seed, device=device)
    # Always a logger of our own: without one, SB3's learn() makes an (empty) SB3-<time> folder
    # in the temp dir every time, thousands of them on a worker's /tmp over a study. No folder:
    # the outputs are the trackers' (none at verbose 0, as SB3's default logger has then).
    model.set_logger(Logger(folder=None, output_formats=list(log_outputs)))
    return _Run(venv, normalizer, model)


def _learn(model: BaseAlgorithm, callback: BaseCallback, budget: int, *, going_on: bool) -> None:
    """SB3's learn up to `budget` steps: from the start, or (`going_on`) from where the model's
    counters and envs are (a resumed or rescued run)."""
    try:
        if not going_on:
            model.learn(total_timesteps=budget, callback=callback, progress_bar=False)
        else:  # the rest of the budget, SB3's counters and envs going on where they were
            model.learn(
                total_timesteps=max(budget - model.num_timesteps, 0),
                callback=callback,
                progress_bar=False,
                reset_num_timesteps=False,
            )
    except ValueError as e:
        # torch.distributions validates its arguments: a NaN mean or a zero/inf scale of the
        # action distribution (the network's weights blew up) arrives as this ValueError.
        if "found invalid values" not in str(e):
            raise
        first_line = str(e).splitlines()[0] if str(e) else repr(e)
        raise Diverged(f"the policy's action distribution became invalid: {first_line}") from e


def _next_multiple(step: int, every: int | None) -> float | None:
    return None if not every else (step // every + 1) * every


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _or_inf(x: Any) -> float:
    return math.inf if x is None else float(x)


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
    weights = reward_weights(cfg, params) if cfg.search == "reward" else standard_weights(cfg.task)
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
    resume_from: bytes | None = None,
    on_checkpoint: Callable[[int, bytes], None] | None = None,
    on_resume: Callable[[int | None, str | None, bool], None] | None = None,
    checkpoint_meta: Mapping[str, Any] | None = None,
    resume_at: int | None = None,
    on_report: Report | None = None,
) -> TrainResult:
    """Train one trial and evaluate it.

    `parameters` are the trial's: reward multipliers (search=reward), hyperparameters
    (search=hyperparameters) or nothing (search=none). `seed` is the trial seed
    (studies.trial_seed). `torch_threads` None leaves torch's thread count alone; the default 1
    keeps N workers on N cores from fighting. Raises InvalidConfig before training starts, and
    Diverged when training or evaluation meets NaN/inf. `log_outputs` are SB3 logger outputs
    the run's logger writes to (a tracker's TensorBoard files); SB3's logger records and dumps
    the same with or without them, so they change nothing in training.

    Checkpoints (worker/checkpoints.py), when the config asks for them (`checkpoint_every`) and
    `on_checkpoint` is given: it is called on the training thread with each checkpoint's step
    and bytes (it must only hand them on); `checkpoint_meta` names what they belong to (study,
    trial, attempt). `resume_from`: a checkpoint of this trial to go on from; one that cannot
    be used is said in `TrainResult.resume_error` (and to `on_resume`, called once before any
    training with the step resumed from, the error, and whether the resume is exact) and the
    run starts over, exactly as a fresh one. Without checkpoints and resume, the run is the one
    it always was (bit for bit).

    A population member (PBT, PB2): `on_report` is asked at each learning-curve point, and when
    a rollout meets NaN/inf; an Exploit it answers is followed in place (the checkpoint loaded,
    the step kept, the random generators reseeded, the parameters switched), and a divergence
    it rescues goes on from there. `resume_at`: `resume_from` is another member's checkpoint an
    exploit copied into this trial at that step (a worker died before following it): go on as
    the exploit would have.
    """
    t_start = time.perf_counter()
    cfg = validate_config(config)
    params = check_parameters(cfg, parameters)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InvalidConfig(f"seed={seed!r} must be a non-negative integer")
    task = cfg.resolved_task
    measure_for(task.objective)  # a function objective imports now, not after training
    hp = effective_hyperparameters(cfg, params)
    weights = reward_weights(cfg, params) if cfg.search == "reward" else standard_weights(task)
    device = resolve_device(device, cfg.algorithm)
    if torch_threads is not None:
        torch.set_num_threads(torch_threads)

    how = recipe(cfg.algorithm, hp, cfg.train_steps)

    def build() -> _Run:
        return _build(how, task, weights, seed=seed, device=device, log_outputs=log_outputs)

    run = build()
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
    resumed: Resumed | None = None
    resume_error: str | None = None
    if resume_from is not None:
        try:
            ckpt = read_checkpoint(
                resume_from,
                algorithm=cfg.algorithm,
                task=task.env_id,
                hyperparameters=hp,
                mutable=cfg.population_hyperparameters,
            )
            resumed = resume(
                run.model,
                run.venv,
                run.normalizer,
                ckpt,
                algorithm=cfg.algorithm,
                hyperparameters=hp,
                at_step=resume_at,
            )
            if resume_at is not None:  # another member's state: as the exploit would go on
                reseed(run.model, run.venv, exploit_seed(seed, resume_at))
        except ArtifactError as exc:
            resume_error = str(exc)
            run.venv.close()
            run = build()  # a fresh start, seeded as any: what is half restored is thrown away
        if on_resume is not None:  # (step, error, exact), before any training
            step = resumed.step if resumed is not None else None
            on_resume(step, resume_error, resumed.exact if resumed is not None else False)
    model, venv, normalizer = run.model, run.venv, run.normalizer
    prior: dict[str, Any] = resumed.run if resumed is not None and resume_at is None else {}
    if resumed is not None and resume_at is not None:  # the member's own schedules from its step
        prior = {
            "next_eval": _next_multiple(resume_at, cfg.eval_interval),
            "next_checkpoint": _next_multiple(resume_at, cfg.checkpoint_every),
        }
    # What a population's exploit changes mid-training.
    current: dict[str, Any] = {"parameters": params, "hyperparameters": hp, "weights": weights}
    exploits: list[int] = []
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

    def so_far() -> dict[str, Any]:
        """The run's schedules and costs up to now, carried by a checkpoint to its resume."""
        return {
            "next_eval": _finite_or_none(callback.next_eval),
            "next_checkpoint": _finite_or_none(callback.next_checkpoint),
            "train_time_s": prior.get("train_time_s", 0.0)
            + time.perf_counter()
            - t0
            - callback.eval_time_s,
            "train_cpu_time_s": prior.get("train_cpu_time_s", 0.0)
            + time.process_time()
            - c0
            - callback.eval_cpu_s,
            "eval_time_s": prior.get("eval_time_s", 0.0) + callback.eval_time_s,
            "wall_time_s": prior.get("wall_time_s", 0.0) + time.perf_counter() - t_start,
        }

    def take_checkpoint() -> None:
        assert on_checkpoint is not None
        blob = pack_checkpoint(
            model,
            venv,
            normalizer,
            # Ids 0: a run of train() alone, in no study.
            {
                **meta,
                "study_id": 0,
                "trial_id": 0,
                "attempt": 0,
                **(checkpoint_meta or {}),
                "parameters": current["parameters"],
            },
            replay_buffer=cfg.checkpoint_replay_buffer,
            run=so_far(),
        )
        on_checkpoint(int(model.num_timesteps), blob)

    def follow_exploit(e: Exploit) -> None:
        """Go on as another member, at this member's step, with the explored parameters."""
        new = check_parameters(cfg, e.parameters)
        new_hp = effective_hyperparameters(cfg, new)
        ckpt = read_checkpoint(
            e.checkpoint,
            algorithm=cfg.algorithm,
            task=task.env_id,
            hyperparameters=new_hp,
            mutable=cfg.population_hyperparameters,
        )
        resume(
            model,
            venv,
            normalizer,
            ckpt,
            algorithm=cfg.algorithm,
            hyperparameters=new_hp,
            at_step=e.step,
        )
        reseed(model, venv, exploit_seed(seed, e.step))
        weights = reward_weights(cfg, new) if cfg.search == "reward" else None
        set_parameters(model, venv, weights, {k: new_hp[k] for k in cfg.population_hyperparameters})
        current.update(parameters=new, hyperparameters=new_hp)
        meta["hyperparameters"] = new_hp
        if weights is not None:
            current["weights"] = meta["weights"] = weights
        exploits.append(e.step)

    def report(step: int, diverged: bool = False) -> bool:
        """Ask the population what to do at `step`; True when it was an exploit (followed)."""
        assert on_report is not None
        e = on_report(step, diverged)
        if e is None:
            return False
        follow_exploit(e)
        return True

    callback = _HooksCallback(
        follow,
        lambda: evaluate_now(cfg.curve_episodes),
        cfg.eval_interval,
        checkpoint=take_checkpoint if on_checkpoint is not None else None,
        checkpoint_every=cfg.checkpoint_every,
        report=report if on_report is not None else None,
    )
    if resumed is not None:
        callback.resume_at(_or_inf(prior.get("next_eval")), _or_inf(prior.get("next_checkpoint")))
    try:
        # process_time: the CPU time of the whole process (all threads, e.g. the worker's
        # heartbeat thread too), so a loaded machine's lost wall time shows apart from overhead.
        t0, c0 = time.perf_counter(), time.process_time()
        again = resumed is not None
        for rescue in range(_RESCUES + 1):
            try:
                _learn(model, callback, cfg.train_steps, going_on=again)
                break
            except Diverged:
                # A population member is replaced by exploit; anything else ends infeasible.
                if on_report is None or rescue == _RESCUES:
                    raise
                if not report(int(model.num_timesteps), diverged=True):
                    raise
                again = True
        train_time_s = prior.get("train_time_s", 0.0) + (
            time.perf_counter() - t0 - callback.eval_time_s
        )
        train_cpu_time_s = prior.get("train_cpu_time_s", 0.0) + (
            time.process_time() - c0 - callback.eval_cpu_s
        )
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
        eval_time_s=prior.get("eval_time_s", 0.0) + eval_time_s + callback.eval_time_s,
        wall_time_s=prior.get("wall_time_s", 0.0) + time.perf_counter() - t_start,
    )
    if on_report is not None:
        metrics["exploits"] = float(len(exploits))  # followed by this attempt
    if resumed is not None:
        # The steps the policy trained for are train_steps; this attempt trained the rest.
        metrics["resumed_from_step"] = float(resumed.step)
        metrics["resumed_exact"] = 1.0 if resumed.exact else 0.0
    return TrainResult(
        metrics=metrics,
        artifact=artifact,
        curve=callback.curve,
        stopped_early=callback.stopped,
        hyperparameters=current["hyperparameters"],
        weights=current["weights"],
        resumed=resumed,
        resume_error=resume_error,
    )
