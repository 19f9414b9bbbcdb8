"""The task registry: each task's reward components, task objective and search spaces.

Dependency-free on purpose (no numpy, torch, gymnasium or SB3): the CLI imports it to build
study definitions on machines that have only the client installed. The worker's own errors live
here for the same reason, so that every module of the worker, light or heavy, can raise them.

Components are the paper's four (Table 2): achievement, cost, impact, survival. Each is read from
one key of the step's `info` *as gymnasium reports it*, i.e. already multiplied by the env's own
default weight and signed (costs are <= 0), so that the proxy reward

    R(theta) = sum_k theta_k * component_k

with every theta_k = 1 is exactly the env's standard reward. theta is a multiplier on the
hand-tuned weight, not the weight itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

ObjectiveKind = Literal["distance", "height"]
Box = Literal["default", "paper"]

BOXES: tuple[str, ...] = ("default", "paper")
COMPONENT_NAMES: tuple[str, ...] = ("achievement", "cost", "impact", "survival")


class InvalidConfig(ValueError):
    """A study config, or a trial's parameters, that the worker cannot run."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class Diverged(ArithmeticError):
    """Training produced NaN/inf (losses, actions, observations, rewards or weights).

    The worker completes such a trial as infeasible, with `reason` as the infeasible reason.
    """

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class Box1D:
    """One multiplier's search range, in the wire format's terms."""

    min: float
    max: float
    scale: Literal["linear", "log"] = "linear"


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
    env_id: str
    components: tuple[Component, ...]
    objective: ObjectiveKind
    max_episode_steps: int = 1000
    in_paper: bool = False

    @property
    def component_names(self) -> list[str]:
        return [c.name for c in self.components]

    def component(self, name: str) -> Component:
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(name)


def _forward(what: str = "forward velocity (info reward_forward)") -> Component:
    return Component("achievement", "reward_forward", what, ACHIEVEMENT_BOX)


def _ctrl(key: str = "reward_ctrl") -> Component:
    return Component("cost", key, f"control cost (info {key}, <= 0)", PENALTY_BOX)


def _contact(key: str, what: str) -> Component:
    return Component("impact", key, f"{what} (info {key}, <= 0)", PENALTY_BOX)


def _alive() -> Component:
    return Component(
        "survival", "reward_survive", "alive bonus (info reward_survive)", SURVIVAL_BOX
    )


TASKS: dict[str, Task] = {
    t.env_id: t
    for t in (
        Task(
            "Ant-v5",
            (_forward(), _ctrl(), _contact("reward_contact", "contact cost"), _alive()),
            "distance",
            in_paper=True,
        ),
        Task("Walker2d-v5", (_forward(), _ctrl(), _alive()), "distance", in_paper=True),
        Task(
            "HumanoidStandup-v5",
            (
                Component(
                    "achievement",
                    "reward_linup",
                    "height rate qpos[2] / timestep (info reward_linup)",
                    ACHIEVEMENT_BOX,
                ),
                _ctrl("reward_quadctrl"),
                _contact("reward_impact", "quadratic impact cost"),
                # gymnasium adds +1 per step and reports it under no info key.
                Component("survival", None, "constant +1 per step", SURVIVAL_BOX, 1.0),
            ),
            "height",
            in_paper=True,
        ),
        Task(
            "Humanoid-v5",
            (
                _forward("centre-of-mass forward velocity (info reward_forward)"),
                _ctrl(),
                _contact("reward_contact", "contact cost"),
                _alive(),
            ),
            "distance",
            in_paper=True,
        ),
        Task("Hopper-v5", (_forward(), _ctrl(), _alive()), "distance"),
        Task("HalfCheetah-v5", (_forward(), _ctrl()), "distance"),
        Task("Swimmer-v5", (_forward(), _ctrl()), "distance"),
    )
}


def get_task(env_id: str) -> Task:
    task = TASKS.get(env_id) if isinstance(env_id, str) else None
    if task is None:
        raise InvalidConfig(f"unknown task {env_id!r}; known tasks: {sorted(TASKS)}")
    return task


def standard_weights(env_id: str) -> dict[str, float]:
    """The multipliers that reproduce the hand-tuned (standard) reward: all 1."""
    return dict.fromkeys(get_task(env_id).component_names, 1.0)


def reward_space(env_id: str, box: str = "default") -> list[dict[str, Any]]:
    """The reward-multiplier search space of a task, in the wire format."""
    if box not in BOXES:
        raise InvalidConfig(f"unknown box {box!r}; use one of {list(BOXES)}")
    out = []
    for c in get_task(env_id).components:
        b = PAPER_BOX if box == "paper" else c.box
        spec: dict[str, Any] = {"name": c.name, "type": "float", "min": b.min, "max": b.max}
        if b.scale == "log":
            spec["scale"] = "log"
        out.append(spec)
    return out
