"""An experiment: the paper's comparison of HT, HP and AutoRL for one task, algorithm and objective.

Each arm is one study on the server, named `<experiment>-<arm>`:

- ht: the hand-tuned baseline, `search="none"`, `ht_seeds` trials that differ only in their
  training seed (so HT has error bars);
- hp: GP-bandit search over the learning hyperparameters, standard reward, `trials` trials;
- autorl: GP-bandit search over the reward multipliers, hand-tuned hyperparameters, `trials`
  trials;
- pbt (only with `population = "pbt"` or `"pb2"`): population-based training of the reward
  multipliers (docs/experiments.md, 'Population-based training'): `trials` members trained at
  once whose θ evolves during training, so the same total training steps as AutoRL's search.

Every arm has the same per-trial budget (training steps, evaluation episodes) and the same study
seed, so all policies are scored on the same evaluation start states.

The file format is docs/experiments.md's ("The experiment file"): TOML, every key optional.
The defaults are this model's, and they are the quick experiment's (`QUICK`, examples/quick.toml,
`autorl run` without a file or flags); `autorl run --help` and the docs' sample file show the
same values (tests/test_experiment.py compares them). In a file `name` defaults to the file's
name.

    [env]                      # any gymnasium env as `task` (rl/envs.py; none: a built-in task)
    packages = ["my_envs"]     # imported by the worker before gymnasium.make
    kwargs = {}                # gymnasium.make keyword arguments
    complete = true            # the components are the whole reward (checked every step)
    objective = {info = "x_position", reduce = "final_minus_initial"}   # or "return", or
                               # {function = "my_envs.objectives:success"}
    [env.components]           # name = the info key of the term (signed as the env reports it)
    progress = "reward_forward"
    ctrl = {key = "reward_ctrl", min = 0.01, max = 100.0, scale = "log"}
    alive = 1.0                # a constant per step

The file maps onto the `Experiment` model: an unknown key or a bad value is refused with its
location in the file (`search.trials: Input should be greater than or equal to 1 (got 0)`).
"""

from __future__ import annotations

import hashlib
import json
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StrictBool,
    ValidationError,
    field_validator,
    model_validator,
)

from autorl.rl.algorithms import hyperparameter_space
from autorl.rl.envs import EnvSpec
from autorl.rl.spec import (
    AlgorithmName,
    FixedHyperparameters,
    Int,
    PositiveInt,
    PresetName,
    TaskName,
    error_lines,
)
from autorl.rl.studies import build_study_spec

__all__ = [
    "ARMS",
    "ARM_LABELS",
    "ARM_SEARCH",
    "QUICK",
    "Experiment",
    "ExperimentError",
    "arm_label",
    "arm_of_study_name",
    "load_experiment",
]

# Every arm an experiment can have, in the order they are shown; `Experiment.arms` says which
# one has (the fourth, reward PBT, only when asked for: earlier experiments keep three).
ARMS: tuple[str, ...] = ("ht", "hp", "autorl", "pbt")
BASE_ARMS: tuple[str, ...] = ("ht", "hp", "autorl")
ARM_SEARCH = {"ht": "none", "hp": "hyperparameters", "autorl": "reward", "pbt": "reward"}
ARM_LABELS = {"ht": "HT", "hp": "HP", "autorl": "AutoRL", "pbt": "PBT"}
ARM_DESCRIPTIONS = {
    "ht": "hand-tuned baseline (default hyperparameters, standard reward)",
    "hp": "GP-bandit tuning of the learning hyperparameters (standard reward)",
    "autorl": "GP-bandit tuning of the reward weights (hand-tuned hyperparameters)",
    "pbt": "population-based training of the reward weights during training (PBT or PB2)",
}


def arm_label(arm: str, rule: str | None = None) -> str:
    """HT, HP, AutoRL; the population arm by its rule (PBT or PB2) where the rule is known."""
    if arm == "pbt" and rule and rule != "none":
        return rule.upper()
    return ARM_LABELS.get(arm, arm)


_NAME = re.compile(r"^[a-z0-9][a-z0-9._-]{0,150}$")


class ExperimentError(ValueError):
    """An experiment file or definition that cannot be run, or that clashes with a stored one."""


class Experiment(BaseModel):
    """One experiment: the same per-trial budget for the three arms (see the module docstring).

    Every way of making one (a file, flags, a stored run's experiment.json) validates here;
    `ExperimentError` names the bad value by its TOML location (`load_experiment`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    # The defaults are the quick experiment (QUICK below; its name and description are labels,
    # not settings): Hopper-v5 with PPO at 100k steps is the smallest budget at which agents
    # visibly learn on a laptop (the hand-tuned agent starts to hop between 100k and 150k
    # steps: docs/results/hopper-ppo-laptop/); 2 + 4 + 4 trials and one re-training seed per arm
    # take about 13 minutes on 2 quiet cores (docs/experiments.md).
    name: str
    # Declares `task` when it is not a built-in task (before it: TaskName reads it).
    env: EnvSpec | None = None
    task: TaskName = "Hopper-v5"
    algorithm: AlgorithmName = "ppo"
    objective: Literal["task", "standard"] = "task"
    seed: Annotated[Int, Field(ge=0)] = 0
    train_steps: PositiveInt = 100_000
    eval_episodes: PositiveInt = 5
    # None: a tenth of train_steps (`curve_interval`), also after train_steps is changed.
    eval_interval: Annotated[Int, Field(ge=0)] | None = None
    trials: PositiveInt = 4
    parallel: PositiveInt = 2
    ht_seeds: PositiveInt = 2
    box: Literal["default", "paper"] = "default"
    quasi_random_start: StrictBool = False
    retrain_seeds: Annotated[Int, Field(ge=0)] = 1
    # A rule (rl.studies.early_stopping_spec) for the searching arms, HP and AutoRL; HT's
    # seeds always train to the end (they are the baseline's spread, not a search).
    early_stopping: Literal["none", "median", "median_best", "asha"] = "none"
    # The fourth arm: reward PBT ("pbt") or PB2 ("pb2") with `trials` members, every member
    # `train_steps` (the total is AutoRL's), deciding every `population_interval` steps (None:
    # a tenth of train_steps); "none": no fourth arm.
    population: Literal["none", "pbt", "pb2"] = "none"
    population_interval: PositiveInt | None = None
    # Hyperparameters the population evolves beside θ (rl.spec.MUTABLE_HYPERPARAMETERS).
    population_hyperparameters: tuple[str, ...] = ()
    preset: PresetName = "default"
    hyperparameters: FixedHyperparameters = Field(default_factory=dict)
    description: str = ""

    @field_validator("name")
    @classmethod
    def _name(cls, value: str) -> str:
        if not _NAME.match(value):
            raise ValueError(
                f"experiment name {value!r} must be lower-case letters, digits, '.', '_' "
                "or '-' (it names the run folder and the studies)"
            )
        return value

    @model_validator(mode="after")
    def _arms(self) -> Experiment:
        if self.population == "none" and (
            self.population_interval is not None or self.population_hyperparameters
        ):
            raise ValueError(
                "population_interval and population_hyperparameters set the PBT arm: "
                'give population = "pbt" or "pb2" too'
            )
        for arm in self.arms:  # the worker's own checks, on every arm, before any server
            self.arm_spec(arm)
        return self

    # --- the arms -----------------------------------------------------------------------------

    @property
    def arms(self) -> tuple[str, ...]:
        """This experiment's arms, in ARMS order."""
        return ARMS if self.population != "none" else BASE_ARMS

    def study_name(self, arm: str) -> str:
        return f"{self.name}-{arm}"

    def arm_trials(self, arm: str) -> int:
        return self.ht_seeds if arm == "ht" else self.trials

    @property
    def curve_interval(self) -> int:
        """Steps between learning-curve points (0: none): eval_interval, or when left out a
        tenth of train_steps (as rl.studies.build_study_spec picks)."""
        if self.eval_interval is None:
            return max(self.train_steps // 10, 1)
        return self.eval_interval

    @property
    def total_trials(self) -> int:
        """The search's trials (the re-training adds retrain_seeds per arm)."""
        return sum(self.arm_trials(arm) for arm in self.arms)

    def arm_spec(self, arm: str) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        """The wire-format study of one arm and its seed trials (TrialCreate bodies).

        Fixed hyperparameters go into every arm's config, except those the HP arm searches:
        there they become the starting point (the seed trial), so that HP's first trial is the
        same agent as HT's.
        """
        if arm not in self.arms:
            raise ExperimentError(f"experiment {self.name!r} has no arm {arm!r} ({self.arms})")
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
            # HT's seeds always train to the end; a population replaces its bad members by
            # exploit instead of stopping them.
            early_stopping="none" if arm in ("ht", "pbt") else self.early_stopping,
            preset=self.preset,
            quasi_random_start=self.quasi_random_start,
            env=self.env,
            **self._population_args(arm),
        )
        if start and seeds:  # (without a seed trial, quasi_random_start, HP searches them)
            seeds = [{"parameters": {**body["parameters"], **start}} for body in seeds]
        spec["config"]["experiment"] = {"name": self.name, "arm": arm}
        return spec, seeds

    def _population_args(self, arm: str) -> dict[str, Any]:
        if arm != "pbt":
            return {}
        return {
            "population": self.population,
            "population_interval": self.population_interval,
            "population_hyperparameters": self.population_hyperparameters,
        }

    # --- (de)serialization --------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        out = self.model_dump()
        out["env"] = None if self.env is None else self.env.to_dict()
        return out

    def definition(self) -> dict[str, Any]:
        """What makes two runs the same experiment: everything but the name, the description
        and the parallelism (which may change between a run and its resume). Settings added
        later count only when changed from their default, so earlier runs keep their digest."""
        out = self.to_dict()
        for key in ("name", "description", "parallel"):
            out.pop(key)
        out["eval_interval"] = self.curve_interval  # left out or given: the same curve
        for key, default in _LATER_DEFAULTS.items():
            if out[key] == default:
                out.pop(key)
        return out

    def digest(self) -> str:
        text = json.dumps(self.definition(), sort_keys=True, default=str)
        return hashlib.blake2b(text.encode(), digest_size=3).hexdigest()

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Experiment:
        """A stored run's experiment.json. A setting added after the run was stored takes the
        value it had then (_LATER_DEFAULTS), not today's default."""
        return _validated({**_LATER_DEFAULTS, **data})

    def with_overrides(self, **overrides: Any) -> Experiment:
        """A copy with the given fields changed (None values are ignored)."""
        given = {k: v for k, v in overrides.items() if v is not None}
        return _validated({**self.to_dict(), **given}) if given else self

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


# The quick experiment: `autorl run` without a file, examples/quick.toml (which states every
# value), and what the defaults of a file or of flags are.
QUICK = Experiment(
    name="hopper-ppo-quick",
    description="HT vs HP vs AutoRL on Hopper-v5 with PPO, 100k steps (~13 min on 2 cores)",
)

# TOML layout: section -> keys; None is the top level.
_LAYOUT: dict[str | None, tuple[str, ...]] = {
    None: ("name", "description", "task", "algorithm", "objective", "seed"),
    "budget": ("train_steps", "eval_episodes", "eval_interval"),
    "search": (
        "trials",
        "parallel",
        "ht_seeds",
        "box",
        "early_stopping",
        "quasi_random_start",
        "retrain_seeds",
        "population",
        "population_interval",
        "population_hyperparameters",
    ),
    "hyperparameters": ("preset",),  # and the hyperparameters themselves
}
_SECTION = {key: section for section, keys in _LAYOUT.items() if section for key in keys}
# Settings added after runs were stored, at the value they had before (their default then):
# left out of `definition` at these values, and a stored run that lacks one had this value.
_LATER_DEFAULTS: dict[str, Any] = {
    "early_stopping": "none",
    "preset": "default",
    "quasi_random_start": False,
    "retrain_seeds": 3,
    "env": None,
    "population": "none",
    "population_interval": None,
    "population_hyperparameters": (),
}


def _validated(values: dict[str, Any]) -> Experiment:
    """An Experiment, or ExperimentError naming each bad value by its place in the TOML file."""
    try:
        return Experiment.model_validate(values)
    except ValidationError as exc:
        lines = error_lines(exc, Experiment)
        raise ExperimentError("; ".join(_placed(loc, text) for loc, text in lines)) from None


def _placed(loc: str, text: str) -> str:
    # A flat field's place in the file: "trials" is in [search], so "search.trials".
    if not loc:
        return text
    key = loc.split(".")[0]
    return f"{_SECTION[key]}.{loc}: {text}" if key in _SECTION else f"{loc}: {text}"


def experiment_from_toml(data: Mapping[str, Any], *, default_name: str) -> Experiment:
    """Build an experiment from parsed TOML (see the module docstring for the layout)."""
    values: dict[str, Any] = {}
    for key, value in data.items():
        if key == "env":  # the env's declaration, whole (EnvSpec checks it)
            values["env"] = value
        elif key in _LAYOUT:  # a TOML key is a string: never the top level (None)
            if not isinstance(value, dict):
                raise ExperimentError(f"{key}: must be a table [{key}]")
            for sub, subvalue in value.items():
                if key == "hyperparameters" and sub not in _LAYOUT[key]:
                    values.setdefault("hyperparameters", {})[sub] = subvalue
                elif sub in _LAYOUT[key]:
                    values[sub] = subvalue
                else:
                    raise ExperimentError(
                        f"{key}.{sub}: unknown key; [{key}] has {', '.join(_LAYOUT[key])}"
                    )
        elif key in _LAYOUT[None]:
            values[key] = value
        else:
            sections = ", ".join([*(f"[{s}]" for s in _LAYOUT if s), "[env]"])
            raise ExperimentError(
                f"{key}: unknown key; top-level keys are {', '.join(_LAYOUT[None])}, "
                f"tables are {sections}"
            )
    values.setdefault("name", default_name)
    return _validated(values)


def read_toml(path: Path, what: str) -> dict[str, Any]:
    """A TOML file's contents, or ExperimentError saying it is missing or where it is wrong."""
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError as exc:
        raise ExperimentError(f"no {what} file {path}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ExperimentError(f"{path}: {exc}") from exc


def load_experiment(path: str | Path) -> Experiment:
    path = Path(path)
    data = read_toml(path, "experiment")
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
