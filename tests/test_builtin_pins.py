"""The built-in tasks train exactly as they did before any env could be declared (issue 19).

A long experiment runs on the code from before (a2baad5) and its results must stay comparable,
so for the seven built-in tasks the proxy reward, the env it is computed on and the metrics of
a trained policy are pinned, two ways:

- against a frozen copy of that code's reward wrapper, run here beside today's env on the same
  actions: the same observations, rewards, terminations and components, bit for bit, on every
  task. This holds on any machine;
- against the metrics of a tiny run recorded with that code (hex floats): Hopper PPO with
  re-weighted components, its learning curve and final evaluation. Floating-point results of
  torch and MuJoCo differ between processors and builds, so this part runs only where the
  numeric fingerprint of the machine the pins were recorded on is the same (tests/data/
  builtin_pins.json is written by this module's `record()`, run on the old code:
  `python -c "import test_builtin_pins as t; t.record()"` from tests/).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import platform
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import pytest
import stable_baselines3
import torch
from test_rewards import EXPECTED_KEYS

from autorl.rl.rewards import make_env
from autorl.rl.tasks import TASKS
from autorl.worker.training import train

PINS = Path(__file__).parent / "data" / "builtin_pins.json"


class TodaysReweightedReward(gym.Wrapper):
    """rl/rewards.py's wrapper as it was at a2baad5 (the registry's terms written out)."""

    def __init__(self, env: gym.Env, weights: dict[str, float], keys: dict[str, str | None]):
        super().__init__(env)
        self.weights = {n: float(weights[n]) for n in keys}
        self._terms = tuple(
            (name, key, 1.0 if key is None else 0.0, self.weights[name])
            for name, key in keys.items()
        )

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        standard = float(reward)
        components: dict[str, float] = {}
        total = 0.0
        for name, key, constant, weight in self._terms:
            value = constant if key is None else float(info[key])
            components[name] = value
            total += weight * value
        info["standard_reward"] = standard
        info["components"] = components
        return obs, total, terminated, truncated, info


@pytest.mark.parametrize("env_id", sorted(TASKS))
def test_the_reward_stream_is_the_one_before_env_declarations(env_id: str) -> None:
    keys = EXPECTED_KEYS[env_id]
    weights = dict(zip(keys, (0.3, 2.5, 7.0, 0.0), strict=False))
    today, before = (
        make_env(env_id, weights),
        TodaysReweightedReward(gym.make(env_id), weights, keys),
    )
    rng = np.random.default_rng(11)
    space = before.action_space
    assert isinstance(space, gym.spaces.Box)
    for env in (today, before):
        env.reset(seed=11)
    try:
        for _ in range(150):
            action = rng.uniform(space.low, space.high)
            a, b = today.step(action), before.step(action)
            assert np.array_equal(a[0], b[0])
            assert a[1:4] == b[1:4]  # reward (exact), terminated, truncated
            assert a[4]["components"] == b[4]["components"]
            assert a[4]["standard_reward"] == b[4]["standard_reward"]
            if a[2] or a[3]:
                today.reset()
                before.reset()
    finally:
        today.close()
        before.close()


def _config(task: str, algorithm: str, **kw: Any) -> dict[str, Any]:
    return {
        "task": task,
        "algorithm": algorithm,
        "search": "reward",
        "objective": "task",
        "eval_episodes": 2,
        "eval_interval": 128,
        "curve_episodes": 1,
        "seed": 7,
        **kw,
    }


RUNS: dict[str, tuple[dict[str, Any], dict[str, float]]] = {
    "hopper-ppo": (
        _config(
            "Hopper-v5",
            "ppo",
            train_steps=256,
            hyperparameters={"n_steps": 16, "batch_size": 64},
        ),
        {"achievement": 1.5, "cost": 0.1, "survival": 0.5},
    ),
}


def fingerprint() -> str:
    """The versions and a few results of torch and MuJoCo arithmetic on this machine: where
    they match the recording machine's, the same code gives the same bits."""
    torch.manual_seed(0)
    a = torch.randn(64, 64)
    env = gym.make("Hopper-v5")
    env.reset(seed=0)
    for _ in range(20):
        env.step(np.full(3, 0.5))
    qpos = env.unwrapped.data.qpos.copy()  # type: ignore[attr-defined]
    env.close()
    parts = [
        platform.machine(),
        torch.__version__,
        importlib.metadata.version("mujoco"),
        gym.__version__,
        stable_baselines3.__version__,
        np.__version__,
        float((a @ a).sum()).hex(),
        float(torch.tanh(a).sum()).hex(),
        qpos.tobytes().hex(),
    ]
    return hashlib.sha256("|".join(parts).encode()).hexdigest()[:16]


def _run(name: str) -> dict[str, Any]:
    config, weights = RUNS[name]
    result = train(config, weights, seed=12345)
    skip = ("_time_s", "per_second")
    return {
        "metrics": {k: v.hex() for k, v in sorted(result.metrics.items()) if not k.endswith(skip)},
        "curve": [[n, {k: v.hex() for k, v in sorted(p.items())}] for n, p in result.curve],
    }


def record() -> None:
    """Write the pins (run on the code whose results they pin)."""
    pins = {"fingerprint": fingerprint(), "runs": {name: _run(name) for name in RUNS}}
    PINS.write_text(json.dumps(pins, indent=1, sort_keys=True) + "\n")


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(RUNS))
def test_tiny_runs_give_the_metrics_pinned_before_env_declarations(name: str) -> None:
    pins = json.loads(PINS.read_text())
    if fingerprint() != pins["fingerprint"]:
        pytest.skip("the pins were recorded on a machine whose torch/MuJoCo arithmetic differs")
    assert _run(name) == pins["runs"][name]
