"""Any gymnasium env as a task (rl/envs.py): declarations checked at creation, the proxy reward
on a user's env (examples/pointmass) and on Pusher-v5, the residual, the objectives, and what
the worker does with an env it cannot run. Real gymnasium envs, real (tiny) SB3 training."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from autorl.rl.envs import EnvSpec, requirements
from autorl.rl.objectives import Episode, EpisodeFunction, score_episode
from autorl.rl.rewards import IncompleteReward, ReweightedReward, make_env
from autorl.rl.spec import validate_config
from autorl.rl.studies import build_study_spec
from autorl.rl.tasks import InvalidConfig, reward_space, standard_weights
from autorl.worker.training import train

POINTMASS = Path(__file__).resolve().parents[1] / "examples" / "pointmass"
PM_ID = "PointMassReach-v0"
PM_ENV: dict[str, Any] = {
    "packages": ["autorl_pointmass"],
    "components": {"distance": "reward_distance", "ctrl": "reward_ctrl", "bonus": "reward_bonus"},
    "complete": True,
    "objective": {"function": "autorl_pointmass.objectives:final_closeness"},
}
PUSHER_ENV: dict[str, Any] = {
    "components": {
        "dist": "reward_dist",
        "ctrl": {"key": "reward_ctrl", "min": 0.01, "max": 100.0, "scale": "log"},
        "near": "reward_near",
    },
    "complete": True,
    "objective": {"info": "reward_dist", "reduce": "final"},
}


@pytest.fixture
def pointmass(monkeypatch: pytest.MonkeyPatch) -> None:
    """The example package importable in this process (workers get it through PYTHONPATH)."""
    monkeypatch.syspath_prepend(str(POINTMASS))


def spec(task: str, env: dict[str, Any] | None, **kw: Any) -> dict[str, Any]:
    args: dict[str, Any] = {
        "task": task,
        "algorithm": "ppo",
        "search": "reward",
        "objective": "task",
        "train_steps": 256,
        "eval_episodes": 2,
        "trials": 2,
        "parallel": 1,
        "env": env,
    }
    return build_study_spec(**{**args, **kw})[0]


# --- declarations: refused at creation, with the place of the problem -------------------------


@pytest.mark.parametrize(
    ("env", "match"),
    [
        ({"components": {}}, "env.components: .*at least 1"),
        ({"components": {"residual": "r"}}, "reserved for the residual"),
        ({"components": {"Ctrl": "a", "ctrl": "b"}}, "differ only in case"),
        ({"components": {"a": "reward_x", "b": "reward_x"}}, "both read info key 'reward_x'"),
        ({"components": {"a": {"key": "x", "constant": 1.0}}}, "either key .* or constant"),
        ({"components": {"a": {"key": "x", "min": 0.0}}}, "both min and max"),
        ({"components": {"a": {"key": "x", "min": 0, "max": 2, "scale": "log"}}}, "min > 0"),
        ({"components": {"a": True}}, "env.components.a"),
        ({"components": {"bad name": "x"}}, "env.components.bad name"),
        ({"components": {"a": "x"}, "packages": ["not a package"]}, "env.packages.0"),
        ({"components": {"a": "x"}, "packages": ["p", "p"]}, "repeated packages: p"),
        ({"components": {"a": "x"}, "objective": "speed"}, "env.objective: must be"),
        ({"components": {"a": "x"}, "objective": {"info": "x", "reduce": "median"}}, "reduce"),
        ({"components": {"a": "x"}, "objective": {"function": "no_colon"}}, "env.objective"),
        ({"components": {"a": "x"}, "objective": 3}, "env.objective: must be"),
        ({"components": {"a": "x"}, "colour": 1}, "env.colour: unknown key"),
        ({"components": {"a": "x"}, "kwargs": {"bad-kw": 1}}, "env.kwargs.bad-kw"),
    ],
)
def test_bad_declarations_are_refused_at_creation(env: dict[str, Any], match: str) -> None:
    with pytest.raises(InvalidConfig, match=match):
        spec("MyEnv-v0", env)


def test_an_undeclared_env_is_refused_with_the_way_to_declare_it() -> None:
    with pytest.raises(InvalidConfig, match=r"unknown task 'Pusher-v5'.*autorl task check"):
        spec("Pusher-v5", None)


def test_a_box_without_the_env_s_own_weight_is_refused() -> None:
    env = {"components": {"a": {"key": "x", "min": 2.0, "max": 3.0}}}
    with pytest.raises(InvalidConfig, match=r"\['a'\] do not contain 1"):
        spec("MyEnv-v0", env)
    assert spec("MyEnv-v0", env, quasi_random_start=True)["parameters"][0]["min"] == 2.0


def test_a_declaration_becomes_the_study_s_space_config_and_requirements() -> None:
    s = spec(PM_ID, PM_ENV)
    assert [p["name"] for p in s["parameters"]] == ["distance", "ctrl", "bonus"]
    assert all(p["min"] == 0.0 and p["max"] == 2.0 for p in s["parameters"])  # the default box
    assert s["requires"] == ["package:autorl_pointmass"]
    assert validate_config(s["config"]).to_dict() == s["config"]  # what the worker reads back
    pusher = spec("Pusher-v5", PUSHER_ENV, box="paper")
    assert "requires" not in pusher  # gymnasium's own env: nothing beyond the worker's install
    assert {p["name"]: (p["min"], p["max"]) for p in pusher["parameters"]}["ctrl"] == (0.0, 1.0)
    custom = spec(PM_ID, {**PM_ENV, "gpu": True, "objective": {"function": "my_objs.g:f"}})
    assert custom["requires"] == ["package:autorl_pointmass", "package:my_objs", "gpu"]
    assert "requires" not in spec("Hopper-v5", None)  # a built-in task's spec is unchanged


def test_a_constant_component_and_the_shorthands() -> None:
    env = EnvSpec.model_validate({"components": {"up": "reward_linup", "alive": 1}})
    task = validate_config({"task": "X-v0", "env": env.to_dict(), "train_steps": 1}).resolved_task
    assert [(c.name, c.info_key, c.constant) for c in task.components] == [
        ("up", "reward_linup", 0.0),
        ("alive", None, 1.0),
    ]
    assert requirements(task) == []
    assert reward_space(task)[1] == {"name": "alive", "type": "float", "min": 0.0, "max": 2.0}


# --- the proxy reward on a user's env and on Pusher-v5 -----------------------------------------


def _task(env_id: str, env: dict[str, Any]) -> Any:
    return validate_config({"task": env_id, "env": env, "train_steps": 1}).resolved_task


def _episode_returns(env_id: str, env: dict[str, Any], weights: dict[str, float] | None = None):
    """One episode of seeded random actions through the re-weighted env and the raw one."""
    task = _task(env_id, env)
    wrapped = make_env(task, weights or standard_weights(task))
    raw = gym.make(env_id)
    proxy, standard = [], []
    for e in (wrapped, raw):
        e.reset(seed=5)
    rng = np.random.default_rng(5)
    space = raw.action_space
    assert isinstance(space, gym.spaces.Box)
    done = False
    while not done:
        action = rng.uniform(space.low, space.high)
        _, r_proxy, term, trunc, info = wrapped.step(action)
        _, r_raw, *_ = raw.step(action)
        proxy.append(float(r_proxy))
        standard.append(float(r_raw))
        assert math.fsum(info["components"].values()) == pytest.approx(float(r_raw), abs=1e-9)
        done = term or trunc
    wrapped.close()
    raw.close()
    return math.fsum(proxy), math.fsum(standard), len(proxy)


@pytest.mark.usefixtures("pointmass")
@pytest.mark.parametrize("complete", [True, False])
@pytest.mark.parametrize(("env_id", "env"), [(PM_ID, PM_ENV), ("Pusher-v5", PUSHER_ENV)])
def test_unit_weights_reproduce_the_standard_return(
    env_id: str, env: dict[str, Any], complete: bool
) -> None:
    proxy, standard, steps = _episode_returns(env_id, {**env, "complete": complete})
    assert steps == 100
    assert abs(proxy - standard) <= 1e-9


@pytest.mark.usefixtures("pointmass")
def test_a_term_left_out_is_the_residual_or_refused_naming_it() -> None:
    partial = {**PM_ENV, "components": {"distance": "reward_distance", "bonus": "reward_bonus"}}
    # Not declared complete: the residual (the control cost) keeps weight 1.
    proxy, standard, _ = _episode_returns(PM_ID, {**partial, "complete": False})
    assert abs(proxy - standard) <= 1e-9
    doubled, _, _ = _episode_returns(
        PM_ID, {**partial, "complete": False}, {"distance": 2.0, "bonus": 1.0}
    )
    assert doubled < proxy  # the distance term (<= 0) counted twice
    # Declared complete: the first step says which info key is missing.
    with pytest.raises(IncompleteReward, match=r"info key 'reward_ctrl' .* is not declared"):
        _episode_returns(PM_ID, {**partial, "complete": True})


def test_pusher_s_terms_left_out_are_named(pointmass: None) -> None:
    env = {**PUSHER_ENV, "components": {"dist": "reward_dist", "ctrl": "reward_ctrl"}}
    with pytest.raises(IncompleteReward, match="info key 'reward_near'"):
        _episode_returns("Pusher-v5", env)


def test_an_info_key_that_never_appears_is_named() -> None:
    env = {"components": {"dist": "reward_dist", "speed": "reward_speed"}}
    with pytest.raises(InvalidConfig, match=r"component 'speed' reads info key 'reward_speed'"):
        _episode_returns("Pusher-v5", env)


# --- objectives --------------------------------------------------------------------------------


def _steps(key: str, values: list[float]) -> list[tuple[dict[str, float], float]]:
    return [({key: v}, 1.0) for v in values]


@pytest.mark.parametrize(
    ("reduce", "expected"),
    [
        ("sum", 6.0),
        ("mean", 2.0),
        ("final", 1.0),
        ("max", 3.0),
        ("min", 1.0),
        ("final_minus_initial", 1.0 - 0.5),
    ],
)
def test_info_reductions(reduce: str, expected: float) -> None:
    objective = EnvSpec.model_validate(
        {"components": {"a": "a"}, "objective": {"info": "k", "reduce": reduce}}
    ).objective
    out = score_episode(objective, {"k": 0.5}, _steps("k", [2.0, 3.0, 1.0]))
    assert out.task_objective == pytest.approx(expected)
    assert out.standard_return == 3.0


def test_final_minus_initial_without_a_reset_value_starts_at_the_first_step() -> None:
    objective = EnvSpec.model_validate(
        {"components": {"a": "a"}, "objective": {"info": "k", "reduce": "final_minus_initial"}}
    ).objective
    assert score_episode(objective, {}, _steps("k", [2.0, 5.0])).task_objective == 3.0


def test_the_return_objective() -> None:
    out = score_episode("return", {}, [({}, 1.5), ({}, -0.5)])
    assert out.task_objective == 1.0 == out.standard_return


def _nan(episode: Episode) -> float:
    return math.nan


def _raises(episode: Episode) -> float:
    raise ZeroDivisionError("no")


def _length(episode: Episode) -> int:
    return episode.length


@pytest.mark.parametrize(
    ("function", "match"),
    [
        (_nan, "returned nan"),
        (_raises, "raised ZeroDivisionError: no"),
        (lambda e: "high", "returned 'high', not a number"),
    ],
)
def test_a_function_objective_that_fails_is_invalid(function: Any, match: str) -> None:
    measure = EpisodeFunction("pkg.mod:f", function)
    measure.reset({}, None)
    measure.step({}, 1.0, None)
    with pytest.raises(InvalidConfig, match=f"objective function pkg.mod:f {match}"):
        measure.values()


def test_a_function_objective_gets_the_episode() -> None:
    measure = EpisodeFunction("pkg.mod:f", _length)
    measure.reset({"x": 1}, None)
    for _ in range(3):
        measure.step({}, 1.0, None)
    assert measure.values() == {"task_objective": 3.0}


@pytest.mark.parametrize(
    ("ref", "match"),
    [
        ("autorl_no_such_module:f", "module 'autorl_no_such_module' does not import"),
        ("math:no_such_function", "math has no function 'no_such_function'"),
    ],
)
def test_a_function_objective_that_does_not_import(ref: str, match: str) -> None:
    with pytest.raises(InvalidConfig, match=match):
        EpisodeFunction(ref)


# --- the worker's side: what it cannot run is the trial's problem, not the worker's ------------


def _config(task: str, env: dict[str, Any] | None, **kw: Any) -> dict[str, Any]:
    return {
        "task": task,
        "env": env,
        "algorithm": "ppo",
        "search": "reward",
        "train_steps": 256,
        "eval_episodes": 2,
        "eval_interval": 128,
        "curve_episodes": 1,
        "hyperparameters": {"n_steps": 16, "batch_size": 64},
        **kw,
    }


@pytest.mark.parametrize(
    ("task", "env", "match"),
    [
        ("NoSuchEnv-v0", {"components": {"a": "x"}}, "cannot make env 'NoSuchEnv-v0'"),
        (
            PM_ID,
            {**PM_ENV, "packages": ["autorl_no_such_package"]},
            "package 'autorl_no_such_package' .* does not import: ModuleNotFoundError",
        ),
        ("Pusher-v5", {**PUSHER_ENV, "kwargs": {"colour": 1}}, "cannot make env 'Pusher-v5'"),
        ("CartPole-v1", {"components": {"a": "x"}}, "action space is Discrete.*Box"),
    ],
)
def test_an_env_the_worker_cannot_make_is_invalid(
    task: str, env: dict[str, Any], match: str
) -> None:
    weights = dict.fromkeys(env["components"], 1.0)
    with pytest.raises(InvalidConfig, match=match):
        train(_config(task, env), weights, seed=0)


def test_an_objective_that_fails_makes_the_trial_invalid(pointmass: None) -> None:
    env = {**PM_ENV, "objective": {"function": "autorl_pointmass.objectives:no_such"}}
    with pytest.raises(InvalidConfig, match="has no function 'no_such'"):
        train(_config(PM_ID, env), dict.fromkeys(PM_ENV["components"], 1.0), seed=0)


def test_a_reweighted_env_keeps_costs_negative(pointmass: None) -> None:
    task = _task(PM_ID, PM_ENV)
    env = ReweightedReward(gym.make(PM_ID), {"distance": 1.0, "ctrl": 3.0, "bonus": 1.0}, task)
    env.reset(seed=0)
    _, r, _, _, info = env.step(np.ones(2, dtype=np.float32))
    assert info["components"]["ctrl"] == pytest.approx(-0.2)  # 0.1 * |(1, 1)|^2, as reported
    assert r == pytest.approx(info["standard_reward"] + 2.0 * info["components"]["ctrl"])
    env.close()


# --- what a worker advertises ------------------------------------------------------------------


def test_a_worker_advertises_the_requirements_it_meets() -> None:
    from autorl.worker.capabilities import Capabilities

    caps = Capabilities(declared=["json"], device="cpu", gpu=lambda: True)
    caps.consider(["package:math", "package:autorl_no_such_package", "gpu", "licence:matlab"])
    # Installed packages are found without being run; a CPU-only worker has no GPU to offer;
    # a requirement of a kind it does not know is never met.
    assert caps.advertised() == ["package:json", "package:math"]
    assert caps.can_run(["package:math"]) and not caps.can_run(["package:math", "gpu"])
    assert Capabilities(device="auto", gpu=lambda: True).can_run([]) is True
    on_gpu = Capabilities(device="auto", gpu=lambda: True)
    on_gpu.consider(["gpu", "package:not a name"])
    assert on_gpu.advertised() == ["gpu"]
    declared_only = Capabilities(declared=["json"], probe=False)
    declared_only.consider(["package:math"])
    assert declared_only.advertised() == ["package:json"]
    with pytest.raises(ImportError):
        Capabilities(declared=["autorl_no_such_package"])
