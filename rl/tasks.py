"""The task registry: each built-in task's reward components, task objective and search spaces.

Dependency-free on purpose (no numpy, torch, gymnasium or SB3): the CLI imports it to build
study definitions on machines that have only the client installed.

The built-in tasks are declared exactly as a user declares an env of their own (rl/envs.py:
an `EnvSpec` resolved into a `Task`), so that there is one code path. Their components are the
paper's four (Table 2): achievement, cost, impact, survival. Each is read from one key of the
step's `info` *as gymnasium reports it*, i.e. already multiplied by the env's own default weight
and signed (costs are <= 0), so that the proxy reward

    R(theta) = sum_k theta_k * component_k

with every theta_k = 1 is exactly the env's standard reward. theta is a multiplier on the
hand-tuned weight, not the weight itself. They are declared complete: the worker checks every
step that the components add up to gymnasium's reward.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

from pydantic import ValidationError

# Re-exported (`as`): the worker's modules import the errors and the task's parts from here.
from .envs import RESIDUAL as RESIDUAL
from .envs import Box1D as Box1D
from .envs import Component as Component
from .envs import EnvSpec, Task
from .errors import Diverged as Diverged
from .errors import InvalidConfig

ObjectiveKind = Literal["distance", "height"]
Box = Literal["default", "paper"]

BOXES: tuple[str, ...] = ("default", "paper")

# Why these ranges (multipliers of gymnasium's hand-tuned weights; all contain 1):
# - achievement, survival: linear [0, 2]. The forward/height term and the alive bonus are of the
#   same order per step on every task, so the relative weight is what matters; 0 switches a term
#   off (the paper's tuned survival weights were often ~0.01-0.05, Tables 6-7) and 2 doubles it.
# - cost, impact: log [0.01, 100]. Penalties whose hand-tuned weight may be far off: under random
#   actions Walker's control cost is ~0.2% of its alive bonus per step, Humanoid's ~2%, Ant's
#   ~130% (measured). A [0, 2] box could never make Walker's or Humanoid's cost matter, nor cut
#   Ant's by more than half; a log box spends equal effort on each decade, with 1 in the middle.
#   The low end 0.01 is "practically off".
ACHIEVEMENT_BOX = Box1D(0.0, 2.0)
SURVIVAL_BOX = Box1D(0.0, 2.0)
PENALTY_BOX = Box1D(0.01, 100.0, "log")
# The paper's box (Section 4 and Tables 6-7: every tuned weight lies in [0, 1]); the hand-tuned
# reward is its corner.
PAPER_BOX = Box1D(0.0, 1.0)


def _term(key: str | None, description: str, box: Box1D, constant: float = 0.0) -> dict[str, Any]:
    """One component as an [env] table writes it."""
    out: dict[str, Any] = {"description": description, "min": box.min, "max": box.max}
    out["scale"] = box.scale
    return {**out, **({"key": key} if key is not None else {"constant": constant})}


def _forward(what: str = "forward velocity (info reward_forward)") -> dict[str, Any]:
    return _term("reward_forward", what, ACHIEVEMENT_BOX)


def _ctrl(key: str = "reward_ctrl") -> dict[str, Any]:
    return _term(key, f"control cost (info {key}, <= 0)", PENALTY_BOX)


def _contact(key: str, what: str) -> dict[str, Any]:
    return _term(key, f"{what} (info {key}, <= 0)", PENALTY_BOX)


def _alive() -> dict[str, Any]:
    return _term("reward_survive", "alive bonus (info reward_survive)", SURVIVAL_BOX)


def _builtin(env_id: str, objective: str, in_paper: bool = False, **components: Any) -> Task:
    spec = EnvSpec.model_validate(
        {"components": components, "objective": objective, "complete": True}
    )
    return Task.from_spec(env_id, spec, in_paper=in_paper, builtin=True)


TASKS: dict[str, Task] = {
    t.env_id: t
    for t in (
        _builtin(
            "Ant-v5",
            "distance",
            True,
            achievement=_forward(),
            cost=_ctrl(),
            impact=_contact("reward_contact", "contact cost"),
            survival=_alive(),
        ),
        _builtin(
            "Walker2d-v5", "distance", True, achievement=_forward(), cost=_ctrl(), survival=_alive()
        ),
        _builtin(
            "HumanoidStandup-v5",
            "height",
            True,
            achievement=_term(
                "reward_linup",
                "height rate qpos[2] / timestep (info reward_linup)",
                ACHIEVEMENT_BOX,
            ),
            cost=_ctrl("reward_quadctrl"),
            impact=_contact("reward_impact", "quadratic impact cost"),
            # gymnasium adds +1 per step and reports it under no info key.
            survival=_term(None, "constant +1 per step", SURVIVAL_BOX, 1.0),
        ),
        _builtin(
            "Humanoid-v5",
            "distance",
            True,
            achievement=_forward("centre-of-mass forward velocity (info reward_forward)"),
            cost=_ctrl(),
            impact=_contact("reward_contact", "contact cost"),
            survival=_alive(),
        ),
        _builtin("Hopper-v5", "distance", achievement=_forward(), cost=_ctrl(), survival=_alive()),
        _builtin("HalfCheetah-v5", "distance", achievement=_forward(), cost=_ctrl()),
        _builtin("Swimmer-v5", "distance", achievement=_forward(), cost=_ctrl()),
    )
}


def get_task(env_id: str) -> Task:
    """A built-in task by its env id; any other env is declared with an EnvSpec (resolve_task)."""
    task = TASKS.get(env_id) if isinstance(env_id, str) else None
    if task is None:
        raise InvalidConfig(
            f"unknown task {env_id!r}: not one of the built-in tasks {sorted(TASKS)}; declare its "
            "reward terms (an [env] table with components, or --component NAME=INFO_KEY; "
            f"`autorl task check {env_id}` proposes them)"
        )
    return task


def resolve_task(env_id: str, env: EnvSpec | Mapping[str, Any] | None = None) -> Task:
    """The task a study trains on: `env_id` with its declaration `env`, or the built-in task of
    that id when there is none."""
    if env is None:
        return get_task(env_id)
    if not isinstance(env, EnvSpec):
        try:
            env = EnvSpec.model_validate(env)
        except ValidationError as exc:
            from .spec import explain  # spec.py imports this module

            raise InvalidConfig(explain(exc, prefix="env", model=EnvSpec)) from None
    return Task.from_spec(env_id, env)


def _task(task: Task | str) -> Task:
    return task if isinstance(task, Task) else get_task(task)


def standard_weights(task: Task | str) -> dict[str, float]:
    """The multipliers that reproduce the hand-tuned (standard) reward: all 1."""
    return dict.fromkeys(_task(task).component_names, 1.0)


def reward_space(task: Task | str, box: str = "default") -> list[dict[str, Any]]:
    """The reward-multiplier search space of a task, in the wire format."""
    if box not in BOXES:
        raise InvalidConfig(f"unknown box {box!r}; use one of {list(BOXES)}")
    out = []
    for c in _task(task).components:
        b = PAPER_BOX if box == "paper" else c.box
        spec: dict[str, Any] = {"name": c.name, "type": "float", "min": b.min, "max": b.max}
        if b.scale == "log":
            spec["scale"] = "log"
        out.append(spec)
    return out
