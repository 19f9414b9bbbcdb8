"""The algorithm registry (rl/algorithms.py) against the real SB3 / sb3-contrib constructors, and
real (tiny) training runs of every algorithm; SAC's and PPO's runs pinned to the bare library's.

The registry is torch-free on purpose (the CLI checks studies with it); these tests are what
keeps its static description true to the installed libraries."""

from __future__ import annotations

import inspect
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from autorl.client import Client
from autorl.rl.algorithms import (
    ALGORITHMS,
    MANAGED,
    Algorithm,
    defaults,
    effective_hyperparameters,
    recipe,
)
from autorl.rl.rewards import make_env
from autorl.rl.spec import check_hyperparameters, validate_config
from autorl.rl.studies import build_study_spec
from autorl.rl.tasks import InvalidConfig
from autorl.worker.algorithms import _action_noise as construct_noise
from autorl.worker.algorithms import import_class, model_class
from autorl.worker.evaluation import evaluate, load_policy
from autorl.worker.policies import load_model
from autorl.worker.training import train
from helpers import ROOT, server_process

ENTRIES = sorted(ALGORITHMS)
WEIGHTS = {"achievement": 1.5, "cost": 0.1, "survival": 0.5}


def _signature(cls: type) -> dict[str, inspect.Parameter]:
    return dict(inspect.signature(cls).parameters)


@pytest.mark.parametrize("name", ENTRIES)
def test_the_registry_matches_the_constructor(name: str) -> None:
    algo = ALGORITHMS[name]
    cls = import_class(algo.cls)
    params = _signature(cls)
    # Every argument autorl passes exists; every argument the library has is passed, set by the
    # worker, or deliberately left alone (a new SB3 argument fails here until it is decided).
    assert set(algo.constructor) <= set(params), set(algo.constructor) - set(params)
    unaccounted = set(params) - set(algo.constructor) - MANAGED - set(algo.not_exposed)
    assert not unaccounted, f"{name}: decide on {sorted(unaccounted)}"
    assert set(algo.not_exposed) <= set(params), "stale not_exposed entries"
    # The defaults are the library's, except where the entry says why not.
    for key in algo.constructor:
        library = params[key].default
        if key in algo.deviations:
            assert algo.defaults[key] != library, f"{name}.{key}: the deviation note is stale"
        else:
            assert algo.defaults[key] == library, f"{name}.{key}: {algo.defaults[key]!r}"
    assert set(algo.deviations) <= set(algo.constructor)
    # The policy's keyword arguments exist on the policy class, with the policy's defaults
    # (net_arch None: the library's own network).
    policy = _signature(cls.policy_aliases[algo.policy])
    for key in algo.policy_keys:
        assert key in policy, f"{name}: {key} is no argument of its policy"
        if key != "net_arch" or algo.defaults[key] is None:
            assert algo.defaults[key] == policy[key].default, f"{name}.{key}"


@pytest.mark.parametrize("name", ENTRIES)
def test_each_entry_is_complete_and_self_consistent(name: str) -> None:
    algo: Algorithm = ALGORITHMS[name]
    fields = set(algo.hyperparameters.model_fields)
    # Every hyperparameter goes somewhere: the constructor, the policy, or the recipe itself.
    used = set(algo.constructor) | set(algo.policy_keys) | set(algo.family.recipe_keys)
    assert fields <= used and set(algo.constructor) | set(algo.policy_keys) <= fields
    assert set(algo.defaults) == fields
    for preset in ("default", *algo.presets):
        values = defaults(name, {}, preset)
        check_hyperparameters(name, values)  # the model takes its own defaults
        effective_hyperparameters(name, preset, {}, 10_000)
    assert {p["name"] for p in algo.space} <= fields
    for variant_hp in ({**algo.defaults, "kl_penalty": True}, algo.defaults):
        variant = algo.variant(variant_hp) if "kl_penalty" in fields else None
        if variant is not None:
            assert issubclass(import_class(variant), import_class(algo.cls))


def test_hyperparameters_are_checked_at_creation_with_the_algorithm_named() -> None:
    with pytest.raises(InvalidConfig, match=r"hyperparameters\.clip_range: unknown td3"):
        validate_config(
            {
                "task": "Hopper-v5",
                "algorithm": "td3",
                "train_steps": 10,
                "hyperparameters": {"clip_range": 0.2},
            }
        )
    with pytest.raises(InvalidConfig, match="less than n_quantiles"):
        validate_config(
            {
                "task": "Hopper-v5",
                "algorithm": "tqc",
                "train_steps": 10,
                "hyperparameters": {"n_quantiles": 3, "top_quantiles_to_drop_per_net": 3},
            }
        )
    with pytest.raises(InvalidConfig, match="td3 has no 'paper' preset"):
        validate_config(
            {"task": "Hopper-v5", "algorithm": "td3", "train_steps": 10, "preset": "paper"}
        )
    with pytest.raises(InvalidConfig, match="TRPO batch_size=100 must be > 1 and divide"):
        validate_config(
            {
                "task": "Hopper-v5",
                "algorithm": "trpo",
                "train_steps": 10,
                "hyperparameters": {"batch_size": 100},
            }
        )
    with pytest.raises(InvalidConfig, match="unknown algorithm 'dqn'"):
        validate_config({"task": "Hopper-v5", "algorithm": "dqn", "train_steps": 10})


@pytest.mark.parametrize("name", ["sac", "ppo", "td3", "tqc"])
def test_hp_studies_search_the_algorithm_box_seeded_with_its_defaults(name: str) -> None:
    spec, seeds = build_study_spec(
        task="Hopper-v5",
        algorithm=name,
        search="hyperparameters",
        objective="task",
        train_steps=1000,
        eval_episodes=1,
        trials=4,
        parallel=2,
    )
    assert [p["name"] for p in spec["parameters"]] == [p["name"] for p in ALGORITHMS[name].space]
    assert seeds == [
        {
            "parameters": {
                p["name"]: ALGORITHMS[name].defaults[p["name"]] for p in ALGORITHMS[name].space
            }
        }
    ]


# --- SAC and PPO: the same constructor calls as before the registry, bit for bit -------------

# What SAC and PPO were built with before the registry (worker/training.py's SB3_KEYS and
# sb3_kwargs at a2baad5), for the configs below: frozen here so that a change to either shows.
SAC_CONFIG = {"task": "Hopper-v5", "algorithm": "sac", "train_steps": 150}
PPO_CONFIG = {"task": "Hopper-v5", "algorithm": "ppo", "train_steps": 512}
PAPER_CONFIG = {**PPO_CONFIG, "preset": "paper", "hyperparameters": {"n_steps": 32, "n_envs": 8}}
FROZEN: dict[str, tuple[dict[str, Any], str, dict[str, Any]]] = {
    "sac": (
        {**SAC_CONFIG, "hyperparameters": {"learning_starts": 100, "net_arch": [32, 32]}},
        "stable_baselines3:SAC",
        {
            "learning_rate": 3e-4,
            "learning_starts": 100,
            "batch_size": 256,
            "tau": 0.005,
            "gamma": 0.99,
            "train_freq": 1,
            "gradient_steps": 1,
            "ent_coef": "auto",
            "policy_kwargs": {"net_arch": [32, 32]},
            "buffer_size": 150,
        },
    ),
    "ppo": (
        {**PPO_CONFIG, "hyperparameters": {"n_steps": 32, "batch_size": 64}},
        "stable_baselines3:PPO",
        {
            "learning_rate": 1e-4,
            "n_steps": 32,
            "batch_size": 64,
            "n_epochs": 25,
            "gamma": 0.995,
            "gae_lambda": 0.95,
            "clip_range": 0.2,
            "ent_coef": 0.0,
            "vf_coef": 0.5,
            "max_grad_norm": 0.5,
            "target_kl": 0.01,
            "policy_kwargs": {"net_arch": [64, 64]},
        },
    ),
    "ppo-paper": (
        PAPER_CONFIG,
        "autorl.worker.ppo_kl:KLPenaltyPPO",
        {
            "learning_rate": 1e-4,
            "n_steps": 32,
            "batch_size": 256,
            "n_epochs": 25,
            "gamma": 0.995,
            "gae_lambda": 1.0,
            "clip_range": 0.2,
            "ent_coef": 0.0,
            "vf_coef": 0.5,
            "max_grad_norm": math.inf,
            "policy_kwargs": {"net_arch": [200, 100]},
            "kl_beta": 1.0,
            "kl_tolerance": 0.3,
            "kl_cutoff_factor": 2.0,
            "kl_cutoff_coef": 100.0,
            "kl_target": 0.01,
        },
    ),
}


@pytest.mark.parametrize("case", sorted(FROZEN))
def test_sac_and_ppo_are_built_as_before_the_registry(case: str) -> None:
    config, cls, kwargs = FROZEN[case]
    cfg = validate_config(config)
    hp = effective_hyperparameters(cfg.algorithm, cfg.preset, cfg.hyperparameters, cfg.train_steps)
    how = recipe(cfg.algorithm, hp, cfg.train_steps)
    assert (how.cls, how.policy, how.kwargs) == (cls, "MlpPolicy", kwargs)
    assert how.action_noise_std is None
    assert (how.n_envs, how.normalize) == ((1, False) if case == "sac" else (8, True))


def _weights(model: Any) -> list[np.ndarray]:
    return [v.detach().cpu().numpy() for _, v in sorted(model.policy.state_dict().items())]


@pytest.mark.slow
@pytest.mark.parametrize("case", ["sac", "ppo-paper"])
def test_sac_and_ppo_train_bit_for_bit_as_the_bare_library(case: str) -> None:
    """train() against SB3 built by hand with the frozen arguments above: the same weights."""
    config, cls_path, kwargs = FROZEN[case]
    config = {**config, "search": "reward", "eval_episodes": 1, "eval_interval": 0}
    cfg = validate_config(config)
    ours, _, _ = load_model(train(config, WEIGHTS, seed=123).artifact)

    n_envs = 1 if case == "sac" else 8
    venv: Any = DummyVecEnv([lambda: make_env(cfg.task, WEIGHTS)] * n_envs)
    if case != "sac":
        venv = VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=kwargs["gamma"])
    bare = import_class(cls_path)("MlpPolicy", venv, seed=123, device="cpu", **kwargs)
    bare.learn(total_timesteps=cfg.train_steps)
    assert ours.num_timesteps == bare.num_timesteps
    for a, b in zip(_weights(ours), _weights(bare), strict=True):
        assert np.array_equal(a, b)


# --- every algorithm trains on a reward study --------------------------------------------------

# Budgets that exercise each learner's update at least once, in seconds.
_REPLAY_TINY = {"learning_starts": 100, "batch_size": 32, "net_arch": [32, 32]}
TINY: dict[str, dict[str, Any]] = {
    "td3": {"train_steps": 300, "hyperparameters": _REPLAY_TINY},
    "ddpg": {"train_steps": 150, "hyperparameters": _REPLAY_TINY},
    "tqc": {"train_steps": 300, "hyperparameters": {**_REPLAY_TINY, "n_quantiles": 5}},
    "crossq": {"train_steps": 150, "hyperparameters": _REPLAY_TINY},
    "a2c": {"train_steps": 100, "hyperparameters": {"n_steps": 5}},
    "trpo": {"train_steps": 128, "hyperparameters": {"n_steps": 64, "batch_size": 32}},
    "recurrent_ppo": {
        "train_steps": 64,
        "hyperparameters": {"n_steps": 32, "batch_size": 32, "n_epochs": 2, "lstm_hidden_size": 16},
    },
    "ars": {"train_steps": 100, "hyperparameters": {"n_delta": 2}},
}


def _tiny(name: str) -> dict[str, Any]:
    return {
        "task": "Hopper-v5",
        "algorithm": name,
        "search": "reward",
        "eval_episodes": 2,
        "eval_interval": 0,
        "seed": 3,
        **TINY[name],
    }


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(TINY))
def test_every_algorithm_trains_a_reward_trial(name: str) -> None:
    config = _tiny(name)
    result = train(config, WEIGHTS, seed=11)
    m = result.metrics
    assert m["train_steps"] >= config["train_steps"] and math.isfinite(m["fitness"])
    assert result.weights == WEIGHTS
    policy = load_policy(result.artifact)
    # The safe artifact rebuilds the algorithm's own policy network (worker/policies.py).
    assert isinstance(policy.model, model_class(name).policy_aliases[ALGORITHMS[name].policy])
    assert policy.meta["algorithm"] == name
    # The artifact scores as the trial did (RecurrentPPO's LSTM state is carried per episode).
    assert evaluate(result.artifact, config)["fitness"] == m["fitness"]
    if name == "td3":  # trained with N(0, 0.1) exploration noise on each of Hopper's 3 joints
        how = recipe(name, result.hyperparameters, config["train_steps"])
        assert how.action_noise_std == 0.1
        noise = construct_noise(how.action_noise_std, make_env("Hopper-v5").action_space)
        assert isinstance(noise, NormalActionNoise) and noise._sigma.shape == (3,)
    assert torch.get_num_threads() == 1


@pytest.mark.slow
def test_a_tqc_study_runs_through_a_real_worker(sqlite_url: str, tmp_path: Path) -> None:
    spec, seeds = build_study_spec(
        task="Hopper-v5",
        algorithm="tqc",
        search="reward",
        objective="task",
        train_steps=150,
        eval_episodes=1,
        eval_interval=75,
        trials=1,
        parallel=1,
        hyperparameters=_REPLAY_TINY,
    )
    with server_process(sqlite_url) as url, Client(url) as c:
        study = c.create_study(spec)
        for body in seeds:
            c.add_trial(study.id, body["parameters"])
        log = tmp_path / "worker.log"
        with log.open("w") as out:
            done = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "autorl.worker.cli",
                    "--server",
                    url,
                    "--worker-id",
                    "w",
                    "--outbox",
                    str(tmp_path / "outbox"),
                    "--device",
                    "cpu",
                    "--poll-max",
                    "1",
                    "--exit-when-idle",
                    "--tracker",
                    f"tensorboard:{tmp_path / 'tb'}",
                ],
                cwd=ROOT,
                stdout=out,
                stderr=subprocess.STDOUT,
                timeout=300,
                check=False,
            )
        assert done.returncode == 0, log.read_text()
        (trial,) = c.all_trials(study.id)
        assert trial.state == "completed", log.read_text()
        assert trial.has_artifact and len(c.get_trial(trial.id).measurements) == 2
        policy = load_policy(c.download_artifact(trial.id))
        assert type(policy.model).__name__ == "TQCPolicy"  # the network the safe format rebuilds
        assert policy.meta["hyperparameters"]["top_quantiles_to_drop_per_net"] == 2
        # The worker's --tracker: the trial's TensorBoard run, named for study and trial.
        assert list((tmp_path / "tb" / f"{study.name}-trial-0").glob("events.out.tfevents.*"))
