"""Study definitions in the wire format and trial seeds; the config model is spec.py's.

Dependency-free (no numpy, torch, gymnasium or SB3), like tasks.py: the CLI builds and checks
studies with it on machines that have only the client installed.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from typing import Any

from .algorithms import (
    defaults,
    get_algorithm,
    hand_tuned_hyperparameters,
    hyperparameter_space,
)
from .envs import EnvSpec, requirements
from .spec import (
    StudyConfig,
    check_hyperparameters,
    check_parameters,
    validate_config,
)
from .tasks import InvalidConfig, reward_space, standard_weights

# Re-exported: callers import the config model from here too.
__all__ = [
    "CONFIG_KEYS",
    "EXECUTOR",
    "StudyConfig",
    "build_study_spec",
    "check_hyperparameters",
    "check_parameters",
    "eval_seed",
    "exploit_seed",
    "trial_seed",
    "validate_config",
]

SEARCHES: tuple[str, ...] = ("reward", "hyperparameters", "none")
OBJECTIVES: tuple[str, ...] = ("task", "standard")
EXECUTOR = "autorl-worker"
CONFIG_KEYS = frozenset(StudyConfig.model_fields)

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


def exploit_seed(trial_seed: int, step: int) -> int:
    """The training seed a population member goes on with after an exploit at `step`: its
    donor's random generators are replaced, so the copy draws its own actions and episodes."""
    return _hash_int("exploit", trial_seed, step) % (_SEED_SPAN - _SEED_MARGIN)


def eval_seed(study_seed: int) -> int:
    """The first evaluation-episode seed of a study (episode k uses eval_seed + k).

    The same for every trial of a study, so all policies are scored on the same start states
    (common random numbers make the comparison between trials less noisy).
    """
    return _SEED_SPAN + _hash_int("eval", study_seed) % (_SEED_SPAN - _SEED_MARGIN)


# --- study definitions -----------------------------------------------------------------------

EARLY_STOPPING: tuple[str, ...] = ("none", "median", "median_best", "asha")


POPULATIONS: tuple[str, ...] = ("none", "pbt", "pb2")


def _check_population(
    population: str, search: str, early_stopping: str, hyperparameters: Sequence[str]
) -> bool:
    """Whether the study is a population one; InvalidConfig for one that cannot be."""
    if population not in POPULATIONS:
        raise InvalidConfig(f"population={population!r} must be one of {list(POPULATIONS)}")
    if population == "none":
        if hyperparameters:
            raise InvalidConfig("population hyperparameters need population pbt or pb2")
        return False
    if search != "reward":
        raise InvalidConfig(
            f"population {population!r} evolves reward weights: it needs search=reward"
        )
    if early_stopping != "none":
        raise InvalidConfig(
            "a population study replaces its bad members by exploit: no early stopping"
        )
    return True


def early_stopping_spec(
    rule: str, train_steps: int, eval_interval: int | None
) -> dict[str, Any] | None:
    """The wire `early_stopping` of a rule named on the command line, sized to the budget.

    median (Vizier's rule: against the running averages of completed trials) and median_best
    (against the best so far of every trial, running ones too; stops more): judged from a
    quarter of the budget on (early RL curves are mostly noise), once 3 others count. asha:
    eta 3, rungs at 1/9 and 1/3 of the budget (then the end), 3 others at a rung before anyone
    is stopped there. All judge the curve's `fitness`.
    """
    if rule not in EARLY_STOPPING:
        raise InvalidConfig(f"early_stopping={rule!r} must be one of {list(EARLY_STOPPING)}")
    if rule == "none":
        return None
    if not eval_interval:
        raise InvalidConfig(
            f"early_stopping={rule!r} judges learning curves: give an eval_interval > 0"
        )
    if eval_interval > train_steps:
        raise InvalidConfig(
            f"early_stopping={rule!r} judges learning curves, and eval_interval={eval_interval} "
            f"> train_steps={train_steps} draws none: give an eval_interval <= train_steps "
            "(left out: a tenth of it)"
        )
    if rule in ("median", "median_best"):
        return {"rule": rule, "grace_steps": train_steps // 4, "min_trials": 3}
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
    preset: str = "default",
    quasi_random_start: bool = False,
    checkpoint_every: int | None = None,
    checkpoint_replay_buffer: bool = False,
    population: str = "none",
    population_interval: int | None = None,
    population_hyperparameters: Sequence[str] = (),
    env: EnvSpec | Mapping[str, Any] | None = None,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The wire-format study definition and its seed trials (TrialCreate bodies).

    search=reward: a GP-bandit search over the task's reward multipliers; the seed trial is the
    standard reward (all 1), so the hand-tuned reward is always in the population.
    search=hyperparameters: a GP-bandit search over learning hyperparameters with the standard
    reward; the seed trial is the hand-tuned hyperparameters.
    search=none (the HT baseline): `trials` trials of the hand-tuned reward and hyperparameters,
    with no parameters at all ("random" over an empty space); they differ only in their training
    seed, trial_seed(seed, trial number), which the worker derives from the trial number.

    `quasi_random_start` (the paper's protocol): no seed trial, so the first `parallel` (n_mc)
    trials are the designer's quasi-random points alone.

    `eval_interval` None picks a tenth of `train_steps` (ten learning-curve points).
    `early_stopping` names a rule (early_stopping_spec); "none" leaves the key out.
    `checkpoint_every` (None: off) and `checkpoint_replay_buffer` are the config's checkpoint
    settings (spec.StudyConfig), left out of the config when off.

    `population` "pbt" or "pb2" (search=reward only): a population study, `trials` members
    trained at once (parallel_trials = trials) whose reward weights (and the
    `population_hyperparameters`, searched in the HP baseline's box and seeded with the
    hand-tuned value) evolve during training: every `population_interval` steps (default a
    tenth of the budget; also the learning-curve and checkpoint interval unless given) the
    server decides for each member (server/designers/population.py). No early stopping.

    `env` declares the env `task` names (rl/envs.py: packages, make kwargs, reward components,
    objective); None: `task` is a built-in task. The study then `requires` what a worker must
    have to run it (the packages, a GPU): the server hands its trials only to workers that
    advertise all of it.
    """
    for key, value in (("trials", trials), ("parallel", parallel)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise InvalidConfig(f"{key}={value!r} must be a positive integer")
    members = _check_population(population, search, early_stopping, population_hyperparameters)
    if members and population_interval is None and isinstance(train_steps, int):
        population_interval = max(train_steps // 10, 1)
    if members:
        eval_interval = population_interval if eval_interval is None else eval_interval
        checkpoint_every = population_interval if checkpoint_every is None else checkpoint_every
    if eval_interval is None and isinstance(train_steps, int):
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
            "preset": preset,
            "hyperparameters": dict(hyperparameters or {}),
            "checkpoint_every": checkpoint_every,
            "checkpoint_replay_buffer": checkpoint_replay_buffer,
            "population_hyperparameters": list(population_hyperparameters),
            **({} if env is None else {"env": env}),
        }
    )
    task, algorithm = config.task, config.algorithm
    resolved = config.resolved_task
    if search == "reward":
        parameters = reward_space(resolved, box)
        seeds = [standard_weights(resolved)]
        if not quasi_random_start:
            _check_seed_in_box(parameters)
        if members:
            hand = hand_tuned_hyperparameters(algorithm, config.preset)
            box_of = {p["name"]: p for p in hyperparameter_space(algorithm)}
            parameters = [*parameters, *(box_of[n] for n in population_hyperparameters)]
            seeds = [{**seeds[0], **{n: hand[n] for n in population_hyperparameters}}]
    elif search == "hyperparameters":
        unused = get_algorithm(algorithm).unused(
            defaults(algorithm, config.hyperparameters, config.preset)
        )
        parameters = [p for p in hyperparameter_space(algorithm) if p["name"] not in unused]
        fixed = sorted(set(config.hyperparameters) & {p["name"] for p in parameters})
        if fixed:
            raise InvalidConfig(f"hyperparameters {fixed} are searched; they cannot be fixed too")
        hand = hand_tuned_hyperparameters(algorithm, config.preset)
        seeds = [{p["name"]: hand[p["name"]] for p in parameters}]
    else:
        parameters, seeds = [], []
    if quasi_random_start:
        seeds = []
    kind = population if members else search
    spec: dict[str, Any] = {
        "name": name or f"{task}-{algorithm}-{kind}-{objective}-s{seed}".lower(),
        "goal": "maximize",
        "metric": "fitness",
        "algorithm": "gp_bandit" if parameters else "random",
        "parameters": parameters,
        "max_trials": trials,
        "parallel_trials": trials if members else min(parallel, trials),
        "seed": seed,
        "executor": EXECUTOR,
        "config": config.to_dict(),
    }
    if members:
        spec["population"] = {"rule": population, "interval": population_interval}
    stopping = early_stopping_spec(early_stopping, config.train_steps, config.eval_interval)
    if stopping is not None:
        spec["early_stopping"] = stopping
    requires = requirements(resolved)
    if requires:  # (a built-in task requires nothing: its spec is as it always was)
        spec["requires"] = requires
    return spec, [{"parameters": p} for p in seeds]


def _check_seed_in_box(parameters: list[dict[str, Any]]) -> None:
    """The seed trial is the env's own reward (every multiplier 1): each box must hold it."""
    outside = [p["name"] for p in parameters if not p["min"] <= 1.0 <= p["max"]]
    if outside:
        raise InvalidConfig(
            f"the search boxes of {outside} do not contain 1, the env's own weight (the seed "
            "trial): widen them, or start quasi-randomly (quasi_random_start) without it"
        )
