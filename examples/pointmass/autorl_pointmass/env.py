"""A point mass on a plane pushed towards a target: cheap to simulate (a few numpy operations
per step), with a reward that is a sum of hand-weighted terms, each reported in `info`:

    reward = reward_distance + reward_ctrl + reward_bonus
    reward_distance = -distance_weight * |position - target|        (<= 0)
    reward_ctrl     = -ctrl_weight * |action|^2                      (<= 0, a cost)
    reward_bonus    = bonus * (|position - target| < radius)         (>= 0)

The action is a force; damping makes the speed settle at about the action within a few steps,
so that PPO learns to reach the target in some 30k steps. Which weights make an agent reach it
best is the question autorl answers.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

MAX_SPEED = 10.0


class PointMassReach(gym.Env[np.ndarray, np.ndarray]):
    metadata = {"render_modes": []}

    def __init__(
        self,
        distance_weight: float = 1.0,
        ctrl_weight: float = 0.1,
        bonus: float = 1.0,
        radius: float = 0.1,
        dt: float = 0.05,
        damping: float = 4.0,
    ) -> None:
        self.distance_weight, self.ctrl_weight, self.bonus = distance_weight, ctrl_weight, bonus
        self.radius, self.dt, self.damping = radius, dt, damping
        # Observation: position (in the 4 x 4 arena), velocity, target - position.
        high = np.array([2.0, 2.0, MAX_SPEED, MAX_SPEED, 4.0, 4.0], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._pos = np.zeros(2)
        self._vel = np.zeros(2)
        self._target = np.zeros(2)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._pos = self.np_random.uniform(-1.0, 1.0, size=2)
        self._vel = np.zeros(2)
        self._target = self.np_random.uniform(-1.0, 1.0, size=2)
        return self._obs(), {"distance": self._distance()}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self._vel = (1.0 - self.damping * self.dt) * self._vel + self.dt * 4.0 * a
        self._vel = np.clip(self._vel, -MAX_SPEED, MAX_SPEED)
        self._pos = np.clip(self._pos + self.dt * self._vel, -2.0, 2.0)
        distance = self._distance()
        info = {
            "reward_distance": -self.distance_weight * distance,
            "reward_ctrl": -self.ctrl_weight * float(np.sum(a * a)),
            "reward_bonus": self.bonus if distance < self.radius else 0.0,
            "distance": distance,
        }
        reward = info["reward_distance"] + info["reward_ctrl"] + info["reward_bonus"]
        return self._obs(), reward, False, False, info

    def _distance(self) -> float:
        return float(np.linalg.norm(self._pos - self._target))

    def _obs(self) -> np.ndarray:
        return np.concatenate([self._pos, self._vel, self._target - self._pos]).astype(np.float32)
