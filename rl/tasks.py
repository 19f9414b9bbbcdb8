"""The task registry: each task's reward components, task objective and search spaces.

Dependency-free on purpose (no numpy, torch, gymnasium or SB3): the CLI imports it to build
study definitions on machines that have only the client installed. The worker's own errors live
here for the same reason, so that every module of the worker, light or heavy, can raise them.

Components are the paper's four (Table 2): achievement, cost, impact, survival. Each is read from
one key of the step's `info` *as gymnasium reports it*, i.e. already multiplied by the env's own
default weight and signed (costs are <= 0), so that the proxy reward

    R(theta) = sum_k theta_k * component_k

with every theta_k = 1 is exactly the env's standard reward. theta is a multiplier on the
hand-tuned weight, not the weight itself.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

ObjectiveKind = Literal["distance", "height"]
Algorithm = Literal["sac", "ppo"]
Box = Literal["default", "paper"]

ALGORITHMS: tuple[str, ...] = ("sac", "ppo")
PRESETS: tuple[str, ...] = ("default", "paper")
BOXES: tuple[str, ...] = ("default", "paper")
COMPONENT_NAMES: tuple[str, ...] = ("achievement", "cost", "impact", "survival")


class InvalidConfig(ValueError):
    """A study config, or a trial's parameters, that the worker cannot run."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class Diverged(ArithmeticError):
    """Training produced NaN/inf (losses, actions, observations, rewards or weights).

    The worker completes such a trial as infeasible, with `reason` as the infeasible reason.
    """

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class Box1D:
    """One multiplier's search range, in the wire format's terms."""

    min: float
    max: float
    scale: Literal["linear", "log"] = "linear"


# Why these ranges (multipliers of gymnasium's hand-tuned weights; all contain 1):
# - achievement, survival: linear [0, 2]. The forward/height term and the alive bonus are of the
#   same order per step on every task, so the relative weight is what matters; 0 switches a term
#   off (the paper's tuned survival weights were often ~0.01-0.05, Tables 6-7) and 2 doubles it.
# - cost, impact: log [0.01, 100]. Penalties whose hand-tuned weight may be far off: under random
#   actions Walker's control cost is ~0.2% of its alive bonus per step, Humanoid's ~2%, Ant's
#   ~130% (measured). A [0, 2] box could never make Walker's or Humanoid's cost matter, nor cut
#   Ant's by more than half; a log box spends equal effort on each decade, with 1 in the middle.
#   The low end 0.01 is "practically off".
ACHIEVEMENT_BOX = Box1D(0.0, 2.0)
SURVIVAL_BOX = Box1D(0.0, 2.0)
PENALTY_BOX = Box1D(0.01, 100.0, "log")
# The paper's box (Section 4 and Tables 6-7: every tuned weight lies in [0, 1]); the hand-tuned
# reward is its corner.
PAPER_BOX = Box1D(0.0, 1.0)


@dataclass(frozen=True)
class Component:
    """One reward term. `info_key` None means a constant per-step `constant` (Standup's +1)."""

    name: str
    info_key: str | None
    description: str
    box: Box1D
    constant: float = 0.0


@dataclass(frozen=True)
class Task:
    env_id: str
    components: tuple[Component, ...]
    objective: ObjectiveKind
    max_episode_steps: int = 1000
    in_paper: bool = False

    @property
    def component_names(self) -> list[str]:
        return [c.name for c in self.components]

    def component(self, name: str) -> Component:
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(name)


def _forward(what: str = "forward velocity (info reward_forward)") -> Component:
    return Component("achievement", "reward_forward", what, ACHIEVEMENT_BOX)


def _ctrl(key: str = "reward_ctrl") -> Component:
    return Component("cost", key, f"control cost (info {key}, <= 0)", PENALTY_BOX)


def _contact(key: str, what: str) -> Component:
    return Component("impact", key, f"{what} (info {key}, <= 0)", PENALTY_BOX)


def _alive() -> Component:
    return Component(
        "survival", "reward_survive", "alive bonus (info reward_survive)", SURVIVAL_BOX
    )


TASKS: dict[str, Task] = {
    t.env_id: t
    for t in (
        Task(
            "Ant-v5",
            (_forward(), _ctrl(), _contact("reward_contact", "contact cost"), _alive()),
            "distance",
            in_paper=True,
        ),
        Task("Walker2d-v5", (_forward(), _ctrl(), _alive()), "distance", in_paper=True),
        Task(
            "HumanoidStandup-v5",
            (
                Component(
                    "achievement",
                    "reward_linup",
                    "height rate qpos[2] / timestep (info reward_linup)",
                    ACHIEVEMENT_BOX,
                ),
                _ctrl("reward_quadctrl"),
                _contact("reward_impact", "quadratic impact cost"),
                # gymnasium adds +1 per step and reports it under no info key.
                Component("survival", None, "constant +1 per step", SURVIVAL_BOX, 1.0),
            ),
            "height",
            in_paper=True,
        ),
        Task(
            "Humanoid-v5",
            (
                _forward("centre-of-mass forward velocity (info reward_forward)"),
                _ctrl(),
                _contact("reward_contact", "contact cost"),
                _alive(),
            ),
            "distance",
            in_paper=True,
        ),
        Task("Hopper-v5", (_forward(), _ctrl(), _alive()), "distance"),
        Task("HalfCheetah-v5", (_forward(), _ctrl()), "distance"),
        Task("Swimmer-v5", (_forward(), _ctrl()), "distance"),
    )
}


def get_task(env_id: str) -> Task:
    task = TASKS.get(env_id) if isinstance(env_id, str) else None
    if task is None:
        raise InvalidConfig(f"unknown task {env_id!r}; known tasks: {sorted(TASKS)}")
    return task


def standard_weights(env_id: str) -> dict[str, float]:
    """The multipliers that reproduce the hand-tuned (standard) reward: all 1."""
    return dict.fromkeys(get_task(env_id).component_names, 1.0)


def reward_space(env_id: str, box: str = "default") -> list[dict[str, Any]]:
    """The reward-multiplier search space of a task, in the wire format."""
    if box not in BOXES:
        raise InvalidConfig(f"unknown box {box!r}; use one of {list(BOXES)}")
    out = []
    for c in get_task(env_id).components:
        b = PAPER_BOX if box == "paper" else c.box
        spec: dict[str, Any] = {"name": c.name, "type": "float", "min": b.min, "max": b.max}
        if b.scale == "log":
            spec["scale"] = "log"
        out.append(spec)
    return out


# --- learning hyperparameters ---------------------------------------------------------------

# The hand-tuned (HT) defaults, paper Table 5 mapped onto SB3 (docs/rl.md has the table and the
# reasons). Plain values so that the CLI can seed an HP study without torch.
SAC_DEFAULTS: dict[str, Any] = {
    "learning_rate": 3e-4,  # critic, actor and alpha learning rates are all 3e-4 in Table 5
    "gamma": 0.99,
    "tau": 0.005,
    "batch_size": 256,  # Table 5's "replay buffer size 256" is the batch size
    "buffer_size": 1_000_000,
    "learning_starts": 10_000,  # capped at a tenth of the training steps (training.py)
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
    # The adaptive KL penalty (training.KLPenaltyPPO), off here: see PPO_PAPER.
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

DEFAULTS: dict[str, dict[str, Any]] = {"sac": SAC_DEFAULTS, "ppo": PPO_DEFAULTS}
# SAC's defaults already are the paper's (docs/rl.md): its `paper` preset is the same.
PRESET_DEFAULTS: dict[str, dict[str, dict[str, Any]]] = {
    "default": DEFAULTS,
    "paper": {"sac": SAC_DEFAULTS, "ppo": PPO_PAPER},
}

# The HP baseline's search spaces. Names are SB3's keyword arguments. Each box contains the
# hand-tuned value; ranges are the usual ones of rl-baselines3-zoo's tuner, narrowed where a value
# would make a trial far slower (SAC batch size) or is known to fail (gamma < 0.95 on 1000-step
# locomotion tasks: the effective horizon drops below 20 steps).
SAC_SPACE: list[dict[str, Any]] = [
    {"name": "learning_rate", "type": "float", "min": 1e-5, "max": 1e-3, "scale": "log"},
    {"name": "gamma", "type": "float", "min": 0.95, "max": 0.999},
    {"name": "tau", "type": "float", "min": 5e-4, "max": 5e-2, "scale": "log"},
    {"name": "batch_size", "type": "int", "min": 32, "max": 512, "scale": "log"},
]

PPO_SPACE: list[dict[str, Any]] = [
    {"name": "learning_rate", "type": "float", "min": 1e-5, "max": 1e-3, "scale": "log"},
    {"name": "gamma", "type": "float", "min": 0.95, "max": 0.999},
    {"name": "ent_coef", "type": "float", "min": 0.0, "max": 0.01},
    {"name": "clip_range", "type": "float", "min": 0.1, "max": 0.4},
    {"name": "gae_lambda", "type": "float", "min": 0.8, "max": 1.0},
    {"name": "n_epochs", "type": "int", "min": 5, "max": 30},
]

SPACES: dict[str, list[dict[str, Any]]] = {"sac": SAC_SPACE, "ppo": PPO_SPACE}


def check_algorithm(algorithm: str) -> str:
    if algorithm not in ALGORITHMS:
        raise InvalidConfig(f"unknown algorithm {algorithm!r}; use one of {list(ALGORITHMS)}")
    return algorithm


def hyperparameter_space(algorithm: str) -> list[dict[str, Any]]:
    """The HP baseline's search space for `algorithm`, in the wire format (a fresh copy)."""
    return [dict(p) for p in SPACES[check_algorithm(algorithm)]]


def check_preset(preset: str) -> str:
    if preset not in PRESETS:
        raise InvalidConfig(f"unknown preset {preset!r}; use one of {list(PRESETS)}")
    return preset


def hand_tuned_hyperparameters(algorithm: str, preset: str = "default") -> dict[str, Any]:
    """The hand-tuned values of the HP search space's parameters (the HP study's seed trial)."""
    defaults = PRESET_DEFAULTS[check_preset(preset)][check_algorithm(algorithm)]
    return {p["name"]: defaults[p["name"]] for p in SPACES[algorithm]}


def defaults(
    algorithm: str, overrides: Mapping[str, Any] | None = None, preset: str = "default"
) -> dict[str, Any]:
    """The hand-tuned hyperparameters of `preset` with `overrides` applied (a fresh dict)."""
    out = dict(PRESET_DEFAULTS[check_preset(preset)][check_algorithm(algorithm)])
    out.update(overrides or {})
    return out
