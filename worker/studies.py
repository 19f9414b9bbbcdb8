"""Study definitions in the wire format, the study config a trial runs under, and trial seeds.

Dependency-free (no numpy, torch, gymnasium or SB3), like tasks.py: the CLI builds and checks
studies with it on machines that have only the client installed.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from .tasks import (
    InvalidConfig,
    check_algorithm,
    get_task,
    hand_tuned_hyperparameters,
    hyperparameter_space,
    reward_space,
    standard_weights,
)

SEARCHES: tuple[str, ...] = ("reward", "hyperparameters", "none")
OBJECTIVES: tuple[str, ...] = ("task", "standard")
EXECUTOR = "autorl-worker"
CONFIG_KEYS = frozenset(
    {
        "task",
        "algorithm",
        "search",
        "objective",
        "train_steps",
        "eval_episodes",
        "eval_interval",
        "curve_episodes",
        "seed",
        "hyperparameters",
        # A tag `autorl run` puts on its studies ({"name", "arm"}) so reports find the arms;
        # training ignores it.
        "experiment",
    }
)

# Training-env seeds live in [0, 2**30) and evaluation seeds in [2**30, 2**31), so a policy is
# never scored on an episode it was trained on. The margin below each top leaves room for the
# per-env offsets (SB3 seeds env i with seed + i) and the per-episode offsets.
_SEED_SPAN = 2**30
_SEED_MARGIN = 2**20


def _hash_int(*parts: object) -> int:
    digest = hashlib.blake2b(":".join(map(str, parts)).encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big")


def trial_seed(study_seed: int, trial_number: int) -> int:
    """The training seed of a study's trial: deterministic, different for every trial number."""
    return _hash_int("train", study_seed, trial_number) % (_SEED_SPAN - _SEED_MARGIN)


def eval_seed(study_seed: int) -> int:
    """The first evaluation-episode seed of a study (episode k uses eval_seed + k).

    The same for every trial of a study, so all policies are scored on the same start states
    (common random numbers make the comparison between trials less noisy).
    """
    return _SEED_SPAN + _hash_int("eval", study_seed) % (_SEED_SPAN - _SEED_MARGIN)


# --- the study config ------------------------------------------------------------------------

# Fixed hyperparameter overrides a config may carry, per algorithm: name -> accepted kinds.
_NUM = "number"
_INT = "int"
_OVERRIDES: dict[str, dict[str, tuple[str, ...]]] = {
    "sac": {
        "learning_rate": (_NUM,),
        "gamma": (_NUM,),
        "tau": (_NUM,),
        "batch_size": (_INT,),
        "buffer_size": (_INT,),
        "learning_starts": (_INT,),
        "train_freq": (_INT,),
        "gradient_steps": (_INT,),
        "ent_coef": (_NUM, "auto"),
        "net_arch": ("int_list",),
    },
    "ppo": {
        "learning_rate": (_NUM,),
        "gamma": (_NUM,),
        "ent_coef": (_NUM,),
        "clip_range": (_NUM,),
        "target_kl": (_NUM, "none"),
        "gae_lambda": (_NUM,),
        "n_epochs": (_INT,),
        "n_envs": (_INT,),
        "n_steps": (_INT,),
        "batch_size": (_INT,),
        "normalize": ("bool",),
        "vf_coef": (_NUM,),
        "max_grad_norm": (_NUM,),
        "net_arch": ("int_list",),
    },
}

# Ranges outside which SB3 fails or the value makes no sense; narrower boxes are the search's job.
# (lo, hi, lo_open, hi_open)
_RANGES: dict[str, tuple[float, float, bool, bool]] = {
    "learning_rate": (0.0, math.inf, True, True),
    "gamma": (0.0, 1.0, True, False),
    "tau": (0.0, 1.0, True, False),
    "ent_coef": (0.0, math.inf, False, True),
    "clip_range": (0.0, math.inf, True, True),
    "target_kl": (0.0, math.inf, True, True),
    "gae_lambda": (0.0, 1.0, False, False),
    "vf_coef": (0.0, math.inf, False, True),
    "max_grad_norm": (0.0, math.inf, True, True),
    "batch_size": (1, math.inf, False, True),
    "buffer_size": (1, math.inf, False, True),
    "learning_starts": (0, math.inf, False, True),
    "train_freq": (1, math.inf, False, True),
    "gradient_steps": (1, math.inf, False, True),
    "n_epochs": (1, math.inf, False, True),
    "n_envs": (1, 256, False, False),
    "n_steps": (2, math.inf, False, True),
}


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_value(name: str, value: Any, kinds: tuple[str, ...]) -> Any:
    if (value == "auto" and "auto" in kinds) or (value is None and "none" in kinds):
        return value
    if "bool" in kinds:
        if isinstance(value, bool):
            return value
    elif "int_list" in kinds:
        if isinstance(value, list) and value and all(_is_int(x) and x > 0 for x in value):
            return list(value)
    elif _INT in kinds:
        if _is_number(value) and float(value).is_integer():
            return _check_range(name, int(value))
    elif _is_number(value):
        return _check_range(name, float(value))
    raise InvalidConfig(f"hyperparameter {name}={value!r} must be one of: {', '.join(kinds)}")


def _check_range(name: str, value: float) -> Any:
    if name in _RANGES:
        lo, hi, lo_open, hi_open = _RANGES[name]
        if value < lo or value > hi or (lo_open and value == lo) or (hi_open and value == hi):
            raise InvalidConfig(
                f"hyperparameter {name}={value!r} is outside "
                f"{'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
            )
    return value


def check_hyperparameters(algorithm: str, values: Mapping[str, Any]) -> dict[str, Any]:
    """Type- and range-check hyperparameter overrides for `algorithm`; return them normalized."""
    allowed = _OVERRIDES[check_algorithm(algorithm)]
    if not isinstance(values, Mapping):
        raise InvalidConfig(f"hyperparameters must be an object, got {values!r}")
    unknown = sorted(set(values) - set(allowed))
    if unknown:
        raise InvalidConfig(
            f"unknown {algorithm} hyperparameters {unknown}; known: {sorted(allowed)}"
        )
    return {k: _check_value(k, v, allowed[k]) for k, v in values.items()}


def _positive_int(config: Mapping[str, Any], key: str, default: Any = ...) -> int:
    if key not in config:
        if default is ...:
            raise InvalidConfig(f"config needs {key!r}")
        return default
    v = config[key]
    if not _is_int(v) or v < 1:
        raise InvalidConfig(f"config {key}={v!r} must be a positive integer")
    return v


def _choice(config: Mapping[str, Any], key: str, choices: tuple[str, ...], default: str) -> str:
    v = config.get(key, default)
    if v not in choices:
        raise InvalidConfig(f"config {key}={v!r} must be one of {list(choices)}")
    return v


@dataclass(frozen=True)
class StudyConfig:
    """A validated study config (the `config` object of the wire-format study)."""

    task: str
    algorithm: str
    search: str
    objective: str
    train_steps: int
    eval_episodes: int
    eval_interval: int | None  # None: no learning-curve evaluations
    curve_episodes: int
    seed: int
    hyperparameters: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "algorithm": self.algorithm,
            "search": self.search,
            "objective": self.objective,
            "train_steps": self.train_steps,
            "eval_episodes": self.eval_episodes,
            "eval_interval": self.eval_interval,
            "curve_episodes": self.curve_episodes,
            "seed": self.seed,
            "hyperparameters": dict(self.hyperparameters),
        }


def validate_config(config: Mapping[str, Any]) -> StudyConfig:
    """Check a study config; raise InvalidConfig naming the first problem."""
    if not isinstance(config, Mapping):
        raise InvalidConfig(f"config must be an object, got {type(config).__name__}")
    unknown = sorted(set(config) - CONFIG_KEYS)
    if unknown:
        raise InvalidConfig(f"unknown config keys {unknown}; known: {sorted(CONFIG_KEYS)}")
    if "task" not in config:
        raise InvalidConfig("config needs 'task'")
    task = get_task(config["task"]).env_id
    algorithm = check_algorithm(config.get("algorithm", "sac"))
    search = _choice(config, "search", SEARCHES, "reward")
    objective = _choice(config, "objective", OBJECTIVES, "task")
    train_steps = _positive_int(config, "train_steps")
    eval_episodes = _positive_int(config, "eval_episodes", 10)
    interval = config.get("eval_interval")
    if interval is not None and (not _is_int(interval) or interval < 0):
        raise InvalidConfig(f"config eval_interval={interval!r} must be a non-negative integer")
    curve_episodes = _positive_int(config, "curve_episodes", min(eval_episodes, 5))
    seed = config.get("seed", 0)
    if not _is_int(seed) or seed < 0:
        raise InvalidConfig(f"config seed={seed!r} must be a non-negative integer")
    hps = check_hyperparameters(algorithm, config.get("hyperparameters") or {})
    return StudyConfig(
        task=task,
        algorithm=algorithm,
        search=search,
        objective=objective,
        train_steps=train_steps,
        eval_episodes=eval_episodes,
        eval_interval=interval or None,
        curve_episodes=curve_episodes,
        seed=seed,
        hyperparameters=hps,
    )


def check_parameters(config: StudyConfig, parameters: Mapping[str, Any]) -> dict[str, Any]:
    """Check a trial's parameters against its study's search; return them normalized.

    search=reward: exactly the task's component multipliers, finite numbers (any sign or size:
    the box is the server's business; a weight that overflows surfaces as Diverged).
    search=hyperparameters: hyperparameters the algorithm knows (any subset).
    search=none: nothing.
    """
    if not isinstance(parameters, Mapping):
        raise InvalidConfig(f"parameters must be an object, got {parameters!r}")
    if config.search == "none":
        if parameters:
            raise InvalidConfig(f"search=none takes no parameters, got {sorted(parameters)}")
        return {}
    if config.search == "hyperparameters":
        return check_hyperparameters(config.algorithm, parameters)
    names = get_task(config.task).component_names
    if sorted(parameters) != sorted(names):
        raise InvalidConfig(
            f"reward parameters for {config.task} must be exactly {names}, got {sorted(parameters)}"
        )
    bad = {k: v for k, v in parameters.items() if not _is_number(v)}
    if bad:
        raise InvalidConfig(f"reward multipliers must be finite numbers, got {bad}")
    return {k: float(parameters[k]) for k in names}


# --- study definitions -----------------------------------------------------------------------

EARLY_STOPPING: tuple[str, ...] = ("none", "median", "asha")


def early_stopping_spec(
    rule: str, train_steps: int, eval_interval: int | None
) -> dict[str, Any] | None:
    """The wire `early_stopping` of a rule named on the command line, sized to the budget.

    median: judged from a quarter of the budget on (early RL curves are mostly noise), once 3
    other trials have got as far. asha: eta 3, rungs at 1/9 and 1/3 of the budget (then the end),
    3 others at a rung before anyone is stopped there. Both judge the curve's `fitness`.
    """
    if rule not in EARLY_STOPPING:
        raise InvalidConfig(f"early_stopping={rule!r} must be one of {list(EARLY_STOPPING)}")
    if rule == "none":
        return None
    if not eval_interval:
        raise InvalidConfig(
            f"early_stopping={rule!r} judges learning curves: give an eval_interval > 0"
        )
    if rule == "median":
        return {"rule": "median", "grace_steps": train_steps // 4, "min_trials": 3}
    return {"rule": "asha", "min_step": max(train_steps // 9, 1), "eta": 3, "min_trials": 3}


def build_study_spec(
    *,
    task: str,
    algorithm: str,
    search: str,
    objective: str,
    train_steps: int,
    eval_episodes: int,
    trials: int,
    parallel: int,
    seed: int = 0,
    eval_interval: int | None = None,
    name: str | None = None,
    box: str = "default",
    hyperparameters: Mapping[str, Any] | None = None,
    early_stopping: str = "none",
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The wire-format study definition and its seed trials (TrialCreate bodies).

    search=reward: a GP-bandit search over the task's reward multipliers; the seed trial is the
    standard reward (all 1), so the hand-tuned reward is always in the population.
    search=hyperparameters: a GP-bandit search over learning hyperparameters with the standard
    reward; the seed trial is the hand-tuned hyperparameters.
    search=none (the HT baseline): `trials` trials of the hand-tuned reward and hyperparameters,
    with no parameters at all ("random" over an empty space); they differ only in their training
    seed, trial_seed(seed, trial number), which the worker derives from the trial number.

    `eval_interval` None picks a tenth of `train_steps` (ten learning-curve points).
    `early_stopping` names a rule (early_stopping_spec); "none" leaves the key out.
    """
    if not _is_int(trials) or trials < 1:
        raise InvalidConfig(f"trials={trials!r} must be a positive integer")
    if not _is_int(parallel) or parallel < 1:
        raise InvalidConfig(f"parallel={parallel!r} must be a positive integer")
    if eval_interval is None and _is_int(train_steps):
        eval_interval = max(train_steps // 10, 1)
    config = validate_config(
        {
            "task": task,
            "algorithm": algorithm,
            "search": search,
            "objective": objective,
            "train_steps": train_steps,
            "eval_episodes": eval_episodes,
            "eval_interval": eval_interval,
            "seed": seed,
            "hyperparameters": dict(hyperparameters or {}),
        }
    )
    if search == "reward":
        parameters = reward_space(task, box)
        seeds = [standard_weights(task)]
    elif search == "hyperparameters":
        parameters = hyperparameter_space(algorithm)
        fixed = sorted(set(config.hyperparameters) & {p["name"] for p in parameters})
        if fixed:
            raise InvalidConfig(f"hyperparameters {fixed} are searched; they cannot be fixed too")
        seeds = [hand_tuned_hyperparameters(algorithm)]
    else:
        parameters, seeds = [], []
    spec = {
        "name": name or f"{task}-{algorithm}-{search}-{objective}-s{seed}".lower(),
        "goal": "maximize",
        "metric": "fitness",
        "algorithm": "gp_bandit" if parameters else "random",
        "parameters": parameters,
        "max_trials": trials,
        "parallel_trials": min(parallel, trials),
        "seed": seed,
        "executor": EXECUTOR,
        "config": config.to_dict(),
    }
    stopping = early_stopping_spec(early_stopping, config.train_steps, config.eval_interval)
    if stopping is not None:
        spec["early_stopping"] = stopping
    return spec, [{"parameters": p} for p in seeds]
