"""Each algorithm's hyperparameters as a pydantic model: the fixed overrides of a study and an HP
trial's parameters, type- and range-checked before anything trains.

The names are the SB3 / sb3-contrib constructors' keyword arguments (or their policies', such as
`net_arch`), plus a few of autorl's own that say how the worker builds the run (`n_envs`,
`normalize`, `action_noise_std`, PPO's `kl_*`). rl/algorithms.py says which is which, and
tests/test_algorithms.py compares that with the real constructors' signatures.

Torch-free (pydantic only): the CLI checks hyperparameters on client-only installs.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Any, ClassVar, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StrictBool,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from .tasks import InvalidConfig

__all__ = [
    "A2CHyperparameters",
    "ARSHyperparameters",
    "CrossQHyperparameters",
    "DDPGHyperparameters",
    "Int",
    "PPOHyperparameters",
    "PositiveInt",
    "RecurrentPPOHyperparameters",
    "SACHyperparameters",
    "TD3Hyperparameters",
    "TQCHyperparameters",
    "TRPOHyperparameters",
    "rollout_batch_size",
]


def _plain_number(value: Any) -> Any:
    # JSON's true and "3" are not numbers here (pydantic's lax mode would take them).
    if isinstance(value, (bool, str)):
        raise PydanticCustomError("number_type", "must be a number")
    return value


def _ent_coef(value: Any) -> Any:
    return value if value == "auto" else _plain_number(value)


# Field types, also for the models built on these (rl/spec.py, experiments/experiment.py).
Int = Annotated[int, BeforeValidator(_plain_number)]
Number = Annotated[float, BeforeValidator(_plain_number), Field(allow_inf_nan=False)]
PositiveInt = Annotated[Int, Field(ge=1)]
NonNegativeInt = Annotated[Int, Field(ge=0)]
Positive = Annotated[Number, Field(gt=0)]
NonNegative = Annotated[Number, Field(ge=0)]
Fraction = Annotated[Number, Field(gt=0, le=1)]
OpenFraction = Annotated[Number, Field(gt=0, lt=1)]

# Sizes a worker must hold in memory, bounded where a study is created (and again by the worker,
# for a study stored before the bounds): a size past them cannot fit on any machine a worker
# runs on, and used to end the worker instead of the trial (issue 18: n_steps = 10**10 asked
# numpy for 6.4 TiB). Each is far past what anyone trains with:
# - a layer's width, 4096, and 8 layers: SB3's MLPs are 64-1024 wide and 2-3 deep (the paper's
#   256 x 256); at 4096 x 4096 a layer is 16.8M parameters, and a SAC policy (actor, two
#   critics, their targets, Adam's two moments) of 8 such layers ~2.7 GB of float32;
# - an on-policy rollout, n_steps * n_envs <= 2M steps, 70x the paper's 30 x 1000: SB3's
#   RolloutBuffer keeps each step's observation (float64 from MuJoCo: 2.8 KB on Humanoid's 348
#   dimensions), action and 6 scalars, so 2M steps are ~6 GB;
# - a replay buffer, 5M transitions, 5x the paper's 1M: an observation and the next one are
#   5.6 KB a transition on Humanoid, ~28 GB; its batch, 65536 (the paper's is 256).
MAX_WIDTH = 4096
MAX_LAYERS = 8
MAX_ROLLOUT = 2_000_000
MAX_BUFFER = 5_000_000
MAX_SAC_BATCH = 65_536

Width = Annotated[PositiveInt, Field(le=MAX_WIDTH)]
NetArch = Annotated[list[Width], Field(min_length=1, max_length=MAX_LAYERS)]

# Every field defaults to None, "not set": overrides are dumped with exclude_unset, so only the
# keys a user gave reach `algorithms.defaults`. Only the fields in `_nullable` take None as a
# value (for `net_arch`, None is the library's own network).


class _Overrides(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    _nullable: ClassVar[frozenset[str]] = frozenset()

    @model_validator(mode="before")
    @classmethod
    def _no_nulls(cls, data: Any) -> Any:
        if isinstance(data, Mapping):
            null = [k for k, v in data.items() if v is None and k not in cls._nullable]
            if null:
                raise PydanticCustomError(
                    "rule", "{keys} must be a value, not null", {"keys": ", ".join(null)}
                )
        return data


# --- off-policy learners with a replay buffer (SAC, TQC, TD3, DDPG, CrossQ) --------------------


class _Replay(_Overrides):
    learning_rate: Positive | None = None
    gamma: Fraction | None = None
    batch_size: Annotated[PositiveInt, Field(le=MAX_SAC_BATCH)] | None = None
    buffer_size: Annotated[PositiveInt, Field(le=MAX_BUFFER)] | None = None
    learning_starts: NonNegativeInt | None = None
    train_freq: PositiveInt | None = None
    gradient_steps: PositiveInt | None = None
    net_arch: NetArch | None = None


class _Polyak(_Overrides):
    tau: Fraction | None = None


class _Entropy(_Overrides):
    ent_coef: Annotated[float | Literal["auto"], BeforeValidator(_ent_coef)] | None = None

    @field_validator("ent_coef")
    @classmethod
    def _ent_coef_range(cls, value: Any) -> Any:
        if value != "auto" and not 0 <= value < float("inf"):
            raise ValueError("must be 'auto' or a finite number >= 0")
        return value


class _Noise(_Overrides):
    # Gaussian exploration noise on the actions (SB3's NormalActionNoise), in units of the action
    # space; 0: none.
    action_noise_std: NonNegative | None = None


class SACHyperparameters(_Replay, _Polyak, _Entropy):
    pass


class TQCHyperparameters(SACHyperparameters):
    _nullable = frozenset({"net_arch"})
    top_quantiles_to_drop_per_net: NonNegativeInt | None = None
    n_quantiles: PositiveInt | None = None
    n_critics: PositiveInt | None = None


class DDPGHyperparameters(_Replay, _Polyak, _Noise):
    _nullable = frozenset({"net_arch"})


class TD3Hyperparameters(DDPGHyperparameters):
    policy_delay: PositiveInt | None = None
    target_policy_noise: NonNegative | None = None
    target_noise_clip: NonNegative | None = None


class CrossQHyperparameters(_Replay, _Entropy):
    _nullable = frozenset({"net_arch"})
    policy_delay: PositiveInt | None = None


# --- on-policy learners (PPO, RecurrentPPO, A2C, TRPO) ----------------------------------------


class _Rollout(_Overrides):
    learning_rate: Positive | None = None
    gamma: Fraction | None = None
    gae_lambda: Annotated[Number, Field(ge=0, le=1)] | None = None
    n_envs: Annotated[Int, Field(ge=1, le=256)] | None = None
    n_steps: Annotated[Int, Field(ge=2)] | None = None
    normalize: StrictBool | None = None  # VecNormalize: observations and rewards
    net_arch: NetArch | None = None


class _ActorCritic(_Overrides):
    ent_coef: NonNegative | None = None
    vf_coef: NonNegative | None = None
    max_grad_norm: Positive | None = None  # None: no gradient clipping


class _Clipped(_Overrides):
    clip_range: Positive | None = None
    target_kl: Positive | None = None  # None: no KL early stop
    n_epochs: PositiveInt | None = None
    batch_size: PositiveInt | None = None  # None: the whole rollout (full-batch epochs)


class PPOHyperparameters(_Rollout, _ActorCritic, _Clipped):
    _nullable = frozenset({"target_kl", "batch_size", "max_grad_norm"})
    kl_penalty: StrictBool | None = None  # the adaptive KL penalty instead of clipping
    kl_beta: Positive | None = None
    kl_tolerance: OpenFraction | None = None
    kl_cutoff_factor: NonNegative | None = None
    kl_cutoff_coef: NonNegative | None = None


class RecurrentPPOHyperparameters(_Rollout, _ActorCritic, _Clipped):
    _nullable = frozenset({"target_kl", "batch_size", "max_grad_norm", "net_arch"})
    lstm_hidden_size: PositiveInt | None = None


class A2CHyperparameters(_Rollout, _ActorCritic):
    _nullable = frozenset({"max_grad_norm", "net_arch"})
    use_rms_prop: StrictBool | None = None
    normalize_advantage: StrictBool | None = None


class TRPOHyperparameters(_Rollout):
    _nullable = frozenset({"batch_size", "net_arch"})
    batch_size: PositiveInt | None = None  # the value function's minibatch; None: the rollout
    target_kl: Positive | None = None  # the trust region: max KL per update
    n_critic_updates: PositiveInt | None = None
    cg_max_steps: PositiveInt | None = None
    cg_damping: Positive | None = None
    line_search_shrinking_factor: OpenFraction | None = None
    line_search_max_iter: PositiveInt | None = None


# --- evolution strategies (ARS) ----------------------------------------------------------------


class ARSHyperparameters(_Overrides):
    _nullable = frozenset({"n_top", "net_arch"})
    learning_rate: Positive | None = None
    n_delta: PositiveInt | None = None
    n_top: PositiveInt | None = None  # None: all n_delta directions
    delta_std: Positive | None = None
    zero_policy: StrictBool | None = None
    n_eval_episodes: PositiveInt | None = None
    net_arch: NetArch | None = None


# --- cross-field rules (complete hyperparameters) ----------------------------------------------


def rollout_batch_size(hp: Mapping[str, Any], name: str = "PPO") -> int:
    """The minibatch size of an on-policy learner (batch_size None: the whole rollout).

    SB3 needs it > 1 and a divisor of the rollout, n_steps * n_envs (TRPO warns otherwise); else
    InvalidConfig saying which values would do. A rollout over MAX_ROLLOUT steps is refused
    first."""
    rollout = check_rollout(hp, name)
    batch = rollout if hp["batch_size"] is None else hp["batch_size"]
    if batch >= 2 and rollout % batch == 0:
        return int(batch)
    near = sorted(_divisors(rollout), key=lambda d: abs(d - batch))[:3]
    raise InvalidConfig(
        f"{name} batch_size={batch} must be > 1 and divide the rollout n_steps * n_envs = "
        f"{hp['n_steps']} * {hp['n_envs']} = {rollout}: set batch_size to a divisor such as "
        f"{', '.join(map(str, sorted(near)))}, or to {rollout} (one full batch per epoch, as "
        "the paper), or change n_steps or n_envs"
    )


def check_rollout(hp: Mapping[str, Any], name: str) -> int:
    """The rollout's size, n_steps * n_envs; InvalidConfig past MAX_ROLLOUT."""
    rollout = int(hp["n_steps"] * hp["n_envs"])
    if rollout > MAX_ROLLOUT:
        raise InvalidConfig(
            f"{name}'s rollout n_steps * n_envs = {hp['n_steps']} * {hp['n_envs']} = {rollout} "
            f"steps is over the {MAX_ROLLOUT:,} a worker can hold in memory: lower n_steps "
            "or n_envs"
        )
    return rollout


def _divisors(n: int) -> list[int]:
    small = [d for d in range(2, int(n**0.5) + 1) if n % d == 0]
    return sorted({*small, *(n // d for d in small), n} - {1})
