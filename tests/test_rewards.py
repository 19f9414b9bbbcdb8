"""The proxy reward R(theta) against gymnasium's own reward, on every task."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from autorl.rl.algorithms import ALGORITHMS, hand_tuned_hyperparameters, hyperparameter_space
from autorl.rl.rewards import ReweightedReward, make_env
from autorl.rl.tasks import (
    TASKS,
    Diverged,
    InvalidConfig,
    get_task,
    reward_space,
    standard_weights,
)

STEPS = 300

# The info keys of each component, written out from gymnasium 1.x's source independently of the
# registry, so that a wrong entry there fails here. None: Standup's constant +1.
EXPECTED_KEYS: dict[str, dict[str, str | None]] = {
    "Ant-v5": {
        "achievement": "reward_forward",
        "cost": "reward_ctrl",
        "impact": "reward_contact",
        "survival": "reward_survive",
    },
    "Walker2d-v5": {
        "achievement": "reward_forward",
        "cost": "reward_ctrl",
        "survival": "reward_survive",
    },
    "HumanoidStandup-v5": {
        "achievement": "reward_linup",
        "cost": "reward_quadctrl",
        "impact": "reward_impact",
        "survival": None,
    },
    "Humanoid-v5": {
        "achievement": "reward_forward",
        "cost": "reward_ctrl",
        "impact": "reward_contact",
        "survival": "reward_survive",
    },
    "Hopper-v5": {
        "achievement": "reward_forward",
        "cost": "reward_ctrl",
        "survival": "reward_survive",
    },
    "HalfCheetah-v5": {"achievement": "reward_forward", "cost": "reward_ctrl"},
    "Swimmer-v5": {"achievement": "reward_forward", "cost": "reward_ctrl"},
}


def _expected(info: dict, keys: dict[str, str | None], weights: dict[str, float]) -> float:
    return sum(w * (1.0 if keys[n] is None else float(info[keys[n]])) for n, w in weights.items())


def _twin_rollout(env_id: str, weights: dict[str, float], seed: int = 0):
    """Step a raw env and a re-weighted one with the same seed and actions; yield both steps."""
    raw, wrapped = gym.make(env_id), make_env(env_id, weights)
    rng = np.random.default_rng(seed)
    raw.reset(seed=seed)
    wrapped.reset(seed=seed)
    try:
        for _ in range(STEPS):
            assert isinstance(raw.action_space, gym.spaces.Box)
            action = rng.uniform(raw.action_space.low, raw.action_space.high)
            a = raw.step(action)
            b = wrapped.step(action)
            yield a, b
            if a[2] or a[3]:
                raw.reset()
                wrapped.reset()
    finally:
        raw.close()
        wrapped.close()


def test_registry_matches_the_independent_key_table() -> None:
    assert set(TASKS) == set(EXPECTED_KEYS)
    for env_id, keys in EXPECTED_KEYS.items():
        task = get_task(env_id)
        assert {c.name: c.info_key for c in task.components} == keys
    assert get_task("HumanoidStandup-v5").objective == "height"
    assert {get_task(t).objective for t in TASKS if t != "HumanoidStandup-v5"} == {"distance"}


@pytest.mark.parametrize("env_id", sorted(TASKS))
def test_unit_weights_reproduce_the_standard_reward(env_id: str) -> None:
    for (_, r_raw, term_raw, _, _), (_, r, term, _, info) in _twin_rollout(
        env_id, standard_weights(env_id)
    ):
        assert r == pytest.approx(float(r_raw), abs=1e-9)
        assert info["standard_reward"] == float(r_raw)
        assert term == term_raw


@pytest.mark.parametrize("env_id", sorted(TASKS))
def test_other_weights_give_the_weighted_sum(env_id: str) -> None:
    names = get_task(env_id).component_names
    weights = dict(zip(names, (0.3, 2.5, 7.0, 0.0), strict=False))
    keys = EXPECTED_KEYS[env_id]
    n_differ = 0
    for (_, r_raw, *_), (_, r, _, _, info) in _twin_rollout(env_id, weights, seed=1):
        assert r == pytest.approx(_expected(info, keys, weights), rel=1e-12, abs=1e-12)
        assert set(info["components"]) == set(names)
        n_differ += abs(r - float(r_raw)) > 1e-6
    assert n_differ > STEPS // 2


def test_standup_height_weight_changes_the_reward() -> None:
    """gymnasium ignores uph_cost_weight; the wrapper's achievement weight must not be ignored."""
    weights = {"achievement": 0.5, "cost": 1.0, "impact": 1.0, "survival": 1.0}
    for (_, r_raw, *_), (_, r, _, _, info) in _twin_rollout("HumanoidStandup-v5", weights):
        linup = float(info["reward_linup"])
        assert linup > 1.0  # the torso is ~0.1 m up even lying down: 0.1 / 0.003 s
        assert r == pytest.approx(float(r_raw) - 0.5 * linup, abs=1e-9)


def test_standup_survival_is_the_constant_one() -> None:
    weights = {"achievement": 1.0, "cost": 1.0, "impact": 1.0, "survival": 3.0}
    for (_, r_raw, *_), (_, r, *_) in _twin_rollout("HumanoidStandup-v5", weights):
        assert r == pytest.approx(float(r_raw) + 2.0, abs=1e-9)


def test_an_overflowing_weight_diverges() -> None:
    env = make_env(
        "HumanoidStandup-v5", {**standard_weights("HumanoidStandup-v5"), "achievement": 1e308}
    )
    env.reset(seed=0)
    env.action_space.seed(0)
    with pytest.raises(Diverged, match="not a finite float32"):
        env.step(env.action_space.sample())
    env.close()


def test_wrapper_rejects_wrong_weight_names() -> None:
    with pytest.raises(ValueError, match="exactly"):
        ReweightedReward(gym.make("Walker2d-v5"), {"achievement": 1.0})


def test_cost_component_is_a_penalty() -> None:
    for _, (_, _, _, _, info) in _twin_rollout("Ant-v5", standard_weights("Ant-v5")):
        assert info["components"]["cost"] < 0
        assert info["components"]["impact"] <= 0


@pytest.mark.parametrize("env_id", sorted(TASKS))
def test_reward_boxes_contain_the_hand_tuned_reward(env_id: str) -> None:
    for box in ("default", "paper"):
        space = reward_space(env_id, box)
        assert [p["name"] for p in space] == get_task(env_id).component_names
        for p in space:
            assert p["type"] == "float" and p["min"] <= 1.0 <= p["max"]
            if p.get("scale") == "log":
                assert p["min"] > 0
    assert all(p["min"] == 0.0 and p["max"] == 1.0 for p in reward_space(env_id, "paper"))


@pytest.mark.parametrize("algorithm", sorted(ALGORITHMS))
def test_hyperparameter_spaces_contain_the_hand_tuned_values(algorithm: str) -> None:
    hand = hand_tuned_hyperparameters(algorithm)
    for p in hyperparameter_space(algorithm):
        assert p["min"] <= hand[p["name"]] <= p["max"], p
        assert p["type"] in ("float", "int")
        if p["type"] == "int":
            assert isinstance(hand[p["name"]], int)


def test_unknown_names_are_invalid() -> None:
    with pytest.raises(InvalidConfig, match="unknown task"):
        get_task("CartPole-v1")
    with pytest.raises(InvalidConfig, match="unknown box"):
        reward_space("Ant-v5", "huge")
    with pytest.raises(InvalidConfig, match="unknown algorithm"):
        hyperparameter_space("dqn")


def test_components_sum_to_the_reward_under_random_actions() -> None:
    """The registry's completeness check, as the wrapper runs it, holds on a long rollout."""
    env = make_env("Humanoid-v5", standard_weights("Humanoid-v5"))
    env.reset(seed=3)
    env.action_space.seed(3)
    for _ in range(200):
        _, r, term, trunc, info = env.step(env.action_space.sample())
        assert math.fsum(info["components"].values()) == pytest.approx(r, abs=1e-9)
        if term or trunc:
            env.reset()
    env.close()
