"""The proxy reward R(theta): the task's reward components re-weighted by theta, and the env.

theta multiplies each component as the env reports it in the step's `info` (already weighted by
the env's hand-tuned default and signed), so theta = 1 for every component is the env's own
reward. Weights are applied here and never through env kwargs: HumanoidStandup-v5 accepts
`uph_cost_weight` but never applies it (REFERENCE section 2).

What the declared components leave out, residual = reward - sum_k component_k, is measured every
step. A task declared complete (every built-in task) must have residual ~0, and the reward is
sum_k theta_k * component_k; a step where it is not is an `IncompleteReward` naming the info
key that would account for it. A task not declared complete keeps the residual as a term of
weight 1: R = reward + sum_k (theta_k - 1) * component_k, which is exactly the env's reward at
theta = 1.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Mapping
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from .envs import RESIDUAL
from .tasks import Diverged, InvalidConfig, Task, get_task

__all__ = [
    "IncompleteReward",
    "ReweightedReward",
    "check_action_space",
    "import_packages",
    "make_env",
    "make_task_env",
]

# SB3 stores rewards as float32; a finite float64 beyond this would become inf in the buffer.
FLOAT32_MAX = 3.4028234663852886e38
# The components of a complete task must add up to the env's reward; a gap larger than this
# means a term is missing (or, for a built-in task, that the registry no longer matches the
# installed gymnasium: a renamed or added term).
SUM_TOLERANCE = 1e-6


class IncompleteReward(InvalidConfig):
    """A task declared complete whose components do not add up to the env's reward."""


def _tolerance(reward: float) -> float:
    return SUM_TOLERANCE * (1 + abs(reward))


def import_packages(task: Task) -> None:
    """Import the task's packages (they register its envs); InvalidConfig naming the one that
    fails, with why."""
    for name in task.packages:
        try:
            importlib.import_module(name)
        except Exception as exc:  # a missing package, or one whose import raises
            raise InvalidConfig(
                f"package {name!r} (for {task.env_id}) does not import: {type(exc).__name__}: {exc}"
            ) from exc


class GuardedEnv(gym.Wrapper):
    """What the env itself raises in reset or step becomes InvalidConfig (the trial is
    infeasible with the reason; the worker goes on). Numbers pass through untouched."""

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        try:
            return self.env.reset(**kwargs)
        except (InvalidConfig, Diverged, MemoryError):
            raise
        except Exception as exc:
            raise InvalidConfig(self._failed("reset", exc)) from exc

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        try:
            return self.env.step(action)
        except (InvalidConfig, Diverged, MemoryError):
            raise
        except Exception as exc:
            raise InvalidConfig(self._failed("step", exc)) from exc

    def _failed(self, where: str, exc: Exception) -> str:
        env_id = self.env.spec.id if self.env.spec else type(self.env.unwrapped).__name__
        return f"the env {env_id} raised in {where}: {type(exc).__name__}: {exc}"


def make_task_env(task: Task, *, render_mode: str | None = None, **extra: Any) -> gym.Env:
    """The task's env with its declared packages imported and `gymnasium.make` kwargs applied
    (`extra` adds more, e.g. a renderer's width), its own reward untouched."""
    import_packages(task)
    kwargs = {**task.kwargs, **extra}
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    try:
        env = gym.make(task.env_id, **kwargs)
    except (ImportError, OSError, MemoryError):
        if task.builtin:  # a broken install (MuJoCo missing): the worker's fault, not the trial's
            raise
        raise InvalidConfig(_cannot_make(task)) from None
    except Exception as exc:  # unknown id, bad kwargs, a constructor that raises
        raise InvalidConfig(f"{_cannot_make(task)}: {type(exc).__name__}: {exc}") from exc
    return GuardedEnv(env)


def _cannot_make(task: Task) -> str:
    packages = f" after importing {list(task.packages)}" if task.packages else ""
    return f"cannot make env {task.env_id!r}{packages}"


def check_action_space(env: gym.Env, task: Task) -> None:
    """autorl's algorithms train on continuous (Box) actions only."""
    if not isinstance(env.action_space, gym.spaces.Box):
        raise InvalidConfig(
            f"{task.env_id}'s action space is {env.action_space}: autorl trains on Box "
            "(continuous) action spaces only"
        )


class ReweightedReward(gym.Wrapper):
    """Replace the reward by R(theta), read from each step's info (see the module docstring).

    Adds to `info`: `standard_reward` (the env's own reward, whatever theta is) and `components`
    (name -> signed value of each component this step; with `residual` for a task not declared
    complete, so that they always add up to the standard reward). Raises Diverged when the proxy
    reward is not finite or does not fit a float32, InvalidConfig when a component's info key is
    missing, IncompleteReward when a complete task's components do not add up.
    """

    def __init__(
        self, env: gym.Env, weights: Mapping[str, float], task: Task | None = None
    ) -> None:
        super().__init__(env)
        self.task = task if task is not None else get_task(env.spec.id if env.spec else "")
        self.set_weights(weights)
        self._steps = 0

    def set_weights(self, weights: Mapping[str, float]) -> None:
        """θ from now on (a population study's exploit changes it mid-training)."""
        names = self.task.component_names
        if sorted(weights) != sorted(names):
            raise ValueError(f"weights for {self.task.env_id} must be exactly {names}")
        self.weights = {n: float(weights[n]) for n in names}
        self._terms = tuple(
            (c.name, c.info_key, c.constant, self.weights[c.name]) for c in self.task.components
        )

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._steps += 1
        standard = float(reward)
        components: dict[str, float] = {}
        total = 0.0
        for name, key, constant, weight in self._terms:
            # float() first: numpy scalars would warn on overflow, Python floats give inf.
            value = constant if key is None else self._read(info, name, key)
            components[name] = value
            total += weight * value
        residual = standard - math.fsum(components.values())
        if self.task.complete:
            if abs(residual) > _tolerance(standard):
                raise IncompleteReward(self._incomplete(standard, components, residual, info))
        else:
            # reward + sum (theta - 1) * c: exactly the env's reward at theta = 1.
            total = standard + sum((w - 1.0) * components[n] for n, _, _, w in self._terms)
            components[RESIDUAL] = residual
        if not abs(total) <= FLOAT32_MAX:  # also catches NaN
            raise Diverged(
                f"proxy reward {total} is not a finite float32 (weights {self.weights}, "
                f"components {components})"
            )
        info["standard_reward"] = standard
        info["components"] = components
        return obs, total, terminated, truncated, info

    def _read(self, info: Mapping[str, Any], name: str, key: str) -> float:
        try:
            return float(info[key])
        except KeyError:
            raise InvalidConfig(
                f"component {name!r} reads info key {key!r}, which {self.task.env_id}'s info "
                f"does not have at step {self._steps} (it has {_numeric_keys(info)}); "
                f"`autorl task check {self.task.env_id}` lists the keys it reports"
            ) from None
        except (TypeError, ValueError):
            raise InvalidConfig(
                f"component {name!r}: info[{key!r}] = {info[key]!r} is not a number"
            ) from None

    def _incomplete(
        self,
        standard: float,
        components: Mapping[str, float],
        residual: float,
        info: Mapping[str, Any],
    ) -> str:
        head = (
            f"{self.task.env_id}: the declared components do not add up to the env's reward "
            f"(declared complete): at step {self._steps} the reward is {standard:.6g}, the "
            f"components {dict(components)} sum to {standard - residual:.6g}, leaving "
            f"{residual:.6g}"
        )
        declared = set(self.task.info_keys)
        missing = [
            k
            for k, v in _numeric_items(info)
            if k not in declared and abs(v - residual) <= _tolerance(standard)
        ]
        if missing:
            return (
                f"{head}; the info key {missing[0]!r} (= {residual:.6g}) is not declared: add it "
                "to the components, or declare them not complete (complete = false) to keep "
                "what they leave out as the residual term"
            )
        return (
            f"{head}; no undeclared info key accounts for it (a constant per step? "
            f"`autorl task check {self.task.env_id}` proposes the components)"
        )


def is_scalar(value: Any) -> bool:
    """A number an info key can report a term with: a Python or numpy scalar (not a bool)."""
    if isinstance(value, (bool, np.bool_)):
        return False
    return isinstance(value, (int, float, np.number)) or (
        isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf"
    )


def _numeric_items(info: Mapping[str, Any]) -> list[tuple[str, float]]:
    return [(k, float(v)) for k, v in info.items() if isinstance(k, str) and is_scalar(v)]


def _numeric_keys(info: Mapping[str, Any]) -> list[str]:
    return sorted(k for k, _ in _numeric_items(info))


def make_env(
    task: Task | str, weights: Mapping[str, float] | None = None, *, render_mode: str | None = None
) -> gym.Env:
    """The task's env (a built-in task by its id, or a Task), reward re-weighted when `weights`
    is given."""
    task = task if isinstance(task, Task) else get_task(task)
    env = make_task_env(task, render_mode=render_mode)
    return env if weights is None else ReweightedReward(env, weights, task)
