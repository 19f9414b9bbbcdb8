"""The proxy reward R(theta): the task's standard reward components re-weighted by theta.

theta multiplies each component as gymnasium reports it in the step's `info` (already weighted by
the env's hand-tuned default and signed), so theta = 1 for every component is the standard
reward. Weights are applied here and never through env kwargs: HumanoidStandup-v5 accepts
`uph_cost_weight` but never applies it (REFERENCE section 2).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, SupportsFloat

import gymnasium as gym

from .tasks import Diverged, Task, get_task

__all__ = ["ReweightedReward", "make_env"]

# SB3 stores rewards as float32; a finite float64 beyond this would become inf in the buffer.
FLOAT32_MAX = 3.4028234663852886e38
# The components must add up to gymnasium's reward; a gap larger than this means the registry's
# info keys no longer match the installed gymnasium (a renamed or added term).
_SUM_TOLERANCE = 1e-6


class ReweightedReward(gym.Wrapper):
    """Replace the reward by sum_k theta_k * component_k, read from each step's info.

    Adds to `info`: `standard_reward` (the env's own reward, whatever theta is) and `components`
    (name -> signed value of each component this step). Raises Diverged when the proxy reward is
    not finite or does not fit a float32.
    """

    def __init__(
        self, env: gym.Env, weights: Mapping[str, float], task: Task | None = None
    ) -> None:
        super().__init__(env)
        self.task = task if task is not None else get_task(env.spec.id if env.spec else "")
        names = self.task.component_names
        if sorted(weights) != sorted(names):
            raise ValueError(f"weights for {self.task.env_id} must be exactly {names}")
        self.weights = {n: float(weights[n]) for n in names}
        self._terms = tuple(
            (c.name, c.info_key, c.constant, self.weights[c.name]) for c in self.task.components
        )

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        standard = float(reward)
        components: dict[str, float] = {}
        total = 0.0
        for name, key, constant, weight in self._terms:
            # float() first: numpy scalars would warn on overflow, Python floats give inf.
            value = constant if key is None else float(info[key])
            components[name] = value
            total += weight * value
        if abs(math.fsum(components.values()) - standard) > _SUM_TOLERANCE * (1 + abs(standard)):
            raise RuntimeError(
                f"{self.task.env_id}: the components {components} do not add up to the env's "
                f"reward {standard}; the task registry does not match this gymnasium"
            )
        if not abs(total) <= FLOAT32_MAX:  # also catches NaN
            raise Diverged(
                f"proxy reward {total} is not a finite float32 (weights {self.weights}, "
                f"components {components})"
            )
        info["standard_reward"] = standard
        info["components"] = components
        return obs, total, terminated, truncated, info


def make_env(
    env_id: str, weights: Mapping[str, float] | None = None, *, render_mode: str | None = None
) -> gym.Env:
    """The task's env with its default settings, reward re-weighted when `weights` is given."""
    task = get_task(env_id)
    env = gym.make(task.env_id, render_mode=render_mode)
    return env if weights is None else ReweightedReward(env, weights, task)
