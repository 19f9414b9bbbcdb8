"""The study configuration, one pydantic model: what a study's trials train, checked once.

`StudyConfig` is the `config` object of a wire-format study; its `hyperparameters` (and an HP
trial's parameters) are checked by the algorithm's own model (rl/hyperparameters.py, through the
registry in rl/algorithms.py). The CLI (`autorl study create`), `autorl run`'s experiment files,
the SDK (`build_study_spec`) and the worker all check a config through them, so what one accepts
the others accept too, including the algorithms' cross-field rules (PPO's batch size divides its
rollout).

Torch-free (pydantic only), like tasks.py: the CLI imports it on client-only installs.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    model_validator,
)
from pydantic_core import PydanticCustomError

from .algorithms import ALGORITHMS, check_algorithm, check_preset, check_rules, defaults
from .envs import EnvSpec, Task
from .hyperparameters import (  # noqa: F401 - the bounds, by their old home's names
    MAX_BUFFER,
    MAX_LAYERS,
    MAX_ROLLOUT,
    MAX_SAC_BATCH,
    MAX_WIDTH,
    Int,
    PositiveInt,
    rollout_batch_size,
)
from .tasks import InvalidConfig, get_task, resolve_task

__all__ = [
    "HYPERPARAMETERS",
    "MUTABLE_HYPERPARAMETERS",
    "Int",
    "PositiveInt",
    "StudyConfig",
    "TrackerConfig",
    "check_hyperparameters",
    "check_parameters",
    "error_lines",
    "explain",
    "hyperparameter_overrides",
    "parameter_hyperparameters",
    "ppo_batch_size",
    "reward_weights",
    "validate_config",
]


# The hyperparameters a population study may change mid-training (worker/training.py sets
# them on the running model; SB3 reads them afresh at every update).
MUTABLE_HYPERPARAMETERS = frozenset({"learning_rate"})

HYPERPARAMETERS: dict[str, type[BaseModel]] = {
    name: algo.hyperparameters for name, algo in ALGORITHMS.items()
}
# PPO's rule, by its old name (the minibatch must divide the rollout).
ppo_batch_size = rollout_batch_size


def _fixed(value: dict[str, Any], info: ValidationInfo) -> dict[str, Any]:
    # After `algorithm` and `preset` (declared first); when either is itself invalid, that
    # error is reported on its own.
    algorithm, preset = info.data.get("algorithm"), info.data.get("preset")
    if algorithm is None or preset is None or preset not in _presets(algorithm):
        return value  # StudyConfig._preset_exists says so
    return hyperparameter_overrides(algorithm, value, preset, nested=True)


_ENV_ID = re.compile(r"^[^\x00-\x20\x7f-\x9f]{1,200}$")


def _task_name(value: Any, info: ValidationInfo) -> Any:
    # After `env` (declared first): without a declaration the task must be a built-in one.
    # When `env` is itself invalid, that error is reported on its own.
    if "env" in info.data and info.data["env"] is None:
        return get_task(value).env_id
    if not isinstance(value, str) or not _ENV_ID.match(value):
        raise ValueError(f"task {value!r} must be the env's id, e.g. 'Pusher-v5'")
    return value


# The fields a model built on this one shares (experiments/experiment.py); a model with
# `hyperparameters: FixedHyperparameters` declares `algorithm` and `preset` before it, and one
# with `task: TaskName` declares `env: EnvSpec | None` before it.
TaskName = Annotated[str, BeforeValidator(_task_name)]
AlgorithmName = Annotated[str, BeforeValidator(check_algorithm)]
PresetName = Annotated[str, BeforeValidator(check_preset)]
FixedHyperparameters = Annotated[
    dict[str, Any], BeforeValidator(lambda v: {} if v is None else v), AfterValidator(_fixed)
]


class TrackerConfig(BaseModel):
    """An experiment tracker a trial is also written to (worker/trackers.py). `target`: a folder
    for tensorboard (default runs/), a tracking URI or folder for mlflow (default
    MLFLOW_TRACKING_URI, else mlruns/), a project for wandb (default: the study's name). Paths
    are the worker's."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["tensorboard", "mlflow", "wandb"]
    target: Annotated[str, Field(min_length=1, max_length=1000)] | None = None


class StudyConfig(BaseModel):
    """A validated study config (the `config` object of the wire-format study)."""

    model_config = ConfigDict(extra="forbid")

    # The env beyond its id: packages, make kwargs, reward components, task objective
    # (rl/envs.py). None: `task` is a built-in task.
    env: EnvSpec | None = None
    task: TaskName
    algorithm: AlgorithmName = "sac"
    search: Literal["reward", "hyperparameters", "none"] = "reward"
    objective: Literal["task", "standard"] = "task"
    train_steps: PositiveInt
    eval_episodes: PositiveInt = 10
    eval_interval: Annotated[Int, Field(ge=0)] | None = None  # None or 0: no learning curve
    curve_episodes: PositiveInt = 5  # default min(eval_episodes, 5)
    seed: Annotated[Int, Field(ge=0)] = 0
    # The hand-tuned hyperparameters that `hyperparameters` overrides (tasks.PRESET_DEFAULTS).
    preset: PresetName = "default"
    hyperparameters: FixedHyperparameters = Field(default_factory=dict)
    # A tag `autorl run` puts on its studies ({"name", "arm"}) so reports find the arms;
    # training ignores it.
    experiment: dict[str, Any] | None = None
    # Trackers every worker writes this study's trials to (besides its own --tracker ones);
    # training ignores them.
    trackers: list[TrackerConfig] = Field(default_factory=list, max_length=10)
    # Checkpoints (worker/checkpoints.py): every this many training steps (at the first rollout
    # boundary at or after each multiple) the worker uploads the whole training state, and a
    # trial leased again resumes from its latest one. None: no checkpoints (the default: a
    # study trains exactly as before, and a checkpoint costs an upload and database space).
    checkpoint_every: PositiveInt | None = None
    # Off-policy learners: keep the replay buffer in each checkpoint, for exact resumption (it
    # is most of a checkpoint's size: about train_steps x (2 observations + action + 3) floats).
    # False: a resumed run refills an empty buffer (learning_starts steps, as at the start).
    checkpoint_replay_buffer: bool = False
    # A population study's (PBT, PB2) hyperparameters explored beside the reward weights: they
    # are trial parameters too (search=reward), and an exploit sets them mid-training
    # (MUTABLE_HYPERPARAMETERS: those SB3 lets change between updates).
    population_hyperparameters: list[str] = Field(default_factory=list, max_length=10)

    @model_validator(mode="before")
    @classmethod
    def _curve_episodes(cls, data: Any) -> Any:
        if not isinstance(data, Mapping):
            return data
        episodes = data.get("eval_episodes", 10)
        if data.get("curve_episodes") is None and type(episodes) is int and episodes >= 1:
            return {**data, "curve_episodes": min(episodes, 5)}
        return data

    @model_validator(mode="after")
    def _preset_exists(self) -> StudyConfig:
        if self.preset not in _presets(self.algorithm):
            raise PydanticCustomError(
                "rule",
                "{reason}",
                {
                    "reason": f"preset: {self.algorithm} has no {self.preset!r} preset "
                    "(the paper trained SAC and PPO only); use preset 'default'"
                },
            )
        return self

    @model_validator(mode="after")
    def _no_curve(self) -> StudyConfig:
        if self.eval_interval == 0:
            self.eval_interval = None
        return self

    @property
    def resolved_task(self) -> Task:
        """The task this config trains on: the built-in one, or `task` declared by `env`."""
        return resolve_task(self.task, self.env)

    @model_validator(mode="after")
    def _population_hyperparameters(self) -> StudyConfig:
        names = self.population_hyperparameters
        bad = sorted(set(names) - MUTABLE_HYPERPARAMETERS)
        if bad:
            raise PydanticCustomError(
                "rule",
                "{reason}",
                {
                    "reason": f"population_hyperparameters: {bad} cannot change during training "
                    f"(these can: {sorted(MUTABLE_HYPERPARAMETERS)})"
                },
            )
        if names and self.search != "reward":
            raise PydanticCustomError(
                "rule",
                "{reason}",
                {"reason": "population_hyperparameters needs search=reward (its members' θ)"},
            )
        if len(set(names)) != len(names):
            raise PydanticCustomError(
                "rule", "{reason}", {"reason": "population_hyperparameters repeats a name"}
            )
        return self

    def to_dict(self) -> dict[str, Any]:
        # The preset, the env, the tag, the trackers and the checkpoint settings only when set:
        # earlier configs compare equal on resume (and experiment digests stay as they were).
        unset = {"experiment"} if self.experiment is None else set()
        unset |= {"trackers"} if not self.trackers else set()
        unset |= {"checkpoint_every"} if self.checkpoint_every is None else set()
        unset |= set() if self.checkpoint_replay_buffer else {"checkpoint_replay_buffer"}
        unset |= set() if self.population_hyperparameters else {"population_hyperparameters"}
        out = self.model_dump(exclude=unset)
        if self.preset == "default":
            out.pop("preset")
        if self.env is None:
            out.pop("env")
        else:
            out["env"] = self.env.to_dict()
        return out


def _presets(algorithm: str) -> set[str]:
    return {"default", *ALGORITHMS[algorithm].presets}


def hyperparameter_overrides(
    algorithm: str, values: Any, preset: str | None = None, *, nested: bool = False
) -> dict[str, Any]:
    """Check fixed hyperparameter overrides; return them normalized (only the keys given).

    With a `preset`, also the cross-field rules on the preset's values with these overrides:
    they are fixed for every trial (the HP search does not search PPO's rollout or batch), so a
    study the worker would refuse is refused when it is created. `nested`: raise pydantic
    errors, for a model's field validator (reported as `<field>.<name>: ...`)."""
    model = HYPERPARAMETERS[check_algorithm(algorithm)]
    if not isinstance(values, Mapping):
        raise InvalidConfig(f"hyperparameters must be an object, got {values!r}")
    try:
        out = model.model_validate(dict(values)).model_dump(exclude_unset=True)
    except ValidationError as exc:
        lines = error_lines(exc, model, unknown=f"unknown {algorithm} hyperparameter")
        if nested:
            raise PydanticCustomError("nested", "{detail}", {"detail": lines}) from None
        raise InvalidConfig(_join(lines, "hyperparameters")) from None
    if preset is not None:
        try:
            check_rules(algorithm, defaults(algorithm, out, preset))
        except InvalidConfig as exc:
            if nested:
                raise PydanticCustomError("rule", "{reason}", {"reason": exc.reason}) from None
            raise
    return out


def check_hyperparameters(algorithm: str, values: Mapping[str, Any]) -> dict[str, Any]:
    """Type- and range-check hyperparameters for `algorithm` (an HP trial's parameters, which
    may be any subset); return them normalized."""
    return hyperparameter_overrides(algorithm, values)


def _known(model: type[BaseModel] | None, loc: tuple[Any, ...]) -> list[str]:
    return list(model.model_fields) if model is not None and len(loc) == 1 else []


def error_lines(
    exc: ValidationError, model: type[BaseModel] | None, *, unknown: str = "unknown key"
) -> list[tuple[str, str]]:
    """(location, message) for each error, nested ones flattened."""
    out: list[tuple[str, str]] = []
    for err in exc.errors(include_url=False):
        loc = ".".join(str(p) for p in err["loc"])
        if err["type"] == "nested":
            out += [
                (".".join(p for p in (loc, sub) if p), text) for sub, text in err["ctx"]["detail"]
            ]
            continue
        if err["type"] == "extra_forbidden":
            known = _known(model, err["loc"])
            text = unknown + (f"; known: {', '.join(known)}" if known else "")
        else:
            text = err["msg"].removeprefix("Value error, ")
            if err["type"] not in ("missing", "value_error", "rule"):
                text += f" (got {err['input']!r})"
        out.append((loc, text))
    return out


def _join(lines: list[tuple[str, str]], prefix: str) -> str:
    return "; ".join(
        f"{prefix}.{loc}: {text}" if loc else f"{prefix}: {text}" for loc, text in lines
    )


def explain(exc: ValidationError, *, prefix: str, model: type[BaseModel] | None = None) -> str:
    """One line naming every problem by its location, e.g. `config.train_steps: ... (got 0)`."""
    return _join(error_lines(exc, model), prefix)


def validate_config(config: Mapping[str, Any]) -> StudyConfig:
    """Check a study config; raise InvalidConfig naming each problem by its location."""
    if isinstance(config, StudyConfig):
        return config
    if not isinstance(config, Mapping):
        raise InvalidConfig(f"config must be an object, got {type(config).__name__}")
    try:
        return StudyConfig.model_validate(dict(config))
    except ValidationError as exc:
        raise InvalidConfig(explain(exc, prefix="config", model=StudyConfig)) from None


def check_parameters(config: StudyConfig, parameters: Mapping[str, Any]) -> dict[str, Any]:
    """Check a trial's parameters against its study's search; return them normalized.

    search=reward: exactly the task's component multipliers, finite numbers (any sign or size:
    the box is the server's business; a weight that overflows surfaces as Diverged), and the
    `population_hyperparameters`' values, checked as the algorithm's hyperparameters.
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
    names = config.resolved_task.component_names
    extra = config.population_hyperparameters
    if sorted(parameters) != sorted([*names, *extra]):
        raise InvalidConfig(
            f"reward parameters for {config.task} must be exactly {[*names, *extra]}, got "
            f"{sorted(parameters)}"
        )
    weights = {k: parameters[k] for k in names}
    bad = {k: v for k, v in weights.items() if not _finite_number(v)}
    if bad:
        raise InvalidConfig(f"reward multipliers must be finite numbers, got {bad}")
    hp = check_hyperparameters(config.algorithm, {k: parameters[k] for k in extra})
    return {**{k: float(parameters[k]) for k in names}, **hp}


def reward_weights(config: StudyConfig, parameters: Mapping[str, Any]) -> dict[str, float]:
    """The reward multipliers among a reward trial's (checked) parameters."""
    return {k: float(parameters[k]) for k in config.resolved_task.component_names}


def parameter_hyperparameters(config: StudyConfig, parameters: Mapping[str, Any]) -> dict[str, Any]:
    """The hyperparameters among a trial's (checked) parameters: all of an HP trial's, a
    population member's `population_hyperparameters`, none of the others'."""
    if config.search == "hyperparameters":
        return dict(parameters)
    return {k: parameters[k] for k in config.population_hyperparameters if k in parameters}


def _finite_number(value: Any) -> bool:
    return (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and abs(float(value)) < float("inf")
    )
