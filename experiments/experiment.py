"""An experiment: the paper's comparison of HT, HP and AutoRL for one task, algorithm and objective.

Each arm is one study on the server, named `<experiment>-<arm>`:

- ht: the hand-tuned baseline, `search="none"`, `ht_seeds` trials that differ only in their
  training seed (so HT has error bars);
- hp: GP-bandit search over the learning hyperparameters, standard reward, `trials` trials;
- autorl: GP-bandit search over the reward multipliers, hand-tuned hyperparameters, `trials`
  trials.

Every arm has the same per-trial budget (training steps, evaluation episodes) and the same study
seed, so all policies are scored on the same evaluation start states.

The file format (TOML; every key but `name` is optional, defaults are the quick experiment's):

    name = "walker2d-ppo-quick"
    description = "..."
    task = "Walker2d-v5"
    algorithm = "ppo"          # "ppo" | "sac"
    objective = "task"         # the fitness: "task" (distance, height) | "standard" (return)
    seed = 0

    [budget]                   # per trial, the same in every arm
    train_steps = 30000
    eval_episodes = 5          # Monte Carlo rollouts that score each policy (the paper: 50)
    eval_interval = 5000       # a learning-curve point every this many steps (0: none)

    [search]
    trials = 8                 # n_g of the HP and AutoRL arms (each)
    parallel = 2               # n_mc: trials of one arm trained at once
    ht_seeds = 3               # trials of the HT arm
    box = "default"            # the reward box: "default" | "paper"
    early_stopping = "none"    # "none" | "median" | "asha": stop HP/AutoRL trials that lag

    [hyperparameters]          # fixed for every arm (SB3 names); see `fixed_hyperparameters`
    n_envs = 8
"""

from __future__ import annotations

import hashlib
import json
import re
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from autorl.worker.studies import CONFIG_KEYS, build_study_spec
from autorl.worker.tasks import BOXES, InvalidConfig, get_task, hyperparameter_space

__all__ = [
    "ARMS",
    "ARM_LABELS",
    "ARM_SEARCH",
    "QUICK",
    "Experiment",
    "ExperimentError",
    "arm_of_study_name",
    "load_experiment",
]

ARMS: tuple[str, ...] = ("ht", "hp", "autorl")
ARM_SEARCH = {"ht": "none", "hp": "hyperparameters", "autorl": "reward"}
ARM_LABELS = {"ht": "HT", "hp": "HP", "autorl": "AutoRL"}
ARM_DESCRIPTIONS = {
    "ht": "hand-tuned baseline (default hyperparameters, standard reward)",
    "hp": "GP-bandit tuning of the learning hyperparameters (standard reward)",
    "autorl": "GP-bandit tuning of the reward weights (hand-tuned hyperparameters)",
}
_NAME = re.compile(r"^[a-z0-9][a-z0-9._-]{0,150}$")


class ExperimentError(ValueError):
    """An experiment file or definition that cannot be run, or that clashes with a stored one."""


@dataclass(frozen=True)
class Experiment:
    name: str
    task: str = "Walker2d-v5"
    algorithm: str = "ppo"
    objective: str = "task"
    seed: int = 0
    train_steps: int = 30_000
    eval_episodes: int = 5
    eval_interval: int | None = 5_000
    trials: int = 8
    parallel: int = 2
    ht_seeds: int = 3
    box: str = "default"
    # A rule (worker.studies.early_stopping_spec) for the searching arms, HP and AutoRL; HT's
    # seeds always train to the end (they are the baseline's spread, not a search).
    early_stopping: str = "none"
    hyperparameters: dict[str, Any] = field(default_factory=dict)
    description: str = ""

    def __post_init__(self) -> None:
        if not _NAME.match(self.name):
            raise ExperimentError(
                f"experiment name {self.name!r} must be lower-case letters, digits, '.', '_' "
                "or '-' (it names the run folder and the studies)"
            )
        for key in ("train_steps", "eval_episodes", "trials", "parallel", "ht_seeds"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ExperimentError(f"{key} = {value!r} must be a positive integer")
        if self.box not in BOXES:
            raise ExperimentError(f"box = {self.box!r} must be one of {list(BOXES)}")
        try:  # the worker's own checks, on every arm, before anything reaches a server
            for arm in ARMS:
                self.arm_spec(arm)
        except InvalidConfig as exc:
            raise ExperimentError(str(exc)) from exc

    # --- the arms -----------------------------------------------------------------------------

    def study_name(self, arm: str) -> str:
        return f"{self.name}-{arm}"

    def arm_trials(self, arm: str) -> int:
        return self.ht_seeds if arm == "ht" else self.trials

    @property
    def total_trials(self) -> int:
        return sum(self.arm_trials(arm) for arm in ARMS)

    def arm_spec(self, arm: str) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        """The wire-format study of one arm and its seed trials (TrialCreate bodies).

        Fixed hyperparameters go into every arm's config, except those the HP arm searches:
        there they become the starting point (the seed trial), so that HP's first trial is the
        same agent as HT's.
        """
        searched = {p["name"] for p in hyperparameter_space(self.algorithm)}
        fixed = dict(self.hyperparameters)
        start = {}
        if arm == "hp":
            start = {k: fixed.pop(k) for k in sorted(searched & set(fixed))}
        spec, seeds = build_study_spec(
            task=self.task,
            algorithm=self.algorithm,
            search=ARM_SEARCH[arm],
            objective=self.objective,
            train_steps=self.train_steps,
            eval_episodes=self.eval_episodes,
            eval_interval=self.eval_interval,
            trials=self.arm_trials(arm),
            parallel=self.parallel,
            seed=self.seed,
            name=self.study_name(arm),
            box=self.box,
            hyperparameters=fixed,
            early_stopping="none" if arm == "ht" else self.early_stopping,
        )
        if start:
            seeds = [{"parameters": {**body["parameters"], **start}} for body in seeds]
        if "experiment" in CONFIG_KEYS:
            # The worker checks config keys strictly; it passes this one through from the
            # version that lists it. Until then reports find the arms by their study names.
            spec["config"]["experiment"] = {"name": self.name, "arm": arm}
        return spec, seeds

    # --- (de)serialization --------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def definition(self) -> dict[str, Any]:
        """What makes two runs the same experiment: everything but the name, the description
        and the parallelism (which may change between a run and its resume)."""
        out = self.to_dict()
        for key in ("name", "description", "parallel"):
            out.pop(key)
        if out["early_stopping"] == "none":  # runs from before the option stay the same
            out.pop("early_stopping")
        return out

    def digest(self) -> str:
        text = json.dumps(self.definition(), sort_keys=True, default=str)
        return hashlib.blake2b(text.encode(), digest_size=3).hexdigest()

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Experiment:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ExperimentError(f"unknown experiment keys {unknown}")
        return cls(**data)

    def with_overrides(self, **overrides: Any) -> Experiment:
        """A copy with the given fields changed (None values are ignored)."""
        given = {k: v for k, v in overrides.items() if v is not None}
        return replace(self, **given) if given else self

    def check_same(self, other: Experiment) -> None:
        """Raise ExperimentError when `other` (a stored run) is a different experiment."""
        mine, theirs = self.definition(), other.definition()
        changed = sorted(k for k in mine if mine[k] != theirs.get(k))
        if changed:
            diff = ", ".join(f"{k}: {theirs.get(k)!r} -> {mine[k]!r}" for k in changed)
            raise ExperimentError(
                f"experiment {self.name!r} was started with other settings ({diff}); "
                "give it another name (--name) or another folder (--out) to start afresh"
            )


# The quick experiment, also `autorl run` without a file: Walker2d-v5 with PPO, 3 + 8 + 8 trials
# of 30k steps, about ten minutes on a 2-core laptop (docs/experiments.md has the measurements).
QUICK = Experiment(
    name="walker2d-ppo-quick",
    description="HT vs HP vs AutoRL on Walker2d-v5 with PPO, short budgets (~10 min on 2 cores)",
)

# TOML layout: section -> keys; None is the top level.
_LAYOUT: dict[str | None, tuple[str, ...]] = {
    None: ("name", "description", "task", "algorithm", "objective", "seed"),
    "budget": ("train_steps", "eval_episodes", "eval_interval"),
    "search": ("trials", "parallel", "ht_seeds", "box", "early_stopping"),
}


def experiment_from_toml(data: Mapping[str, Any], *, default_name: str) -> Experiment:
    """Build an experiment from parsed TOML (see the module docstring for the layout)."""
    values: dict[str, Any] = {}
    for key, value in data.items():
        if key == "hyperparameters":
            if not isinstance(value, dict):
                raise ExperimentError("[hyperparameters] must be a table")
            values["hyperparameters"] = dict(value)
        elif key in _LAYOUT and key is not None:
            if not isinstance(value, dict):
                raise ExperimentError(f"[{key}] must be a table")
            for sub, subvalue in value.items():
                if sub not in _LAYOUT[key]:
                    raise ExperimentError(
                        f"unknown key {sub!r} in [{key}]; known: {list(_LAYOUT[key])}"
                    )
                values[sub] = subvalue
        elif key in _LAYOUT[None]:
            values[key] = value
        else:
            sections = ", ".join(f"[{s}]" for s in _LAYOUT if s) + ", [hyperparameters]"
            raise ExperimentError(
                f"unknown key {key!r}; top-level keys are {list(_LAYOUT[None])}, "
                f"tables are {sections}"
            )
    values.setdefault("name", default_name)
    try:
        get_task(values.get("task", QUICK.task))
    except InvalidConfig as exc:
        raise ExperimentError(str(exc)) from exc
    try:
        return Experiment(**values)
    except TypeError as exc:  # a value of the wrong type reaching a comparison
        raise ExperimentError(f"invalid experiment: {exc}") from exc


def load_experiment(path: str | Path) -> Experiment:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError as exc:
        raise ExperimentError(f"no experiment file {path}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ExperimentError(f"{path}: {exc}") from exc
    try:
        return experiment_from_toml(data, default_name=path.stem.lower())
    except ExperimentError as exc:
        raise ExperimentError(f"{path}: {exc}") from exc


def default_name(task: str, algorithm: str, objective: str, digest: str) -> str:
    """The name of an experiment defined by flags alone: readable, and different for different
    settings, so that running the same command again resumes and other flags start afresh."""
    return f"{task}-{algorithm}-{objective}-{digest}".lower()


def arm_of_study_name(name: str) -> tuple[str, str] | None:
    """(experiment name, arm) of a study named `<experiment>-<arm>`, else None."""
    for arm in ARMS:
        suffix = f"-{arm}"
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)], arm
    return None
