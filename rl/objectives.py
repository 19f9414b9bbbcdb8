"""Task objectives G(trajectory) and the standard return, computed from an episode's infos.

Pure arithmetic (no gymnasium): an EpisodeRecorder is fed the reset info and then each step's
info and standard reward, so it works on scripted episodes in tests and on live rollouts alike.
Each kind of objective (rl/envs.py's `Objective`) is one `Measure`:

- "return": the standard return (the env's own reward summed over the episode).
- {info, reduce}: an info key's values reduced over the episode (sum, mean, final, max, min,
  final_minus_initial: the last step's value minus the reset info's).
- "distance" (locomotion): {info x_position, final_minus_initial}. Not sum(x_velocity * dt):
  Humanoid's velocity is its centre of mass's, its x_position the torso's.
- "height" (HumanoidStandup): torso root z, `env.unwrapped.data.qpos[2]`, read from the env by
  the caller (the measure's `probe`). The objective is the FINAL height: the posture the policy
  holds when the 1000-step episode ends (Standup never terminates early). The max height is
  reported too, but a policy can reach it by a single throw or jump (the paper's videos show a
  standard-reward policy in a jump-and-fall loop), which is not "standing up".
- {function}: "pkg.module:function", called with the `Episode` when it ends.
"""

from __future__ import annotations

import importlib
import math
import statistics
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from .envs import Component, FunctionObjective, InfoObjective
from .errors import InvalidConfig

__all__ = [
    "HEIGHT_OBJECTIVE",
    "Episode",
    "EpisodeOutcome",
    "EpisodeRecorder",
    "Measure",
    "import_function",
    "measure_for",
    "score_episode",
    "summarize",
    "torso_height",
]

HEIGHT_OBJECTIVE = "final"
ObjectiveLike = str | InfoObjective | FunctionObjective


@dataclass(frozen=True)
class Episode:
    """One finished episode, as a function objective receives it: the reset info, then each
    step's info and the env's own (standard) reward."""

    reset_info: Mapping[str, Any]
    infos: Sequence[Mapping[str, Any]]
    rewards: Sequence[float]

    @property
    def length(self) -> int:
        return len(self.rewards)

    @property
    def standard_return(self) -> float:
        return math.fsum(self.rewards)


@dataclass(frozen=True)
class EpisodeOutcome:
    length: int
    standard_return: float
    task_objective: float
    # Other per-episode figures the objective reports (height_final, height_max, the residual's
    # return): each becomes <key>_mean and <key>_std in the metrics.
    extras: Mapping[str, float] = field(default_factory=dict)


class Measure(Protocol):
    """One objective kind, fed an episode as it runs. `probe`, when not None, reads a value from
    the env that the infos do not hold (the caller passes it to reset and step)."""

    @property
    def probe(self) -> Callable[[Any], float] | None: ...

    def reset(self, info: Mapping[str, Any], probe: float | None) -> None: ...

    def step(self, info: Mapping[str, Any], reward: float, probe: float | None) -> None: ...

    def values(self) -> dict[str, float]:
        """The episode's `task_objective` and any extras."""
        ...


def _info_value(info: Mapping[str, Any], key: str, what: str) -> float:
    try:
        return float(info[key])
    except KeyError:
        raise InvalidConfig(
            f"{what}: info key {key!r} is not in the step's info (it has {sorted(info)})"
        ) from None
    except (TypeError, ValueError):
        raise InvalidConfig(f"{what}: info[{key!r}] = {info[key]!r} is not a number") from None


class StandardReturn:
    probe = None

    def reset(self, info: Mapping[str, Any], probe: float | None) -> None:
        self._return = 0.0

    def step(self, info: Mapping[str, Any], reward: float, probe: float | None) -> None:
        self._return += float(reward)

    def values(self) -> dict[str, float]:
        return {"task_objective": self._return}


class InfoReduction:
    """An info key over the episode. The reset info's value is the initial one (else the
    first step's); an episode with no steps scores its initial value, or 0."""

    probe = None

    def __init__(self, key: str, reduce: str) -> None:
        self.key, self.reduce = key, reduce
        self._what = f"the objective ({reduce} of info {key!r})"

    def reset(self, info: Mapping[str, Any], probe: float | None) -> None:
        self._initial = _info_value(info, self.key, self._what) if self.key in info else None
        self._last = self._initial
        self._sum, self._n = 0.0, 0
        self._max, self._min = -math.inf, math.inf

    def step(self, info: Mapping[str, Any], reward: float, probe: float | None) -> None:
        x = _info_value(info, self.key, self._what)
        if self._initial is None:
            self._initial = x
        self._last = x
        self._sum += x
        self._n += 1
        self._max, self._min = max(self._max, x), min(self._min, x)

    def values(self) -> dict[str, float]:
        return {"task_objective": self._reduced()}

    def _reduced(self) -> float:
        if self._n == 0:
            return 0.0 if self._last is None or self.reduce != "final" else self._last
        assert self._last is not None and self._initial is not None
        return {
            "sum": self._sum,
            "mean": self._sum / self._n,
            "final": self._last,
            "max": self._max,
            "min": self._min,
            "final_minus_initial": self._last - self._initial,
        }[self.reduce]


class TorsoHeight:
    """The root body's z at the end of the episode (and its max, an extra)."""

    probe: Callable[[Any], float] | None

    def __init__(self) -> None:
        self.probe = torso_height

    def reset(self, info: Mapping[str, Any], probe: float | None) -> None:
        self._final = self._max = self._need(probe)

    def step(self, info: Mapping[str, Any], reward: float, probe: float | None) -> None:
        self._final = h = self._need(probe)
        self._max = max(self._max, h)

    def values(self) -> dict[str, float]:
        final = float(self._final)
        return {"task_objective": final, "height_final": final, "height_max": float(self._max)}

    @staticmethod
    def _need(height: float | None) -> float:
        if height is None:
            raise ValueError("a height objective needs the torso height at reset and every step")
        return height


class EpisodeFunction:
    """A user's function of the episode. Whatever it raises, and a result that is not a finite
    number, is InvalidConfig: the trial is infeasible with the reason, the worker goes on."""

    probe = None

    def __init__(self, ref: str, function: Callable[[Episode], Any] | None = None) -> None:
        self.ref = ref
        self.function = function if function is not None else import_function(ref)

    def reset(self, info: Mapping[str, Any], probe: float | None) -> None:
        self._reset_info = info
        self._infos: list[Mapping[str, Any]] = []
        self._rewards: list[float] = []

    def step(self, info: Mapping[str, Any], reward: float, probe: float | None) -> None:
        self._infos.append(info)
        self._rewards.append(float(reward))

    def values(self) -> dict[str, float]:
        episode = Episode(self._reset_info, tuple(self._infos), tuple(self._rewards))
        try:
            value = self.function(episode)
        except Exception as exc:  # the user's code: whatever it raises is the trial's
            raise InvalidConfig(
                f"objective function {self.ref} raised {type(exc).__name__}: {exc}"
            ) from exc
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            try:  # numpy scalars and 0-d arrays
                value = float(value)
            except (TypeError, ValueError):
                raise InvalidConfig(
                    f"objective function {self.ref} returned {value!r}, not a number"
                ) from None
        if not math.isfinite(value):
            raise InvalidConfig(f"objective function {self.ref} returned {value}")
        return {"task_objective": float(value)}


class Residual:
    """What the declared components leave out of the reward, summed over the episode (an
    extra: the residual term keeps weight 1 in R(theta); rl/rewards.py)."""

    probe = None

    def __init__(self, components: Sequence[Component]) -> None:
        self.terms = tuple((c.info_key, c.constant) for c in components)

    def reset(self, info: Mapping[str, Any], probe: float | None) -> None:
        self._sum = 0.0

    def step(self, info: Mapping[str, Any], reward: float, probe: float | None) -> None:
        declared = [c if k is None else _info_value(info, k, "a component") for k, c in self.terms]
        self._sum += float(reward) - math.fsum(declared)

    def values(self) -> dict[str, float]:
        return {"residual_return": self._sum}


def import_function(ref: str) -> Callable[[Episode], Any]:
    """`pkg.module:function` imported; InvalidConfig naming what failed."""
    module_name, _, name = ref.partition(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # a missing module, or one whose import raises
        raise InvalidConfig(
            f"objective function {ref}: module {module_name!r} does not import "
            f"({type(exc).__name__}: {exc})"
        ) from exc
    function = getattr(module, name, None)
    if not callable(function):
        raise InvalidConfig(f"objective function {ref}: {module_name} has no function {name!r}")
    return function  # type: ignore[no-any-return]


def measure_for(objective: ObjectiveLike) -> Measure:
    """The Measure of an objective (a name, or an InfoObjective / FunctionObjective)."""
    if isinstance(objective, InfoObjective):
        return InfoReduction(objective.info, objective.reduce)
    if isinstance(objective, FunctionObjective):
        return EpisodeFunction(objective.function)
    named = _NAMED.get(objective)
    if named is None:
        raise ValueError(f"unknown objective kind {objective!r}")
    return named()


_NAMED: dict[str, Callable[[], Measure]] = {
    "return": StandardReturn,
    "distance": lambda: InfoReduction("x_position", "final_minus_initial"),
    "height": TorsoHeight,
}


class EpisodeRecorder:
    """Accumulates one episode; `reset` starts the next. `residual` (the components of a task
    not declared complete) adds the residual's return to the outcome's extras."""

    def __init__(
        self, objective: ObjectiveLike | Measure, *, residual: Sequence[Component] | None = None
    ) -> None:
        self.measure = measure_for(objective) if isinstance(objective, ObjectiveLike) else objective
        self._measures: list[Measure] = [self.measure]
        if residual is not None:
            self._measures.append(Residual(residual))
        self.probe = self.measure.probe
        self._started = False

    def read_probe(self, env: Any) -> float | None:
        """What the objective reads from the env itself (the torso height), else None."""
        return None if self.probe is None else self.probe(env)

    def reset(self, info: Mapping[str, Any], probe: float | None = None) -> None:
        self._return = 0.0
        self._length = 0
        for m in self._measures:
            m.reset(info, probe)
        self._started = True

    def step(
        self, info: Mapping[str, Any], standard_reward: float, probe: float | None = None
    ) -> None:
        if not self._started:
            raise RuntimeError("EpisodeRecorder.step before reset")
        self._return += float(standard_reward)
        self._length += 1
        for m in self._measures:
            m.step(info, standard_reward, probe)

    def outcome(self) -> EpisodeOutcome:
        if not self._started:
            raise RuntimeError("EpisodeRecorder.outcome before reset")
        values: dict[str, float] = {}
        for m in self._measures:
            values.update(m.values())
        objective = values.pop("task_objective")
        return EpisodeOutcome(self._length, self._return, objective, values)


def score_episode(
    objective: ObjectiveLike,
    reset_info: Mapping[str, Any],
    steps: Iterable[tuple[Mapping[str, Any], float]],
    probes: Sequence[float] | None = None,
) -> EpisodeOutcome:
    """Score a recorded episode: `steps` are (info, standard reward) pairs; `probes` (for a
    height objective) has one entry for the reset state and one per step."""
    recorder = EpisodeRecorder(objective)
    ps = iter(probes) if probes is not None else None
    recorder.reset(reset_info, next(ps) if ps else None)
    for info, reward in steps:
        recorder.step(info, reward, next(ps) if ps else None)
    return recorder.outcome()


def _mean_std(prefix: str, values: Sequence[float]) -> dict[str, float]:
    return {f"{prefix}_mean": statistics.fmean(values), f"{prefix}_std": statistics.pstdev(values)}


def summarize(outcomes: Sequence[EpisodeOutcome], objective: str) -> dict[str, float]:
    """Both objectives over the episodes (cross-evaluation), each extra's mean and std, plus
    `fitness`, the mean of the study's chosen one ("task" or "standard"). Standard deviations
    are over episodes (ddof 0)."""
    if not outcomes:
        raise ValueError("no episodes to summarize")
    if objective not in ("task", "standard"):
        raise ValueError(f"unknown objective {objective!r}")
    out = {
        **_mean_std("task_objective", [o.task_objective for o in outcomes]),
        **_mean_std("standard_return", [o.standard_return for o in outcomes]),
        **_mean_std("episode_length", [float(o.length) for o in outcomes]),
    }
    for key in outcomes[0].extras:
        out.update(_mean_std(key, [o.extras.get(key, 0.0) for o in outcomes]))
    out["fitness"] = out["task_objective_mean" if objective == "task" else "standard_return_mean"]
    return out


def torso_height(env: Any) -> float:
    """The torso root's z of a MuJoCo env (wrappers allowed): `env.unwrapped.data.qpos[2]`."""
    return float(env.unwrapped.data.qpos[2])
