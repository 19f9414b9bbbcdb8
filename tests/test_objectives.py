"""Task objectives on scripted episodes (hand-built infos: these test the arithmetic), and one
live check that the torso height read from qpos agrees with gymnasium's info."""

from __future__ import annotations

import math

import gymnasium as gym
import pytest
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

from autorl.rl.objectives import (
    HEIGHT_OBJECTIVE,
    EpisodeOutcome,
    EpisodeRecorder,
    score_episode,
    summarize,
    torso_height,
)


def _steps(xs: list[float], rewards: list[float]) -> list[tuple[dict, float]]:
    return [({"x_position": x}, r) for x, r in zip(xs, rewards, strict=True)]


def test_distance_is_final_minus_reset_position() -> None:
    # The walker wobbles back and forth: only where it ends up counts, not the path length and
    # not where it got furthest.
    out = score_episode("distance", {"x_position": 0.5}, _steps([1.0, 3.0, 2.0, 2.75], [1] * 4))
    assert out.task_objective == pytest.approx(2.25)
    assert out.length == 4
    assert out.standard_return == pytest.approx(4.0)


def test_distance_backwards_is_negative() -> None:
    out = score_episode("distance", {"x_position": 0.0}, _steps([-0.5, -1.5], [0.2, -0.7]))
    assert out.task_objective == pytest.approx(-1.5)
    assert out.standard_return == pytest.approx(-0.5)


def test_an_episode_with_no_steps_scores_zero() -> None:
    out = score_episode("distance", {"x_position": 4.0}, [])
    assert (out.task_objective, out.length, out.standard_return) == (0.0, 0, 0.0)


def test_height_final_and_max() -> None:
    heights = [0.105, 0.3, 0.9, 0.6, 0.7]  # reset, then one per step
    out = score_episode(
        "height", {"x_position": 0.0}, _steps([0.0, 0.1, 0.1, 0.2], [30, 60, 40, 45]), heights
    )
    assert out.extras["height_final"] == pytest.approx(0.7)
    assert out.extras["height_max"] == pytest.approx(0.9)
    assert HEIGHT_OBJECTIVE == "final"
    assert out.task_objective == pytest.approx(0.7)
    assert out.standard_return == pytest.approx(175.0)


def test_height_objective_needs_heights() -> None:
    rec = EpisodeRecorder("height")
    with pytest.raises(ValueError, match="height"):
        rec.reset({"x_position": 0.0})
    rec.reset({"x_position": 0.0}, 0.1)
    with pytest.raises(ValueError, match="height"):
        rec.step({"x_position": 0.0}, 1.0)


def test_recorder_is_reusable_across_episodes() -> None:
    rec = EpisodeRecorder("distance")
    rec.reset({"x_position": 10.0})
    rec.step({"x_position": 12.0}, 1.0)
    first = rec.outcome()
    rec.reset({"x_position": -3.0})
    rec.step({"x_position": -2.0}, 5.0)
    rec.step({"x_position": -1.0}, 5.0)
    second = rec.outcome()
    assert (first.task_objective, first.length, first.standard_return) == (2.0, 1, 1.0)
    assert (second.task_objective, second.length, second.standard_return) == (2.0, 2, 10.0)


def test_recorder_needs_a_reset_first() -> None:
    with pytest.raises(RuntimeError):
        EpisodeRecorder("distance").step({"x_position": 1.0}, 0.0)


def test_summarize_reports_both_objectives_and_picks_fitness() -> None:
    outs = [
        EpisodeOutcome(length=100, standard_return=50.0, task_objective=1.0),
        EpisodeOutcome(length=300, standard_return=150.0, task_objective=3.0),
    ]
    task = summarize(outs, "task")
    assert task["task_objective_mean"] == pytest.approx(2.0)
    assert task["task_objective_std"] == pytest.approx(1.0)  # population std over episodes
    assert task["standard_return_mean"] == pytest.approx(100.0)
    assert task["standard_return_std"] == pytest.approx(50.0)
    assert task["episode_length_mean"] == pytest.approx(200.0)
    assert task["fitness"] == task["task_objective_mean"]
    standard = summarize(outs, "standard")
    assert standard["fitness"] == standard["standard_return_mean"]
    assert "height_final_mean" not in task


def test_summarize_height_task() -> None:
    outs = [
        EpisodeOutcome(1000, 1e5, 0.5, {"height_final": 0.5, "height_max": 0.8}),
        EpisodeOutcome(1000, 2e5, 0.7, {"height_final": 0.7, "height_max": 1.2}),
    ]
    m = summarize(outs, "task")
    assert m["fitness"] == pytest.approx(0.6)
    assert m["height_final_mean"] == pytest.approx(0.6)
    assert m["height_max_mean"] == pytest.approx(1.0)
    assert m["height_max_std"] == pytest.approx(0.2)
    assert all(math.isfinite(v) for v in m.values())


def test_summarize_one_episode_has_zero_std() -> None:
    m = summarize([EpisodeOutcome(5, 1.0, 2.0)], "task")
    assert m["task_objective_std"] == 0.0


def test_summarize_rejects_nothing_and_unknown_objectives() -> None:
    with pytest.raises(ValueError):
        summarize([], "task")
    with pytest.raises(ValueError):
        summarize([EpisodeOutcome(1, 0.0, 0.0)], "speed")


def test_live_torso_height_matches_info_and_starts_lying_down() -> None:
    env = gym.make("HumanoidStandup-v5")
    _, info = env.reset(seed=0)
    assert isinstance(env.unwrapped, MujocoEnv)
    z0 = env.unwrapped.init_qpos[2]
    assert z0 == pytest.approx(0.105)
    assert torso_height(env) == pytest.approx(info["z_distance_from_origin"] + z0, abs=1e-12)
    env.action_space.seed(0)
    for _ in range(20):
        _, _, _, _, info = env.step(env.action_space.sample())
        assert torso_height(env) == pytest.approx(info["z_distance_from_origin"] + z0, abs=1e-12)
    env.close()


def test_live_distance_uses_x_position_not_velocity() -> None:
    """On Humanoid, sum(x_velocity * dt) (centre of mass) differs from the torso's displacement."""
    env = gym.make("Humanoid-v5")
    _, info = env.reset(seed=0)
    env.action_space.seed(0)
    x0 = info["x_position"]
    rec = EpisodeRecorder("distance")
    rec.reset(info)
    integrated = 0.0
    assert isinstance(env.unwrapped, MujocoEnv)
    for _ in range(15):
        _, r, term, trunc, info = env.step(env.action_space.sample())
        rec.step(info, float(r))
        integrated += info["x_velocity"] * env.unwrapped.dt
        if term or trunc:
            break
    distance = rec.outcome().task_objective
    assert distance == info["x_position"] - x0
    assert abs(distance - integrated) > 1e-4
    env.close()
