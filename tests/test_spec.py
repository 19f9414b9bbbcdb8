"""The one study-configuration model (rl/spec.py): the CLI, the SDK's `build_study_spec`,
experiment files and the worker accept and refuse the same configs, with the same messages,
naming each bad value by its location; and the module imports without torch."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from typing import Any

import pytest

from autorl.client import Client
from autorl.experiments.experiment import Experiment, ExperimentError
from autorl.rl.algorithms import PPO_PAPER, defaults
from autorl.rl.spec import StudyConfig, ppo_batch_size, validate_config
from autorl.rl.studies import build_study_spec
from autorl.rl.tasks import InvalidConfig
from helpers import server_process

COMMON: dict[str, Any] = {
    "task": "Walker2d-v5",
    "algorithm": "ppo",
    "objective": "task",
    "train_steps": 1000,
    "eval_episodes": 2,
    "trials": 4,
    "parallel": 2,
}
# docs/rl.md's recipe for the paper's iteration size: 30 x 1000 steps, with the default batch 64.
RECIPE = {"n_envs": 30, "n_steps": 1000}
REFUSAL = "PPO batch_size=64 must be > 1 and divide the rollout n_steps * n_envs = 1000 * 30"
REFUSED = re.escape(REFUSAL)


@pytest.mark.parametrize("search", ["reward", "hyperparameters", "none"])
def test_the_paper_recipe_is_refused_at_creation_by_every_entry_point(search: str) -> None:
    with pytest.raises(InvalidConfig, match="config.hyperparameters: " + REFUSED):
        build_study_spec(search=search, hyperparameters=RECIPE, **COMMON)
    with pytest.raises(InvalidConfig, match=REFUSED):
        validate_config({"task": "Walker2d-v5", "algorithm": "ppo", "train_steps": 10,
                         "hyperparameters": RECIPE})  # fmt: skip
    with pytest.raises(ExperimentError, match="hyperparameters: " + REFUSED):
        Experiment.from_dict({"name": "x", "hyperparameters": RECIPE})
    # What the message suggests does validate: a divisor, or the paper's full batch.
    for fix in ({"batch_size": 60}, {"batch_size": 30_000}):
        spec, _ = build_study_spec(search=search, hyperparameters={**RECIPE, **fix}, **COMMON)
        assert validate_config(spec["config"]).hyperparameters == {**RECIPE, **fix}
    spec, _ = build_study_spec(search=search, preset="paper", **COMMON)
    assert ppo_batch_size(defaults("ppo", {}, "paper")) == 30_000


def test_a_config_round_trips_and_old_configs_are_unchanged() -> None:
    spec, _ = build_study_spec(search="reward", hyperparameters={"n_steps": 16}, **COMMON)
    config = spec["config"]
    assert "preset" not in config  # the default preset leaves stored configs as they were
    assert validate_config(config).to_dict() == config
    paper, _ = build_study_spec(search="reward", preset="paper", **COMMON)
    assert validate_config(paper["config"]).preset == "paper"
    assert StudyConfig.model_validate(paper["config"]) == validate_config(paper["config"])


@pytest.mark.parametrize(
    ("config", "message"),
    [
        ({"train_steps": 0}, r"config.train_steps: Input should be .* 1 \(got 0\)"),
        ({"train_steps": "9"}, r"config.train_steps: must be a number \(got '9'\)"),
        ({"train_steps": 9, "colour": 1}, "config.colour: unknown key; known: env, task, algo"),
        ({"train_steps": 9, "preset": "best"}, "config.preset: unknown preset 'best'"),
        (
            {"train_steps": 9, "hyperparameters": {"gamma": 2, "net_arch": []}},
            r"config.hyperparameters.gamma: .* \(got 2\); config.hyperparameters.net_arch: ",
        ),
        (
            {"train_steps": 9, "hyperparameters": {"batch_size": None, "n_steps": 1}},
            r"config.hyperparameters.n_steps: .* 2 \(got 1\)",
        ),
        ({"train_steps": 9, "hyperparameters": {"normalize": 1}}, "normalize: Input should be"),
    ],
)
def test_bad_values_are_named_by_their_location(config: dict[str, Any], message: str) -> None:
    with pytest.raises(InvalidConfig, match=message):
        validate_config({"task": "Walker2d-v5", "algorithm": "ppo", **config})


def test_the_paper_preset_and_protocol_in_study_definitions() -> None:
    hp, seeds = build_study_spec(search="hyperparameters", preset="paper", **COMMON)
    names = [p["name"] for p in hp["parameters"]]
    assert "clip_range" not in names  # no ratio clipping under the KL penalty: not searched
    assert seeds == [{"parameters": {n: PPO_PAPER[n] for n in names}}]
    assert seeds[0]["parameters"]["gae_lambda"] == 1.0
    for search in ("reward", "hyperparameters"):
        spec, seeds = build_study_spec(search=search, quasi_random_start=True, **COMMON)
        assert seeds == [] and spec["parameters"]
    exp = Experiment(name="x", quasi_random_start=True, hyperparameters={"n_epochs": 5})
    hp_spec, hp_seeds = exp.arm_spec("hp")
    # No seed trial to start from: HP searches n_epochs from the first trial on; HT keeps it.
    assert hp_seeds == [] and hp_spec["config"]["hyperparameters"] == {}
    assert "n_epochs" in [p["name"] for p in hp_spec["parameters"]]
    assert exp.arm_spec("ht")[0]["config"]["hyperparameters"] == {"n_epochs": 5}


def test_the_model_imports_without_torch() -> None:
    code = (
        "import sys, autorl.rl.spec, autorl.rl.studies, autorl.rl.objectives, autorl.rl.envs, "
        "autorl.experiments.experiment, autorl.cli.main; "
        # A declared env too: its package is never imported where the study is made.
        "autorl.rl.studies.build_study_spec(task='My-v0', algorithm='ppo', search='reward', "
        "objective='task', train_steps=10, eval_episodes=1, trials=1, parallel=1, "
        "env={'packages': ['autorl_no_such_pkg'], 'components': {'a': 'reward_a'}}); "
        "assert not {'torch', 'gymnasium'} & set(sys.modules), 'torch or gymnasium imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_study_create_refuses_the_recipe_and_stores_nothing(sqlite_url: str) -> None:
    def create(*extra: str) -> subprocess.CompletedProcess[str]:
        argv = ["study", "create", "--server", url, "--train-steps", "1000", *extra]
        return subprocess.run(
            [sys.executable, "-m", "autorl.cli.main", *argv, "--json"],
            capture_output=True,
            text=True,
        )

    with server_process(sqlite_url) as url:
        bad = create("-H", "n_envs=30", "-H", "n_steps=1000")
        assert bad.returncode == 2 and REFUSAL in bad.stderr, bad.stderr
        assert "set batch_size to a divisor such as" in bad.stderr
        with Client(url) as c:
            assert c.list_studies().total == 0
        good = create("--preset", "paper", "--quasi-random-start", "--name", "paper")
        assert good.returncode == 0, good.stderr
        study = json.loads(good.stdout)
        assert study["config"]["preset"] == "paper" and study["counts"] == {}


@pytest.mark.parametrize(
    ("algorithm", "hyperparameters", "message"),
    [
        # The n_steps = 10**10 (numpy: "Unable to allocate 6.40 TiB"), refused by name.
        (
            "ppo",
            {"n_steps": 10**10},
            r"hyperparameters: PPO's rollout n_steps \* n_envs = 10000000000 \* 8 = ",
        ),
        ("ppo", {"n_envs": 256, "n_steps": 10_000}, r"hyperparameters: .*over the 2,000,000"),
        ("ppo", {"net_arch": [64, 10**6]}, r"hyperparameters.net_arch.1: .* 4096 \(got 1000000\)"),
        ("sac", {"net_arch": [64] * 9}, r"hyperparameters.net_arch: List should have at most 8"),
        ("sac", {"buffer_size": 10**9}, r"hyperparameters.buffer_size: .* 5000000"),
        ("sac", {"batch_size": 10**7}, r"hyperparameters.batch_size: .* 65536"),
    ],
)
def test_sizes_that_cannot_fit_are_refused_at_creation(
    algorithm: str, hyperparameters: dict[str, Any], message: str
) -> None:
    """Issue 18, item 4: each was a valid study that no worker could hold in memory."""
    args = {**COMMON, "algorithm": algorithm, "search": "none"}
    with pytest.raises(InvalidConfig, match=message):
        build_study_spec(hyperparameters=hyperparameters, **args)
    config = {"task": "Walker2d-v5", "algorithm": algorithm, "train_steps": 1000}
    with pytest.raises(InvalidConfig, match=f"^config.{message}"):  # and the worker's check
        validate_config({**config, "hyperparameters": hyperparameters})
