"""Real (tiny) training runs of every task with SAC and PPO, artifacts, seeding, divergence, and
the study definitions that feed them. No mocks: SB3 really trains, on budgets of a few hundred
steps with the default networks."""

from __future__ import annotations

import math
import tempfile
from typing import Any

import pytest
import torch
from stable_baselines3 import SAC

from autorl.rl.algorithms import hand_tuned_hyperparameters, hyperparameter_space
from autorl.rl.studies import (
    build_study_spec,
    eval_seed,
    trial_seed,
    validate_config,
)
from autorl.rl.tasks import (
    TASKS,
    reward_space,
    standard_weights,
)
from autorl.worker.evaluation import evaluate, load_policy
from autorl.worker.policies import load_model
from autorl.worker.ppo_kl import KLPenaltyPPO
from autorl.worker.training import Diverged, InvalidConfig, train

# Tiny budgets: SAC does 100 gradient steps after 100 random ones; PPO does 2 iterations of
# 8 envs x 16 steps. Enough to exercise every code path, nowhere near learning anything.
TINY: dict[str, dict[str, Any]] = {
    "sac": {"train_steps": 200, "hyperparameters": {"learning_starts": 100}},
    "ppo": {"train_steps": 256, "hyperparameters": {"n_steps": 16, "batch_size": 64}},
}


def tiny_config(task: str, algorithm: str, **overrides: Any) -> dict[str, Any]:
    config = {
        "task": task,
        "algorithm": algorithm,
        "search": "reward",
        "objective": "task",
        "eval_episodes": 2,
        "eval_interval": 100,
        "curve_episodes": 1,
        "seed": 7,
        **TINY[algorithm],
    }
    config.update(overrides)
    return config


class RecordingHooks:
    def __init__(self, stop_at: int | None = None) -> None:
        self.steps: list[int] = []
        self.evaluations: list[tuple[int, dict[str, float]]] = []
        self.stop_at = stop_at

    def on_step(self, num_timesteps: int) -> bool:
        self.steps.append(num_timesteps)
        return self.stop_at is None or num_timesteps < self.stop_at

    def on_evaluation(self, num_timesteps: int, metrics: dict[str, float]) -> None:
        self.evaluations.append((num_timesteps, metrics))


OBJECTIVE_KEYS = {
    "fitness",
    "task_objective_mean",
    "task_objective_std",
    "standard_return_mean",
    "standard_return_std",
    "episode_length_mean",
    "episode_length_std",
    "train_steps",
    "train_time_s",
    "eval_time_s",
    "wall_time_s",
    "steps_per_second",
}


def _without_timings(metrics: dict[str, float]) -> dict[str, float]:
    return {k: v for k, v in metrics.items() if not k.endswith(("_time_s", "per_second"))}


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["sac", "ppo"])
@pytest.mark.parametrize("task", sorted(TASKS))
def test_tiny_training_gives_metrics_and_a_loadable_artifact(task: str, algorithm: str) -> None:
    config = tiny_config(task, algorithm)
    hooks = RecordingHooks()
    result = train(config, standard_weights(task), seed=trial_seed(7, 0), hooks=hooks)

    m = result.metrics
    assert set(m) >= OBJECTIVE_KEYS
    assert m["fitness"] == m["task_objective_mean"]
    assert m["train_steps"] >= config["train_steps"]
    assert m["steps_per_second"] > 0
    if task == "HumanoidStandup-v5":
        assert m["fitness"] == m["height_final_mean"]
        assert 0 < m["height_final_mean"] <= m["height_max_mean"]
        assert m["episode_length_mean"] == 1000  # Standup never terminates
    assert not result.stopped_early
    assert hooks.steps[-1] == m["train_steps"]
    assert [n for n, _ in hooks.evaluations] == [n for n, _ in result.curve]
    assert len(result.curve) >= 2 and all("fitness" in c for _, c in result.curve)

    policy = load_policy(result.artifact)
    assert policy.meta["task"] == task and policy.meta["algorithm"] == algorithm
    assert (policy.normalizer is not None) == (algorithm == "ppo")  # PPO normalizes
    again = evaluate(result.artifact, config)
    assert again["fitness"] == m["fitness"]
    assert again["standard_return_mean"] == m["standard_return_mean"]
    if algorithm == "sac":  # a bare SB3 model (no normalizer to carry) evaluates the same
        assert evaluate(load_model(result.artifact)[0], config)["fitness"] == m["fitness"]


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["sac", "ppo"])
def test_the_same_seed_gives_the_same_result(algorithm: str) -> None:
    config = tiny_config("Walker2d-v5", algorithm, train_steps=300)
    weights = {"achievement": 1.5, "cost": 0.1, "survival": 0.5}
    a = train(config, weights, seed=123)
    b = train(config, weights, seed=123)
    c = train(config, weights, seed=124)
    assert _without_timings(a.metrics) == _without_timings(b.metrics)
    assert a.curve == b.curve
    assert a.metrics["fitness"] != c.metrics["fitness"]
    assert torch.get_num_threads() == 1


@pytest.mark.slow
def test_evaluation_is_on_the_study_eval_seeds_and_does_not_change_training() -> None:
    """Learning-curve evaluations must not consume training randomness."""
    config = tiny_config("Hopper-v5", "sac")
    with_curve = train(config, standard_weights("Hopper-v5"), seed=5)
    without = train({**config, "eval_interval": None}, standard_weights("Hopper-v5"), seed=5)
    assert without.curve == []
    assert _without_timings(with_curve.metrics) == _without_timings(without.metrics)
    other_seeds = evaluate(with_curve.artifact, config, seed=eval_seed(config["seed"]) + 1000)
    assert other_seeds["fitness"] != with_curve.metrics["fitness"]


@pytest.mark.slow
def test_hooks_can_stop_training_early() -> None:
    config = tiny_config("Walker2d-v5", "sac", train_steps=10_000)
    hooks = RecordingHooks(stop_at=150)
    result = train(config, standard_weights("Walker2d-v5"), seed=1, hooks=hooks)
    assert result.stopped_early
    assert result.metrics["train_steps"] == 150
    assert [n for n, _ in hooks.evaluations] == [100]
    assert result.metrics["fitness"] == result.metrics["task_objective_mean"]


@pytest.mark.slow
def test_hyperparameter_trials_train_with_their_hyperparameters() -> None:
    config = tiny_config("Walker2d-v5", "sac", search="hyperparameters", objective="standard")
    params = {"learning_rate": 1e-4, "gamma": 0.97, "tau": 0.02, "batch_size": 64}
    result = train(config, params, seed=3)
    model, _, _ = load_model(result.artifact, config, params)
    assert isinstance(model, SAC)
    assert (model.gamma, model.tau, model.batch_size) == (0.97, 0.02, 64)
    assert model.learning_rate == pytest.approx(1e-4)
    assert result.weights == standard_weights("Walker2d-v5")
    assert result.metrics["fitness"] == result.metrics["standard_return_mean"]


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["sac", "ppo"])
def test_an_absurd_learning_rate_diverges(algorithm: str) -> None:
    config = tiny_config("Walker2d-v5", algorithm, train_steps=2000, eval_interval=None)
    config["hyperparameters"] = {**config["hyperparameters"], "learning_rate": 1e6}
    with pytest.raises(Diverged):
        train(config, standard_weights("Walker2d-v5"), seed=0)


def test_an_overflowing_reward_weight_diverges() -> None:
    task = "HumanoidStandup-v5"
    weights = {**standard_weights(task), "achievement": 1e308}
    with pytest.raises(Diverged, match="proxy reward"):
        train(tiny_config(task, "sac"), weights, seed=0)


# --- invalid configs (all raised before any env is built) -------------------------------------

W = {"achievement": 1.0, "cost": 1.0, "survival": 1.0}


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"task": "CartPole-v1"}, "unknown task"),
        ({"task": None}, "unknown task"),
        ({"algorithm": "dqn"}, "unknown algorithm"),
        ({"search": "architecture"}, "search"),
        ({"objective": "speed"}, "objective"),
        ({"train_steps": 0}, "train_steps"),
        ({"train_steps": -5}, "train_steps"),
        ({"train_steps": "100"}, "train_steps"),
        ({"train_steps": True}, "train_steps"),
        ({"eval_episodes": 0}, "eval_episodes"),
        ({"eval_interval": -1}, "eval_interval"),
        ({"seed": -1}, "seed"),
        ({"trainsteps": 10}, "config.trainsteps: unknown key; known: env, task, "),
        ({"hyperparameters": {"momentum": 0.9}}, "hyperparameters.momentum: unknown sac"),
        ({"hyperparameters": {"gamma": 1.5}}, "gamma"),
        ({"hyperparameters": {"learning_rate": 0}}, "learning_rate"),
        ({"hyperparameters": {"batch_size": 2.5}}, "batch_size"),
        ({"hyperparameters": {"net_arch": "big"}}, "net_arch"),
    ],
)
def test_invalid_configs(change: dict[str, Any], match: str) -> None:
    config = {**tiny_config("Walker2d-v5", "sac"), **change}
    with pytest.raises(InvalidConfig, match=match):
        train(config, W, seed=0)


def test_missing_keys_are_invalid() -> None:
    config = tiny_config("Walker2d-v5", "sac")
    del config["train_steps"]
    with pytest.raises(InvalidConfig, match="train_steps"):
        train(config, W, seed=0)
    with pytest.raises(InvalidConfig, match="must be an object"):
        train("Walker2d-v5", W, seed=0)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("search", "parameters", "match"),
    [
        ("reward", {"achievement": 1.0}, "exactly"),
        ("reward", {**W, "impact": 1.0}, "exactly"),
        ("reward", {**W, "cost": float("nan")}, "finite"),
        ("reward", {**W, "cost": "1"}, "finite"),
        ("none", W, "no parameters"),
        ("hyperparameters", {"learning_rate": -1.0}, "learning_rate"),
        ("hyperparameters", {"clip_range": 0.2}, "clip_range: unknown sac"),
    ],
)
def test_invalid_parameters(search: str, parameters: dict[str, Any], match: str) -> None:
    with pytest.raises(InvalidConfig, match=match):
        train(tiny_config("Walker2d-v5", "sac", search=search), parameters, seed=0)


def test_invalid_ppo_batch_and_device_and_seed() -> None:
    config = tiny_config("Walker2d-v5", "ppo")
    config["hyperparameters"] = {"n_steps": 16, "batch_size": 48}
    with pytest.raises(InvalidConfig, match="divide"):
        train(config, W, seed=0)
    with pytest.raises(InvalidConfig, match="device"):
        train(tiny_config("Walker2d-v5", "sac"), W, seed=0, device="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(InvalidConfig, match="CUDA"):
            train(tiny_config("Walker2d-v5", "sac"), W, seed=0, device="cuda")
    with pytest.raises(InvalidConfig, match="seed"):
        train(tiny_config("Walker2d-v5", "sac"), W, seed=-3)


# --- study definitions ------------------------------------------------------------------------


def test_reward_study_spec_seeds_the_standard_reward() -> None:
    spec, seeds = build_study_spec(
        task="Ant-v5",
        algorithm="sac",
        search="reward",
        objective="task",
        train_steps=2_000_000,
        eval_episodes=50,
        trials=1000,
        parallel=100,
        seed=3,
    )
    assert spec["algorithm"] == "gp_bandit" and spec["goal"] == "maximize"
    assert spec["metric"] == "fitness" and spec["executor"] == "autorl-worker"
    assert spec["parameters"] == reward_space("Ant-v5")
    assert (spec["max_trials"], spec["parallel_trials"], spec["seed"]) == (1000, 100, 3)
    assert seeds == [{"parameters": standard_weights("Ant-v5")}]
    assert validate_config(spec["config"]).eval_interval == 200_000
    assert spec["config"]["hyperparameters"] == {}
    paper, _ = build_study_spec(
        task="Ant-v5",
        algorithm="sac",
        search="reward",
        objective="task",
        train_steps=100,
        eval_episodes=1,
        trials=2,
        parallel=4,
        box="paper",
    )
    assert all((p["min"], p["max"]) == (0.0, 1.0) for p in paper["parameters"])
    assert paper["parallel_trials"] == 2


def test_hp_and_baseline_study_specs() -> None:
    common: dict[str, Any] = {"task": "Walker2d-v5", "objective": "standard", "train_steps": 1000}
    common |= {"eval_episodes": 5, "trials": 10, "parallel": 2}
    hp, hp_seeds = build_study_spec(algorithm="ppo", search="hyperparameters", **common)
    assert hp["parameters"] == hyperparameter_space("ppo")
    assert hp_seeds == [{"parameters": hand_tuned_hyperparameters("ppo")}]
    ht, ht_seeds = build_study_spec(algorithm="sac", search="none", **common)
    assert (ht["algorithm"], ht["parameters"], ht_seeds) == ("random", [], [])
    with pytest.raises(InvalidConfig, match="searched"):
        build_study_spec(
            algorithm="sac", search="hyperparameters", hyperparameters={"gamma": 0.9}, **common
        )
    with pytest.raises(InvalidConfig):
        build_study_spec(algorithm="sac", search="reward", **{**common, "trials": 0})


def test_trial_seeds_are_deterministic_distinct_and_apart_from_eval_seeds() -> None:
    seeds = [trial_seed(0, n) for n in range(2000)]
    assert seeds == [trial_seed(0, n) for n in range(2000)]
    assert len(set(seeds)) == len(seeds)
    assert trial_seed(1, 0) != trial_seed(0, 0)
    assert max(seeds) + 256 < min(eval_seed(s) for s in range(100))
    assert eval_seed(0) == eval_seed(0) != eval_seed(1)


# --- the paper's PPO and the learning curve's last point ----------------------------------------


@pytest.mark.slow
def test_the_paper_preset_trains_with_the_kl_penalty_and_full_batches() -> None:
    # The preset's 30 x 1000-step iterations made tiny: 4 envs x 32 steps, two iterations.
    config = tiny_config("Walker2d-v5", "ppo", preset="paper")
    config["hyperparameters"] = {"n_envs": 4, "n_steps": 32}
    result = train(config, standard_weights("Walker2d-v5"), seed=2)
    hp = result.hyperparameters
    assert (hp["kl_penalty"], hp["gae_lambda"], hp["batch_size"]) == (True, 1.0, None)
    model, _, _ = load_model(result.artifact, config, standard_weights("Walker2d-v5"))
    assert isinstance(model, KLPenaltyPPO)
    assert model.batch_size == 4 * 32  # one full-batch gradient step per epoch
    assert model.n_epochs == 25 and model.gae_lambda == 1.0
    assert model.policy_kwargs["net_arch"] == [200, 100]
    assert model.max_grad_norm == float("inf")  # TF-Agents: no gradient clipping
    assert model.kl_target == 0.01 and model.target_kl is None  # the penalty, not SB3's stop
    assert model._n_updates == 2 * 25
    # After each of the two iterations beta was kept, or multiplied or divided by 1.5; at
    # lr 1e-4 the policy moves far less than the KL target, so beta fell.
    exponent = math.log(model.kl_beta, 1.5)
    assert abs(exponent - round(exponent)) < 1e-9 and -2 <= exponent < 0
    assert result.metrics["fitness"] == result.metrics["task_objective_mean"]


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["sac", "ppo"])
def test_the_last_curve_point_is_the_trained_policy(algorithm: str) -> None:
    """Measured after the last update: on the same episodes, it is the final evaluation."""
    config = tiny_config("Walker2d-v5", algorithm, eval_episodes=2, curve_episodes=2)
    result = train(config, standard_weights("Walker2d-v5"), seed=4)
    steps, last = result.curve[-1]
    assert steps == result.metrics["train_steps"]
    assert _without_timings(last) == {
        k: v for k, v in _without_timings(result.metrics).items() if k in last
    }
    if algorithm == "ppo":  # every point after an update: at the rollout boundaries
        assert [n for n, _ in result.curve] == [128, 256]


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["sac", "ppo"])
def test_training_leaves_no_folder_in_the_temp_dir(
    algorithm: str, tmp_path: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SB3's learn() without a logger of ours makes an empty SB3-<time> folder in the temp dir
    on every call: one per trial, thousands on a worker's /tmp."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    result = train(tiny_config("Hopper-v5", algorithm), standard_weights("Hopper-v5"), seed=3)
    assert result.metrics["train_steps"] >= TINY[algorithm]["train_steps"]
    # (torch may keep one cache folder of its own there, torchinductor_<user>: one, reused.)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith("SB3-")] == []
