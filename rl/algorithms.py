"""The algorithm registry: every stable-baselines3 and sb3-contrib learner for Box actions.

One entry per algorithm says all that autorl needs of it: its hyperparameter model
(rl/hyperparameters.py), the hand-tuned defaults of each preset, the HP baseline's search box,
which hyperparameters go to the constructor and which to the policy, and how the worker builds
it (`Recipe`, plain data: this module imports neither torch nor SB3, so the CLI checks a study on
a client-only install). tests/test_algorithms.py compares each entry with the real constructors'
signatures (names, and defaults unless the entry says why it differs). The worker builds models
from recipes (worker/algorithms.py) and so do artifacts (worker/evaluation.py), checkpoints
and PBT (issue 22) later: none of them lists algorithms again.

SAC's and PPO's entries are the paper's (Table 5 mapped onto SB3; docs/rl.md has the table and
the reasons). An algorithm the paper did not use starts from its library's own defaults: that is
what a user of SB3 would call hand-tuned.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel

from .hyperparameters import (
    A2CHyperparameters,
    ARSHyperparameters,
    CrossQHyperparameters,
    DDPGHyperparameters,
    PPOHyperparameters,
    RecurrentPPOHyperparameters,
    SACHyperparameters,
    TD3Hyperparameters,
    TQCHyperparameters,
    TRPOHyperparameters,
    check_rollout,
    rollout_batch_size,
)
from .tasks import InvalidConfig

__all__ = [
    "ALGORITHMS",
    "PRESETS",
    "Algorithm",
    "Family",
    "Recipe",
    "check_algorithm",
    "check_preset",
    "defaults",
    "effective_hyperparameters",
    "get_algorithm",
    "hand_tuned_hyperparameters",
    "hyperparameter_space",
    "recipe",
]

PRESETS: tuple[str, ...] = ("default", "paper")
Space = tuple[Mapping[str, Any], ...]


@dataclass(frozen=True)
class Recipe:
    """How the worker builds one trial's model; plain data (no torch), made by `recipe`.

    `cls` is "module:Class"; `kwargs` go to its constructor as they are, besides the env,
    policy, seed and device the worker adds, and an action noise object when
    `action_noise_std` is set (NormalActionNoise with that sigma in every action dimension)."""

    cls: str
    policy: str
    kwargs: dict[str, Any]
    n_envs: int = 1
    normalize: bool = False  # VecNormalize (observations and rewards, discounted with gamma)
    gamma: float = 0.99
    action_noise_std: float | None = None


@dataclass(frozen=True)
class Family:
    """What learners of one kind share: how their hyperparameters become a recipe, and where
    they run best."""

    name: str
    recipe: Callable[[Algorithm, Mapping[str, Any], int], Recipe]
    # `auto` devices: a GPU for the replay learners' large batches; PPO-like MLPs run faster on
    # the CPU (SB3 itself warns when an on-policy MLP is put on a GPU).
    prefers_gpu: bool = False
    # Keys consumed by the recipe itself, not passed to the constructor or policy.
    recipe_keys: tuple[str, ...] = ()


@dataclass(frozen=True)
class Algorithm:
    name: str
    cls: str  # "module:Class": what trains it and what loads its artifacts
    family: Family
    hyperparameters: type[BaseModel]
    defaults: Mapping[str, Any]  # the `default` preset: every field of `hyperparameters`
    space: Space  # the HP baseline's box (wire format); each contains the default value
    constructor: tuple[str, ...]  # hyperparameters passed to the constructor as they are
    policy_keys: tuple[str, ...] = ("net_arch",)  # ... and those passed in policy_kwargs
    policy: str = "MlpPolicy"
    presets: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)  # besides `default`
    # Constructor arguments whose default here differs from the library's, and why (the
    # signature test holds every other constructor default to the library's).
    deviations: Mapping[str, str] = field(default_factory=dict)
    # Constructor arguments autorl does not expose, and why (the signature test needs every
    # argument to be exposed, set by the worker, or listed here).
    not_exposed: Mapping[str, str] = field(default_factory=dict)
    # Cross-field rule on complete hyperparameters (raises InvalidConfig).
    rule: Callable[[Mapping[str, Any]], None] | None = None
    # Searched dimensions that have no effect under these hyperparameters (left out of the box).
    unused: Callable[[Mapping[str, Any]], frozenset[str]] = lambda _hp: frozenset()
    # A variant class for some hyperparameters (PPO's adaptive KL penalty); None: `cls`.
    variant: Callable[[Mapping[str, Any]], str | None] = lambda _hp: None

    @property
    def library(self) -> str:
        return self.cls.split(":")[0].split(".")[0]

    def preset(self, name: str) -> Mapping[str, Any]:
        if name == "default":
            return self.defaults
        check_preset(name)
        if name not in self.presets:
            raise InvalidConfig(
                f"{self.name} has no {name!r} preset (the paper trained SAC and PPO only); "
                "use preset 'default'"
            )
        return self.presets[name]


# --- how each family's hyperparameters become a recipe -----------------------------------------


def _constructor_kwargs(algo: Algorithm, hp: Mapping[str, Any]) -> dict[str, Any]:
    kwargs = {k: hp[k] for k in algo.constructor}
    policy = {k: hp[k] for k in algo.policy_keys if hp.get(k) is not None}
    if "net_arch" in policy:
        policy["net_arch"] = list(policy["net_arch"])
    if policy:
        kwargs["policy_kwargs"] = policy
    return kwargs


def _replay_recipe(algo: Algorithm, hp: Mapping[str, Any], train_steps: int) -> Recipe:
    kwargs = _constructor_kwargs(algo, hp)
    # The buffer never holds more than the run's steps; a smaller one is the same run with less
    # memory (Humanoid's 1M x 348 observations would be 2.8 GB).
    kwargs["buffer_size"] = min(hp["buffer_size"], train_steps)
    noise = hp.get("action_noise_std")
    return Recipe(
        algo.variant(hp) or algo.cls,
        algo.policy,
        kwargs,
        gamma=hp["gamma"],
        action_noise_std=float(noise) if noise else None,
    )


def _rollout_recipe(algo: Algorithm, hp: Mapping[str, Any], train_steps: int) -> Recipe:
    kwargs = _constructor_kwargs(algo, hp)
    if "batch_size" in kwargs:
        kwargs["batch_size"] = rollout_batch_size(hp, algo.name.upper())  # None: the rollout
    if "max_grad_norm" in kwargs and hp["max_grad_norm"] is None:
        kwargs["max_grad_norm"] = math.inf  # clip_grad_norm_ with an infinite norm: no clipping
    return Recipe(
        algo.variant(hp) or algo.cls,
        algo.policy,
        kwargs,
        n_envs=hp["n_envs"],
        normalize=hp["normalize"],
        gamma=hp["gamma"],
    )


# The adaptive KL penalty's settings (worker/ppo_kl.py's KLPenaltyPPO), from our names.
_KL_KEYS = {
    "kl_beta": "kl_beta",
    "kl_tolerance": "kl_tolerance",
    "kl_cutoff_factor": "kl_cutoff_factor",
    "kl_cutoff_coef": "kl_cutoff_coef",
    "target_kl": "kl_target",
}
_KL_PPO = "autorl.worker.ppo_kl:KLPenaltyPPO"


def _ppo_recipe(algo: Algorithm, hp: Mapping[str, Any], train_steps: int) -> Recipe:
    out = _rollout_recipe(algo, hp, train_steps)
    if hp["kl_penalty"]:
        out.kwargs.update({sb3: hp[ours] for ours, sb3 in _KL_KEYS.items()})
        out.kwargs.pop("target_kl")
    return out


def _plain_recipe(algo: Algorithm, hp: Mapping[str, Any], train_steps: int) -> Recipe:
    return Recipe(algo.cls, algo.policy, _constructor_kwargs(algo, hp))


REPLAY = Family("replay", _replay_recipe, prefers_gpu=True, recipe_keys=("action_noise_std",))
ROLLOUT = Family("rollout", _rollout_recipe, recipe_keys=("n_envs", "normalize"))
PPO_FAMILY = Family(
    "rollout",
    _ppo_recipe,
    recipe_keys=("n_envs", "normalize", *(k for k in _KL_KEYS if k != "target_kl"), "kl_penalty"),
)
EVOLUTION = Family("evolution", _plain_recipe)


# --- the entries --------------------------------------------------------------------------------

# Arguments the worker sets itself (or that have no place in a reward study).
MANAGED = frozenset(
    {"self", "policy", "env", "seed", "device", "verbose", "policy_kwargs", "tensorboard_log"}
    | {"_init_setup_model", "action_noise"}
)
_SHARED_NOT_EXPOSED = {
    "replay_buffer_class": "the default buffer (no HER: these tasks have no goals)",
    "replay_buffer_kwargs": "the default buffer",
    "optimize_memory_usage": "off: the buffer is capped at the run's steps instead",
    "n_steps": "1-step returns, as the paper",
    "use_sde": "no gSDE: plain Gaussian exploration, as the paper",
    "sde_sample_freq": "no gSDE",
    "use_sde_at_warmup": "no gSDE",
    "stats_window_size": "logging only",
    "rollout_buffer_class": "the default buffer",
    "rollout_buffer_kwargs": "the default buffer",
    "target_update_interval": "every step",
    "target_entropy": "'auto' (-dim(A))",
    "clip_range_vf": "no value clipping",
    "normalize_advantage": "SB3's default",
    "rms_prop_eps": "SB3's default",
    "sub_sampling_factor": "SB3's default: every sample",
    "alive_bonus_offset": "0: R(theta) already holds the survival term",
}


def _not_exposed(*names: str) -> dict[str, str]:
    return {n: _SHARED_NOT_EXPOSED[n] for n in names}


_REPLAY_HIDDEN = _not_exposed(
    "replay_buffer_class",
    "replay_buffer_kwargs",
    "optimize_memory_usage",
    "n_steps",
    "stats_window_size",
)
_SDE = _not_exposed("use_sde", "sde_sample_freq", "use_sde_at_warmup")
_ROLLOUT_HIDDEN = _not_exposed(
    "use_sde", "sde_sample_freq", "stats_window_size", "rollout_buffer_class"
) | _not_exposed("rollout_buffer_kwargs")
_REPLAY_KEYS = (
    "learning_rate",
    "learning_starts",
    "batch_size",
    "tau",
    "gamma",
    "train_freq",
    "gradient_steps",
    "buffer_size",
)

# The HP baseline's boxes. Each contains the hand-tuned value; ranges follow rl-baselines3-zoo's
# tuner (rl_zoo3/hyperparams_opt.py: sample_sac_params, sample_ppo_params, sample_td3_params,
# sample_tqc_params, ...), narrowed where a value would make a trial far slower (SAC batch size)
# or is known to fail (gamma < 0.95 on 1000-step locomotion tasks: the effective horizon drops
# below 20 steps). The zoo draws learning rates up to 1 for off-policy learners; 1e-3 is the top
# of what trains on these tasks.
_LR = {"name": "learning_rate", "type": "float", "min": 1e-5, "max": 1e-3, "scale": "log"}
_GAMMA = {"name": "gamma", "type": "float", "min": 0.95, "max": 0.999}
_TAU = {"name": "tau", "type": "float", "min": 5e-4, "max": 5e-2, "scale": "log"}
_BATCH = {"name": "batch_size", "type": "int", "min": 32, "max": 512, "scale": "log"}
_GAE = {"name": "gae_lambda", "type": "float", "min": 0.8, "max": 1.0}
# zoo: noise_std in [0, 1] (normal or Ornstein-Uhlenbeck noise; autorl has normal noise only).
_NOISE = {"name": "action_noise_std", "type": "float", "min": 0.0, "max": 1.0}

SAC_SPACE: Space = (_LR, _GAMMA, _TAU, _BATCH)
PPO_SPACE: Space = (
    {**_LR},
    _GAMMA,
    {"name": "ent_coef", "type": "float", "min": 0.0, "max": 0.01},
    {"name": "clip_range", "type": "float", "min": 0.1, "max": 0.4},
    _GAE,
    {"name": "n_epochs", "type": "int", "min": 5, "max": 30},
)

SAC_DEFAULTS: dict[str, Any] = {
    "learning_rate": 3e-4,  # critic, actor and alpha learning rates are all 3e-4 in Table 5
    "gamma": 0.99,
    "tau": 0.005,
    "batch_size": 256,  # Table 5's "replay buffer size 256" is the batch size
    "buffer_size": 1_000_000,
    "learning_starts": 10_000,  # capped at a tenth of the training steps (effective_...)
    "train_freq": 1,  # target update period 1
    "gradient_steps": 1,
    "ent_coef": "auto",
    "net_arch": [256, 256],
}

PPO_DEFAULTS: dict[str, Any] = {
    "learning_rate": 1e-4,
    "gamma": 0.995,
    "ent_coef": 0.0,
    # SB3's PPO always clips; the paper's adaptive-KL PPO has no clipping (0.0). 0.2 is SB3's and
    # the PPO paper's default; target_kl stands in for the adaptive KL target (the `paper`
    # preset below has the KL penalty itself).
    "clip_range": 0.2,
    "target_kl": 0.01,
    # SB3's default. Not the paper's: TF-Agents' PPOAgent has use_gae=False (advantage = return -
    # value, i.e. lambda = 1; its lambda_value=0.95 is read only with use_gae=True).
    "gae_lambda": 0.95,
    "n_epochs": 25,
    "n_envs": 8,
    "n_steps": 256,  # per env: 8 x 256 = 2048 steps per iteration
    "batch_size": 64,
    "normalize": True,  # VecNormalize: observations and rewards
    "vf_coef": 0.5,
    "max_grad_norm": 0.5,  # None: no gradient clipping
    "net_arch": [64, 64],
    # The adaptive KL penalty (worker/ppo_kl.py), off here: see PPO_PAPER.
    "kl_penalty": False,
    "kl_beta": 1.0,  # initial beta
    "kl_tolerance": 0.3,  # beta changes when the mean KL leaves target_kl * (1 +- tolerance)
    "kl_cutoff_factor": 2.0,
    "kl_cutoff_coef": 100.0,
}

# The paper's PPO (Table 5, TF-Agents' PPOAgent and its MuJoCo example) as closely as SB3 allows;
# docs/rl.md has the mapping. batch_size None: one full-batch gradient step per epoch.
PPO_PAPER: dict[str, Any] = {
    **PPO_DEFAULTS,
    "kl_penalty": True,  # adaptive KL penalty, no ratio clipping (clip_range is not used)
    "target_kl": 0.01,  # the adaptive KL target
    "gae_lambda": 1.0,  # use_gae=False: advantage = discounted return - value
    "n_envs": 30,  # 30 episodes' worth of steps per iteration (Ant, Walker)
    "n_steps": 1000,  # = the episode length
    "batch_size": None,
    "n_epochs": 25,
    "max_grad_norm": None,  # TF-Agents' gradient_clipping=None
    "net_arch": [200, 100],  # TF-Agents' example: actor and value fc layers (200, 100)
}

_PAPER_SAC = {
    "learning_starts": "10k random steps (rl-zoo, TF-Agents' examples), capped at a tenth of "
    "the run",
}
_PAPER_PPO = {
    "learning_rate": "Table 5",
    "gamma": "Table 5",
    "n_steps": "8 envs x 256 steps = 2048 per iteration",
    "n_epochs": "Table 5",
    "target_kl": "stands in for the paper's adaptive KL target",
}


def _replay_defaults(**own: Any) -> dict[str, Any]:
    """SB3's replay defaults (SAC's signature; TD3's learning rate differs and is given)."""
    return {
        "learning_rate": 3e-4,
        "gamma": 0.99,
        "tau": 0.005,
        "batch_size": 256,
        "buffer_size": 1_000_000,
        "learning_starts": 100,
        "train_freq": 1,
        "gradient_steps": 1,
        "net_arch": None,
        **own,
    }


def _ppo_space(hp: Mapping[str, Any]) -> frozenset[str]:
    # No ratio clipping under the KL penalty: clip_range would be a dead dimension.
    return frozenset({"clip_range"}) if hp.get("kl_penalty") else frozenset()


def _ppo_rule(hp: Mapping[str, Any]) -> None:
    rollout_batch_size(hp)


def _tqc_rule(hp: Mapping[str, Any]) -> None:
    if hp["top_quantiles_to_drop_per_net"] >= hp["n_quantiles"]:
        raise InvalidConfig(
            f"TQC top_quantiles_to_drop_per_net={hp['top_quantiles_to_drop_per_net']} must be "
            f"less than n_quantiles={hp['n_quantiles']}"
        )


def _ars_rule(hp: Mapping[str, Any]) -> None:
    if hp["n_top"] is not None and hp["n_top"] > hp["n_delta"]:
        raise InvalidConfig(f"ARS n_top={hp['n_top']} must be at most n_delta={hp['n_delta']}")


def _a2c_rule(hp: Mapping[str, Any]) -> None:
    check_rollout(hp, "A2C")


def _batch_rule(name: str) -> Callable[[Mapping[str, Any]], None]:
    def rule(hp: Mapping[str, Any]) -> None:
        rollout_batch_size(hp, name)

    return rule


# The hyperparameters PPO and RecurrentPPO pass to their constructors as they are (one update).
_PPO_KEYS = (
    "learning_rate",
    "n_steps",
    "batch_size",
    "n_epochs",
    "gamma",
    "gae_lambda",
    "clip_range",
    "ent_coef",
    "vf_coef",
    "max_grad_norm",
    "target_kl",
)

_ROLLOUT_LIBRARY = {"n_envs": 1, "normalize": False, "net_arch": None}

_ENTRIES: tuple[Algorithm, ...] = (
    Algorithm(
        "sac",
        "stable_baselines3:SAC",
        REPLAY,
        SACHyperparameters,
        SAC_DEFAULTS,
        SAC_SPACE,
        (*_REPLAY_KEYS, "ent_coef"),
        presets={"paper": SAC_DEFAULTS},  # SAC's defaults already are the paper's (docs/rl.md)
        deviations=_PAPER_SAC,
        not_exposed={**_REPLAY_HIDDEN, **_SDE}
        | _not_exposed("target_update_interval")
        | _not_exposed("target_entropy"),
    ),
    Algorithm(
        "ppo",
        "stable_baselines3:PPO",
        PPO_FAMILY,
        PPOHyperparameters,
        PPO_DEFAULTS,
        PPO_SPACE,
        _PPO_KEYS,
        presets={"paper": PPO_PAPER},
        deviations=_PAPER_PPO,
        not_exposed=_ROLLOUT_HIDDEN | _not_exposed("clip_range_vf", "normalize_advantage"),
        rule=_ppo_rule,
        unused=_ppo_space,
        variant=lambda hp: _KL_PPO if hp["kl_penalty"] else None,
    ),
    Algorithm(
        "td3",
        "stable_baselines3:TD3",
        REPLAY,
        TD3Hyperparameters,
        _replay_defaults(
            learning_rate=1e-3,
            policy_delay=2,
            target_policy_noise=0.2,
            target_noise_clip=0.5,
            # SB3 has no exploration noise by default; TD3's paper and rl-zoo's MuJoCo settings
            # add N(0, 0.1).
            action_noise_std=0.1,
        ),
        (_LR, _GAMMA, _TAU, _BATCH, _NOISE),
        (*_REPLAY_KEYS, "policy_delay", "target_policy_noise", "target_noise_clip"),
        not_exposed=_REPLAY_HIDDEN,
    ),
    Algorithm(
        "ddpg",
        "stable_baselines3:DDPG",
        REPLAY,
        DDPGHyperparameters,
        _replay_defaults(learning_rate=1e-3, action_noise_std=0.1),
        (_LR, _GAMMA, _TAU, _BATCH, _NOISE),
        _REPLAY_KEYS,
        not_exposed={k: v for k, v in _REPLAY_HIDDEN.items() if k != "stats_window_size"},
    ),
    Algorithm(
        "tqc",
        "sb3_contrib:TQC",
        REPLAY,
        TQCHyperparameters,
        _replay_defaults(
            ent_coef="auto", top_quantiles_to_drop_per_net=2, n_quantiles=25, n_critics=2
        ),
        (
            *SAC_SPACE,
            # zoo: n_quantiles in [5, 50], top_quantiles_to_drop_per_net in [0, n_quantiles-1];
            # with the library's 25 quantiles fixed, dropping more than 5 of them per net leaves
            # little of the distribution.
            {"name": "top_quantiles_to_drop_per_net", "type": "int", "min": 0, "max": 5},
        ),
        (*_REPLAY_KEYS, "ent_coef", "top_quantiles_to_drop_per_net"),
        policy_keys=("net_arch", "n_quantiles", "n_critics"),
        not_exposed={**_REPLAY_HIDDEN, **_SDE}
        | _not_exposed("target_update_interval", "target_entropy"),
        rule=_tqc_rule,
    ),
    Algorithm(
        "crossq",
        "sb3_contrib:CrossQ",
        REPLAY,
        CrossQHyperparameters,
        {
            key: value
            for key, value in _replay_defaults(
                learning_rate=1e-3, ent_coef="auto", policy_delay=3
            ).items()
            if key != "tau"  # no target networks: batch renormalization instead
        },
        (_LR, _GAMMA, _BATCH),
        (*(k for k in _REPLAY_KEYS if k != "tau"), "ent_coef", "policy_delay"),
        not_exposed={**_REPLAY_HIDDEN, **_SDE} | _not_exposed("target_entropy"),
    ),
    Algorithm(
        "a2c",
        "stable_baselines3:A2C",
        ROLLOUT,
        A2CHyperparameters,
        {
            "learning_rate": 7e-4,
            "gamma": 0.99,
            "gae_lambda": 1.0,
            "n_steps": 5,
            "ent_coef": 0.0,
            "vf_coef": 0.5,
            "max_grad_norm": 0.5,
            "use_rms_prop": True,
            "normalize_advantage": False,
            **_ROLLOUT_LIBRARY,
        },
        (
            # zoo (sample_a2c_params): learning rate 1e-5..2e-3, 1 - gae_lambda 1e-4..0.1.
            {**_LR, "max": 2e-3},
            _GAMMA,
            _GAE,
            {"name": "ent_coef", "type": "float", "min": 0.0, "max": 0.01},
        ),
        (
            "learning_rate",
            "n_steps",
            "gamma",
            "gae_lambda",
            "ent_coef",
            "vf_coef",
            "max_grad_norm",
            "use_rms_prop",
            "normalize_advantage",
        ),
        not_exposed=_ROLLOUT_HIDDEN | _not_exposed("rms_prop_eps"),
        rule=_a2c_rule,
    ),
    Algorithm(
        "trpo",
        "sb3_contrib:TRPO",
        ROLLOUT,
        TRPOHyperparameters,
        {
            "learning_rate": 1e-3,
            "gamma": 0.99,
            "gae_lambda": 0.95,
            "n_steps": 2048,
            "batch_size": 128,
            "target_kl": 0.01,
            "n_critic_updates": 10,
            "cg_max_steps": 15,
            "cg_damping": 0.1,
            "line_search_shrinking_factor": 0.8,
            "line_search_max_iter": 10,
            **_ROLLOUT_LIBRARY,
        },
        (
            # zoo (sample_trpo_params): target_kl 0.001..0.1, n_critic_updates and cg_max_steps
            # 5..30, gae_lambda 0.8..1.
            {**_LR, "max": 1e-2},
            _GAMMA,
            _GAE,
            {"name": "target_kl", "type": "float", "min": 1e-3, "max": 0.1, "scale": "log"},
            {"name": "n_critic_updates", "type": "int", "min": 5, "max": 30},
            {"name": "cg_max_steps", "type": "int", "min": 5, "max": 30},
        ),
        (
            "learning_rate",
            "n_steps",
            "batch_size",
            "gamma",
            "gae_lambda",
            "target_kl",
            "n_critic_updates",
            "cg_max_steps",
            "cg_damping",
            "line_search_shrinking_factor",
            "line_search_max_iter",
        ),
        not_exposed=_ROLLOUT_HIDDEN | _not_exposed("normalize_advantage", "sub_sampling_factor"),
        rule=_batch_rule("TRPO"),
    ),
    Algorithm(
        "recurrent_ppo",
        "sb3_contrib:RecurrentPPO",
        ROLLOUT,
        RecurrentPPOHyperparameters,
        {
            "learning_rate": 3e-4,
            "gamma": 0.99,
            "gae_lambda": 0.95,
            "n_steps": 128,
            "batch_size": 128,
            "n_epochs": 10,
            "clip_range": 0.2,
            "target_kl": None,
            "ent_coef": 0.0,
            "vf_coef": 0.5,
            "max_grad_norm": 0.5,
            "lstm_hidden_size": 256,
            **_ROLLOUT_LIBRARY,
        },
        # zoo: sample_ppo_lstm_params is sample_ppo_params.
        PPO_SPACE,
        _PPO_KEYS,
        policy_keys=("net_arch", "lstm_hidden_size"),
        policy="MlpLstmPolicy",
        not_exposed=_not_exposed("use_sde", "sde_sample_freq", "stats_window_size")
        | _not_exposed("clip_range_vf", "normalize_advantage"),
        rule=_batch_rule("RecurrentPPO"),
    ),
    Algorithm(
        "ars",
        "sb3_contrib:ARS",
        EVOLUTION,
        ARSHyperparameters,
        {
            "learning_rate": 0.02,
            "n_delta": 8,
            "n_top": None,
            "delta_std": 0.05,
            "zero_policy": True,
            "n_eval_episodes": 1,
            "net_arch": None,
        },
        (
            # zoo (sample_ars_params): n_delta 4..64, delta_std 0.01..0.3, learning rate from
            # 1e-5 (up to 1; 0.2 is the top that trains here).
            {"name": "learning_rate", "type": "float", "min": 1e-3, "max": 0.2, "scale": "log"},
            {"name": "n_delta", "type": "int", "min": 4, "max": 64, "scale": "log"},
            {"name": "delta_std", "type": "float", "min": 0.01, "max": 0.3, "scale": "log"},
        ),
        ("learning_rate", "n_delta", "n_top", "delta_std", "zero_policy", "n_eval_episodes"),
        not_exposed=_not_exposed("stats_window_size", "alive_bonus_offset"),
        rule=_ars_rule,
    ),
)

ALGORITHMS: dict[str, Algorithm] = {a.name: a for a in _ENTRIES}


def get_algorithm(name: str) -> Algorithm:
    algo = ALGORITHMS.get(name) if isinstance(name, str) else None
    if algo is None:
        raise InvalidConfig(f"unknown algorithm {name!r}; use one of {list(ALGORITHMS)}")
    return algo


def check_algorithm(algorithm: str) -> str:
    return get_algorithm(algorithm).name


def check_preset(preset: str) -> str:
    if preset not in PRESETS:
        raise InvalidConfig(f"unknown preset {preset!r}; use one of {list(PRESETS)}")
    return preset


def hyperparameter_space(algorithm: str) -> list[dict[str, Any]]:
    """The HP baseline's search space for `algorithm`, in the wire format (a fresh copy)."""
    return [dict(p) for p in get_algorithm(algorithm).space]


def hand_tuned_hyperparameters(algorithm: str, preset: str = "default") -> dict[str, Any]:
    """The hand-tuned values of the HP search space's parameters (the HP study's seed trial)."""
    algo = get_algorithm(algorithm)
    values = algo.preset(preset)
    return {p["name"]: values[p["name"]] for p in algo.space}


def defaults(
    algorithm: str, overrides: Mapping[str, Any] | None = None, preset: str = "default"
) -> dict[str, Any]:
    """The hand-tuned hyperparameters of `preset` with `overrides` applied (a fresh dict)."""
    out = dict(get_algorithm(algorithm).preset(preset))
    out.update(overrides or {})
    return out


def check_rules(algorithm: str, hp: Mapping[str, Any]) -> None:
    """The algorithm's cross-field rule on complete hyperparameters (InvalidConfig)."""
    rule = get_algorithm(algorithm).rule
    if rule is not None:
        rule(hp)


def effective_hyperparameters(
    algorithm: str, preset: str, overrides: Mapping[str, Any], train_steps: int
) -> dict[str, Any]:
    """What a trial trains with: the preset's values with `overrides` (the study's fixed ones,
    then an HP trial's parameters), checked by the algorithm's rule."""
    hp = defaults(algorithm, overrides, preset)
    if "learning_starts" in hp and "learning_starts" not in overrides:
        # 10k random steps (rl-zoo, TF-Agents' examples) are 0.5% of the paper's 2M-step runs but
        # would be all of a short one; never spend more than a tenth of the run on them.
        hp["learning_starts"] = min(hp["learning_starts"], train_steps // 10)
    check_rules(algorithm, hp)
    return hp


def recipe(algorithm: str, hp: Mapping[str, Any], train_steps: int) -> Recipe:
    """How to build a model for complete hyperparameters `hp` (effective_hyperparameters)."""
    algo = get_algorithm(algorithm)
    return algo.family.recipe(algo, hp, train_steps)
