"""Any gymnasium environment as a task: its declaration (`EnvSpec`) and the resolved `Task`.

A task is an env id plus what autorl needs to know about it:

- `packages`: modules the worker imports before `gymnasium.make`, so that a user's package can
  register its environments;
- `kwargs`: keyword arguments of `gymnasium.make`;
- `components`: the reward's terms, each a name and the `info` key that reports it *signed as
  the env reports it* (costs stay negative), or a constant per step (HumanoidStandup's +1);
  optionally the search box of its multiplier;
- `complete`: whether those terms are the whole reward. If not, what they leave out
  (reward - sum of the components) is a residual term that keeps weight 1; if so, the worker
  checks every step that the residual is ~0 and refuses the trial when it is not;
- `objective`: the task objective G, from the episode's infos (a key reduced over the episode),
  an importable function of the episode, or the standard return.

The seven built-in tasks (rl/tasks.py) are entries of the same kind. Everything here is
pydantic and plain Python: nothing imports the user's packages or gymnasium (the CLI checks a
declaration on a client-only install, and the server never sees more than its shape).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StrictBool,
    StringConstraints,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

__all__ = [
    "DEFAULT_BOX",
    "RESIDUAL",
    "Box1D",
    "Component",
    "ComponentSpec",
    "EnvSpec",
    "FunctionObjective",
    "InfoObjective",
    "Objective",
    "Task",
    "describe_objective",
    "requirements",
]

# The name of the term the declared components leave out (reward - sum of them): reserved.
RESIDUAL = "residual"
# How an info key's values over an episode become one number (rl/objectives.py applies them).
REDUCTIONS: tuple[str, ...] = ("sum", "mean", "final", "max", "min", "final_minus_initial")
# Objectives named by a word: the standard return, the distance travelled along x (MuJoCo
# locomotion: info x_position, final minus reset) and the height of the root body at the end
# (MuJoCo: data.qpos[2]; HumanoidStandup).
NAMED_OBJECTIVES: tuple[str, ...] = ("return", "distance", "height")

_IDENT = r"[A-Za-z_][A-Za-z0-9_]*"
PACKAGE_PATTERN = rf"^{_IDENT}(\.{_IDENT})*$"
FUNCTION_PATTERN = rf"^{_IDENT}(\.{_IDENT})*:{_IDENT}$"
COMPONENT_PATTERN = r"^[A-Za-z_][A-Za-z0-9_-]{0,63}$"
_VISIBLE = r"^[^\x00-\x20\x7f-\x9f]+$"  # no blank, no control character


@dataclass(frozen=True)
class Box1D:
    """One multiplier's search range, in the wire format's terms."""

    min: float
    max: float
    scale: Literal["linear", "log"] = "linear"


# A declared component without a box of its own: linear [0, 2], which holds the env's own
# weight (1) in its middle and 0 (the term off). A cost whose hand-tuned weight may be far off
# wants a log box instead (the built-in tasks' costs use [0.01, 100]): say so with min/max/scale.
DEFAULT_BOX = Box1D(0.0, 2.0)


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _number(value: Any) -> Any:
    if isinstance(value, (bool, str)):  # JSON's true and "3" are not numbers here
        raise PydanticCustomError("number_type", "must be a number")
    return value


def _matching(pattern: str, max_length: int, what: str) -> AfterValidator:
    """A string rule whose error says what is expected, not the regular expression."""
    compiled = re.compile(pattern)

    def check(value: str) -> str:
        if len(value) > max_length or not compiled.match(value):
            raise PydanticCustomError("pattern", "must be {what}", {"what": what})
        return value

    return AfterValidator(check)


Number = Annotated[float, BeforeValidator(_number), Field(allow_inf_nan=False)]
InfoKey = Annotated[str, StringConstraints(min_length=1, max_length=200, pattern=_VISIBLE)]
PackageName = Annotated[
    str, _matching(PACKAGE_PATTERN, 90, "an importable module name, e.g. my_envs or my.envs")
]
FunctionRef = Annotated[
    str, _matching(FUNCTION_PATTERN, 200, "pkg.module:function, e.g. my_envs.objectives:score")
]
ComponentName = Annotated[
    str,
    _matching(
        COMPONENT_PATTERN, 64, "a name of letters, digits, '_' and '-' (up to 64), e.g. ctrl"
    ),
]
Identifier = Annotated[str, _matching(rf"^{_IDENT}$", 100, "a Python identifier")]


def _component_shorthand(value: Any) -> Any:
    # `name = "info_key"` and `name = 1.0` (a constant) stand for the full tables.
    if isinstance(value, str):
        return {"key": value}
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return {"constant": value}
    if not isinstance(value, (Mapping, ComponentSpec)):
        raise PydanticCustomError(
            "component",
            "must be the info key of the term (a string), a constant per step (a number) or a "
            "table {key = ..., min = ..., max = ..., scale = ...}",
        )
    return value


class ComponentSpec(_Frozen):
    """One reward term: the info key that reports it, or a constant added every step."""

    key: InfoKey | None = None
    constant: Number | None = None
    # The multiplier's search box (both bounds, or neither: DEFAULT_BOX).
    min: Number | None = None
    max: Number | None = None
    scale: Literal["linear", "log"] | None = None
    description: Annotated[str, Field(max_length=200)] = ""

    @model_validator(mode="after")
    def _consistent(self) -> ComponentSpec:
        if (self.key is None) == (self.constant is None):
            raise PydanticCustomError(
                "rule", "give either key (the info key of the term) or constant (per step)"
            )
        if (self.min is None) != (self.max is None):
            raise PydanticCustomError("rule", "a box needs both min and max")
        if self.min is None and self.scale is not None:
            raise PydanticCustomError("rule", "scale needs min and max")
        if self.min is not None and self.max is not None:
            if not self.min < self.max:
                raise PydanticCustomError("rule", "min must be less than max")
            if self.scale == "log" and self.min <= 0:
                raise PydanticCustomError("rule", "a log box needs min > 0")
        return self

    @property
    def box(self) -> Box1D:
        if self.min is None or self.max is None:
            return DEFAULT_BOX
        return Box1D(self.min, self.max, self.scale or "linear")


class InfoObjective(_Frozen):
    """An info key's values over an episode, reduced to one number. `final_minus_initial` takes
    the initial value from the reset info (from the first step's info when reset has none)."""

    info: InfoKey
    reduce: Literal["sum", "mean", "final", "max", "min", "final_minus_initial"] = "final"


class FunctionObjective(_Frozen):
    """`pkg.module:function`, called with the episode (rl.objectives.Episode), returning a
    finite number. The worker imports the module; the server and the CLI never do."""

    function: FunctionRef


def _objective(value: Any) -> Any:
    """A name, or the table of an InfoObjective or a FunctionObjective (told apart by their
    keys), with the errors of the table located inside it."""
    if isinstance(value, (InfoObjective, FunctionObjective)):
        return value
    if isinstance(value, str) and value in NAMED_OBJECTIVES:
        return value
    if isinstance(value, Mapping) and ("function" in value or "info" in value):
        model = FunctionObjective if "function" in value else InfoObjective
        try:
            return model.model_validate(value)
        except ValidationError as exc:
            detail = [(".".join(map(str, e["loc"])), e["msg"]) for e in exc.errors()]
            raise PydanticCustomError("nested", "{detail}", {"detail": detail}) from None
    raise PydanticCustomError(
        "objective",
        'must be "return", "distance", "height", {info = KEY, reduce = ...} or '
        '{function = "pkg.module:function"}',
    )


Objective = Annotated[
    Literal["return", "distance", "height"] | InfoObjective | FunctionObjective,
    BeforeValidator(_objective),
]


class EnvSpec(_Frozen):
    """A task's env beyond its id (which is the study's `task`): the `[env]` table of an
    experiment file, `config.env` of a study."""

    packages: Annotated[list[PackageName], Field(max_length=20)] = Field(default_factory=list)
    kwargs: Annotated[dict[Identifier, Any], Field(max_length=50)] = Field(default_factory=dict)
    components: Annotated[
        dict[ComponentName, Annotated[ComponentSpec, BeforeValidator(_component_shorthand)]],
        Field(min_length=1, max_length=32),
    ]
    complete: StrictBool = False
    objective: Objective = "return"
    gpu: StrictBool = False  # only workers with a GPU can run it

    @field_validator("packages")
    @classmethod
    def _unique_packages(cls, value: list[str]) -> list[str]:
        dupes = sorted({p for p in value if value.count(p) > 1})
        if dupes:
            raise PydanticCustomError("rule", "repeated packages: {p}", {"p": ", ".join(dupes)})
        return value

    @field_validator("components")
    @classmethod
    def _no_clash(cls, value: dict[str, ComponentSpec]) -> dict[str, ComponentSpec]:
        for problem in component_clashes(value):
            raise PydanticCustomError("rule", "{problem}", {"problem": problem})
        return value

    def to_dict(self) -> dict[str, Any]:
        """The JSON form stored in a study's config (defaults and unset fields left out)."""
        return self.model_dump(mode="json", exclude_defaults=True)


def component_clashes(components: Mapping[str, ComponentSpec]) -> list[str]:
    """What makes a set of components ambiguous: the reserved residual's name, names that
    differ only in case, one info key read by two components (a term counted twice)."""
    out = []
    folded: dict[str, str] = {}
    keys: dict[str, str] = {}
    for name, spec in components.items():
        if name.lower() == RESIDUAL:
            out.append(
                f"component name {name!r} is reserved for the residual (reward - sum of the "
                "declared components); call it something else"
            )
        other = folded.setdefault(name.lower(), name)
        if other != name:
            out.append(f"component names {other!r} and {name!r} differ only in case")
        if spec.key is not None:
            first = keys.setdefault(spec.key, name)
            if first != name:
                out.append(
                    f"components {first!r} and {name!r} both read info key {spec.key!r}: "
                    "one term would count twice"
                )
    return out


@dataclass(frozen=True)
class Component:
    """One reward term. `info_key` None means a constant per-step `constant` (Standup's +1)."""

    name: str
    info_key: str | None
    description: str
    box: Box1D
    constant: float = 0.0


@dataclass(frozen=True)
class Task:
    """A resolved task: what the worker builds, trains on and scores (one code path for the
    built-in tasks and declared ones)."""

    env_id: str
    components: tuple[Component, ...]
    objective: str | InfoObjective | FunctionObjective = "return"
    complete: bool = False
    packages: tuple[str, ...] = ()
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    gpu: bool = False
    in_paper: bool = False
    builtin: bool = False

    @classmethod
    def from_spec(
        cls, env_id: str, spec: EnvSpec, *, in_paper: bool = False, builtin: bool = False
    ) -> Task:
        components = tuple(
            Component(
                name,
                c.key,
                c.description or (f"info {c.key}" if c.key else f"constant {c.constant:g}"),
                c.box,
                0.0 if c.constant is None else float(c.constant),
            )
            for name, c in spec.components.items()
        )
        return cls(
            env_id,
            components,
            spec.objective,
            complete=spec.complete,
            packages=tuple(spec.packages),
            kwargs=dict(spec.kwargs),
            gpu=spec.gpu,
            in_paper=in_paper,
            builtin=builtin,
        )

    @property
    def component_names(self) -> list[str]:
        return [c.name for c in self.components]

    def component(self, name: str) -> Component:
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(name)

    @property
    def info_keys(self) -> list[str]:
        return [c.info_key for c in self.components if c.info_key is not None]

    @property
    def objective_module(self) -> str | None:
        """The module of a function objective (the worker imports it), else None."""
        if isinstance(self.objective, FunctionObjective):
            return self.objective.function.partition(":")[0]
        return None


_OBJECTIVE_WORDS = {
    "return": "standard return",
    "distance": "distance travelled (m)",
    "height": "torso height reached (m)",
}


def describe_objective(objective: str | InfoObjective | FunctionObjective) -> str:
    """The task objective in words, for reports."""
    if isinstance(objective, InfoObjective):
        return f"{objective.reduce} of info {objective.info}"
    if isinstance(objective, FunctionObjective):
        return f"{objective.function}(episode)"
    return _OBJECTIVE_WORDS[objective]


def requirements(task: Task) -> list[str]:
    """What a worker must have to run the task, as the opaque strings the server matches
    against what workers advertise: `package:NAME` for each top-level package it imports (the
    declared ones and a function objective's), `gpu` when the env asks for one."""
    modules = [*task.packages, *filter(None, [task.objective_module])]
    out = sorted({f"package:{m.split('.')[0]}" for m in modules})
    return out + (["gpu"] if task.gpu else [])


def plain_words(text: str) -> str:
    """A name for a component proposed from an info key: `reward_ctrl` -> `ctrl`."""
    word = re.sub(r"^(reward|rew|r)_", "", text)
    word = re.sub(r"[^A-Za-z0-9_-]", "_", word).strip("_-") or "term"
    return word if re.match(COMPONENT_PATTERN, word) else f"c_{word}"[:64]
