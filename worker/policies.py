"""A trained policy, and its artifact: packed by the worker, rebuilt by whoever evaluates it.

The artifact (format `autorl-policy/2`, the container in worker/artifact.py) holds tensors and
plain data only:
- meta.json: what the worker trained with (task, algorithm, config, weights, hyperparameters,
  seed, steps, versions, the spaces' shapes);
- state.json + state.safetensors: the SB3 model's state dicts (policy and optimizers), its
  torch variables (SAC's log_ent_coef) and the plain attributes its algorithm keeps (`Kind`);
- normalizer.json: the VecNormalize statistics (obs_rms mean/var/count, ret_rms, clip, epsilon,
  gamma), where the run normalized observations.
Loading runs nothing from it: the model is rebuilt from the study's settings (the config and
the trial's parameters, checked against what meta.json says was trained; the spaces from the
task's own env), then its tensors are loaded after their names, shapes and dtypes were checked
against the rebuilt model's. `export_sb3` writes a standard SB3 model.zip (and vecnormalize.pkl)
from those safe parts, on the user's side: SB3's own format, pickles, for SB3's tools.

The rebuild is generic over algorithms: `ALGORITHMS` maps an algorithm's name to its `Kind`
(the SB3 class for given hyperparameters, and the attributes to keep); a new algorithm is one
entry there.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.utils import FloatSchedule
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from autorl.rl.algorithms import ALGORITHMS as REGISTRY
from autorl.rl.algorithms import defaults, get_algorithm
from autorl.rl.rewards import make_task_env
from autorl.rl.spec import StudyConfig, check_hyperparameters, check_parameters, validate_config
from autorl.rl.tasks import InvalidConfig, Task

from .algorithms import import_class
from .artifact import (
    META,
    NORMALIZER,
    POLICY_FORMAT,
    POLICY_MEMBERS,
    STATE,
    TENSORS,
    ArtifactError,
    flatten,
    pack,
    read_policy_meta,
    restore,
    unpack,
)

__all__ = [
    "ALGORITHMS",
    "ArtifactError",
    "Kind",
    "ObsNormalizer",
    "Policy",
    "export_sb3",
    "load_model",
    "load_policy",
    "pack_artifact",
]


@dataclass(frozen=True)
class Kind:
    """How to rebuild one algorithm's model: its SB3 class for given (complete) hyperparameters,
    and the plain attributes its training changes that the artifact keeps (SB3 keeps them in
    its pickled `data`)."""

    sb3_class: Callable[[Mapping[str, Any]], type[BaseAlgorithm]]
    attributes: Callable[[Mapping[str, Any]], tuple[str, ...]] = lambda hp: ()


_COUNTERS = ("num_timesteps", "_n_updates")


def _kind(name: str) -> Kind:
    """An algorithm of the registry (rl/algorithms.py): its class, or its variant's for these
    hyperparameters (PPO's KL penalty), as training builds it."""
    algo = get_algorithm(name)

    def sb3_class(hp: Mapping[str, Any]) -> type[BaseAlgorithm]:
        return import_class(algo.variant(hp) or algo.cls)

    return Kind(sb3_class)


ALGORITHMS: dict[str, Kind] = {
    # ARS counts no updates of its own beyond these; TQC's and SAC's entropy coefficient is a
    # torch variable (saved apart); KLPenaltyPPO's beta adapts during training.
    **{name: Kind(_kind(name).sb3_class, lambda hp: _COUNTERS) for name in REGISTRY},
    "ppo": Kind(
        _kind("ppo").sb3_class,
        lambda hp: (*_COUNTERS, "kl_beta") if hp["kl_penalty"] else _COUNTERS,
    ),
}


class Normalizer(Protocol):
    def normalize_obs(self, obs: Any) -> Any: ...


@dataclass
class Policy:
    """A trained policy: the SB3 model (the algorithm while training, its policy network alone
    once loaded from an artifact), its observation normalizer (PPO) and its metadata."""

    model: BaseAlgorithm | BasePolicy
    normalizer: Normalizer | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    # A recurrent policy's memory (RecurrentPPO's LSTM state) within the current episode; the
    # other policies ignore it (SB3's predict takes and returns it for all).
    _state: Any = field(default=None, repr=False)
    _episode_start: bool = field(default=True, repr=False)

    def reset(self) -> None:
        """A new episode begins: forget the recurrent state."""
        self._state, self._episode_start = None, True

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The deterministic action for one observation (the next of the current episode)."""
        if self.normalizer is not None:
            obs = self.normalizer.normalize_obs(obs)
        action, self._state = self.model.predict(
            obs,
            state=self._state,
            episode_start=np.array([self._episode_start]),
            deterministic=True,
        )
        self._episode_start = False
        return action


# --- the observation normalizer ---------------------------------------------------------------


@dataclass(frozen=True)
class ObsNormalizer:
    """VecNormalize's statistics as plain data, normalizing as VecNormalize.normalize_obs does
    (the same arithmetic, so a re-evaluation reproduces the worker's to the last bit)."""

    obs_mean: np.ndarray
    obs_var: np.ndarray
    obs_count: float
    ret_mean: float
    ret_var: float
    ret_count: float
    norm_obs: bool
    norm_reward: bool
    clip_obs: float
    clip_reward: float
    gamma: float
    epsilon: float

    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        if not self.norm_obs:
            return obs
        scaled = (obs - self.obs_mean) / np.sqrt(self.obs_var + self.epsilon)
        return np.clip(scaled, -self.clip_obs, self.clip_obs).astype(np.float32)

    @classmethod
    def of(cls, vn: VecNormalize) -> ObsNormalizer:
        obs, ret = vn.obs_rms, vn.ret_rms
        assert isinstance(obs, RunningMeanStd), "dict observations are not normalized here"
        return cls(
            np.array(obs.mean, dtype=np.float64),
            np.array(obs.var, dtype=np.float64),
            float(obs.count),
            float(ret.mean),
            float(ret.var),
            float(ret.count),
            bool(vn.norm_obs),
            bool(vn.norm_reward),
            float(vn.clip_obs),
            float(vn.clip_reward),
            float(vn.gamma),
            float(vn.epsilon),
        )

    def to_json(self) -> dict[str, Any]:
        # Python writes a float's shortest repr, which reads back as the same float.
        return {
            "obs_rms": {
                "mean": self.obs_mean.tolist(),
                "var": self.obs_var.tolist(),
                "count": self.obs_count,
            },
            "ret_rms": {"mean": self.ret_mean, "var": self.ret_var, "count": self.ret_count},
            **{k: getattr(self, k) for k in _NORMALIZER_FLAGS + _NORMALIZER_NUMBERS},
        }

    @classmethod
    def from_json(cls, doc: Any, obs_dim: int) -> ObsNormalizer:
        """The statistics in normalizer.json, checked: `obs_dim` finite means and variances >= 0,
        finite settings; ArtifactError otherwise."""
        try:
            obs, ret = doc["obs_rms"], doc["ret_rms"]
            mean = _vector(obs["mean"], obs_dim, "obs_rms.mean")
            var = _vector(obs["var"], obs_dim, "obs_rms.var", minimum=0.0)
            return cls(
                obs_mean=mean,
                obs_var=var,
                obs_count=_number(obs["count"], "obs_rms.count"),
                ret_mean=_number(ret["mean"], "ret_rms.mean"),
                ret_var=_number(ret["var"], "ret_rms.var"),
                ret_count=_number(ret["count"], "ret_rms.count"),
                norm_obs=_flag(doc["norm_obs"], "norm_obs"),
                norm_reward=_flag(doc["norm_reward"], "norm_reward"),
                **{k: _number(doc[k], k) for k in _NORMALIZER_NUMBERS},
            )
        except (KeyError, TypeError) as exc:
            raise ArtifactError(f"{NORMALIZER} lacks {exc}") from None

    def vec_normalize(self, task: Task) -> VecNormalize:
        """An SB3 VecNormalize with these statistics (not training), for SB3's own tools."""
        env = DummyVecEnv([lambda: make_task_env(task)])
        vn = VecNormalize(
            env,
            training=False,
            norm_obs=self.norm_obs,
            norm_reward=self.norm_reward,
            clip_obs=self.clip_obs,
            clip_reward=self.clip_reward,
            gamma=self.gamma,
            epsilon=self.epsilon,
        )
        obs = vn.obs_rms
        assert isinstance(obs, RunningMeanStd)
        obs.mean, obs.var, obs.count = self.obs_mean.copy(), self.obs_var.copy(), self.obs_count
        vn.ret_rms.mean = np.array(self.ret_mean, dtype=np.float64)
        vn.ret_rms.var = np.array(self.ret_var, dtype=np.float64)
        vn.ret_rms.count = self.ret_count
        return vn


_NORMALIZER_FLAGS = ("norm_obs", "norm_reward")
_NORMALIZER_NUMBERS = ("clip_obs", "clip_reward", "gamma", "epsilon")


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise ArtifactError(f"{NORMALIZER}: {what} is not a finite number")
    return float(value)


def _flag(value: Any, what: str) -> bool:
    if not isinstance(value, bool):
        raise ArtifactError(f"{NORMALIZER}: {what} is not true or false")
    return value


def _vector(value: Any, size: int, what: str, minimum: float = -np.inf) -> np.ndarray:
    if not isinstance(value, list) or len(value) != size:
        raise ArtifactError(f"{NORMALIZER}: {what} is not a list of {size} numbers")
    out = np.array([_number(v, what) for v in value], dtype=np.float64)
    if (out < minimum).any():
        raise ArtifactError(f"{NORMALIZER}: {what} has a value below {minimum}")
    return out


# --- packing ----------------------------------------------------------------------------------


def _state_names(model: BaseAlgorithm) -> tuple[list[str], list[str]]:
    # SB3's own list of what a model's state is: its state dicts (the policy, the optimizers)
    # and its other torch variables; what SB3 itself saves outside the pickle.
    return model._get_torch_save_params()


def _get(obj: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def pack_artifact(policy: Policy) -> bytes:
    """The artifact of a policy being trained (its model the SB3 algorithm)."""
    model = policy.model
    if not isinstance(model, BaseAlgorithm):
        raise TypeError("pack_artifact takes a policy with its SB3 algorithm (as trained)")
    dicts, variables = _state_names(model)
    tensors: dict[str, torch.Tensor] = {}
    hp = policy.meta.get("hyperparameters", {})
    kind = ALGORITHMS[policy.meta["algorithm"]]
    state = {
        "state_dicts": {
            name: flatten(_get(model, name).state_dict(), name, tensors) for name in dicts
        },
        "variables": {name: flatten(_get(model, name), name, tensors) for name in variables},
        "attributes": {name: _plain(getattr(model, name), name) for name in kind.attributes(hp)},
    }
    meta = {
        **policy.meta,
        "format": POLICY_FORMAT,
        "observation_shape": list(model.observation_space.shape or ()),
        "action_shape": list(model.action_space.shape or ()),
    }
    documents: dict[str, Any] = {META: meta, STATE: state}
    if policy.normalizer is not None:
        normalizer = policy.normalizer
        if isinstance(normalizer, VecNormalize):
            normalizer = ObsNormalizer.of(normalizer)
        assert isinstance(normalizer, ObsNormalizer)
        documents[NORMALIZER] = normalizer.to_json()
    return pack(documents, {TENSORS: tensors})


def _plain(value: Any, name: str) -> int | float | bool:
    if isinstance(value, (bool, int, float)):
        return value
    if isinstance(value, (np.generic, torch.Tensor)) and np.size(value) == 1:
        return value.item()  # type: ignore[no-any-return]
    raise TypeError(f"attribute {name} is a {type(value).__name__}, not a number")


# --- loading ----------------------------------------------------------------------------------


@dataclass
class _Settings:
    cfg: StudyConfig
    hp: dict[str, Any]
    meta: dict[str, Any]
    documents: dict[str, Any]
    tensors: dict[str, torch.Tensor]


def _settings(
    blob: bytes, config: Mapping[str, Any] | None, parameters: Mapping[str, Any] | None
) -> _Settings:
    """The artifact read within bounds, and the settings to rebuild its model: the study's
    (`config` and the trial's `parameters`), which the artifact must agree with; without them,
    the artifact's own meta.json, checked as a study config is."""
    from .training import effective_hyperparameters

    meta = read_policy_meta(blob)  # the old pickle format is refused here, with what to do
    documents, tensors = unpack(blob, POLICY_MEMBERS)
    for member in (STATE, TENSORS):
        if member not in documents and member not in tensors:
            raise ArtifactError(f"not an autorl policy artifact: no {member} in it")
    try:
        if config is None:
            cfg = validate_config(_mapping(meta.get("config"), "config"))
            hp = defaults(
                cfg.algorithm,
                check_hyperparameters(cfg.algorithm, _mapping(meta.get("hyperparameters"), "hp")),
                cfg.preset,
            )
        else:
            cfg = validate_config(config)
            hp = effective_hyperparameters(cfg, check_parameters(cfg, parameters or {}))
    except InvalidConfig as exc:
        raise ArtifactError(f"cannot rebuild the policy: {exc}") from None
    said = {"task": meta.get("task"), "algorithm": meta.get("algorithm")}
    if said != {"task": cfg.task, "algorithm": cfg.algorithm}:
        raise ArtifactError(
            f"the artifact says it is a {said['algorithm']} policy for {said['task']}; its "
            f"study trains {cfg.algorithm} on {cfg.task}"
        )
    if meta.get("hyperparameters") != _as_json(hp):
        raise ArtifactError(
            "the artifact's hyperparameters are not those its study and trial give "
            f"({_difference(meta.get('hyperparameters'), _as_json(hp))})"
        )
    return _Settings(cfg, hp, meta, documents, tensors[TENSORS])


def _mapping(value: Any, what: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ArtifactError(f"not an autorl policy artifact: meta.json has no {what} object")
    return value


def _as_json(value: Any) -> Any:
    import json

    return json.loads(json.dumps(value))


def _difference(said: Any, expected: Any) -> str:
    if not isinstance(said, dict):
        return "it has none"
    keys = sorted(set(said) | set(expected))
    bad = [k for k in keys if said.get(k) != expected.get(k)]
    return ", ".join(
        f"{k}: {said.get(k)!r} in the artifact, {expected.get(k)!r} expected" for k in bad
    )


def _spaces(task: Task) -> tuple[gym.Space[Any], gym.Space[Any]]:
    env = make_task_env(task)  # a declared env's packages and make kwargs too
    try:
        return env.observation_space, env.action_space
    finally:
        env.close()


def _check_shapes(s: _Settings, obs: gym.Space[Any], act: gym.Space[Any]) -> None:
    said = (s.meta.get("observation_shape"), s.meta.get("action_shape"))
    if said != (list(obs.shape or ()), list(act.shape or ())):
        raise ArtifactError(
            f"the artifact's spaces {said} are not {s.cfg.task}'s "
            f"({list(obs.shape or ())}, {list(act.shape or ())})"
        )


def _load_state_dict(module: Any, doc: Any, tensors: Mapping[str, torch.Tensor], name: str) -> None:
    """Load a module's state after checking each tensor's name, shape and dtype against the
    rebuilt module's: a mismatch is the artifact's fault, said in one line."""
    loaded = restore(doc, tensors, name)
    expected = module.state_dict()
    if not isinstance(loaded, dict) or set(loaded) != set(expected):
        have = set(loaded) if isinstance(loaded, dict) else set()
        raise ArtifactError(
            f"{name}: the artifact's tensors are not the rebuilt model's (missing "
            f"{sorted(set(expected) - have)[:3]}, unexpected {sorted(have - set(expected))[:3]})"
        )
    for key, want in expected.items():
        got = loaded[key]
        if not isinstance(got, torch.Tensor) or got.shape != want.shape or got.dtype != want.dtype:
            shape = tuple(got.shape) if isinstance(got, torch.Tensor) else type(got).__name__
            raise ArtifactError(
                f"{name}.{key}: {shape} in the artifact, the study's settings build "
                f"{tuple(want.shape)} {want.dtype}"
            )
    module.load_state_dict(loaded)


def _normalizer(s: _Settings, obs_dim: int) -> ObsNormalizer | None:
    doc = s.documents.get(NORMALIZER)
    if bool(s.hp.get("normalize")) != (doc is not None):
        raise ArtifactError(
            f"the study's settings {'' if s.hp.get('normalize') else 'do not '}normalize "
            f"observations, but the artifact {'has no' if doc is None else 'has a'} {NORMALIZER}"
        )
    return None if doc is None else ObsNormalizer.from_json(doc, obs_dim)


def load_policy(
    blob: bytes,
    config: Mapping[str, Any] | None = None,
    parameters: Mapping[str, Any] | None = None,
    *,
    device: str = "cpu",
) -> Policy:
    """Rebuild the policy of an artifact made by pack_artifact, to act with.

    Give the trial's study `config` and the trial's `parameters` to check the artifact against
    what its study says it trained (the CLI does); without them it is rebuilt from its own
    meta.json, checked as a study config is. Raises ArtifactError (a ValueError) for anything
    but a well-formed artifact of this format that agrees with those settings."""
    s = _settings(blob, config, parameters)
    obs_space, act_space = _spaces(s.cfg.resolved_task)
    _check_shapes(s, obs_space, act_space)
    cls = ALGORITHMS[s.cfg.algorithm].sb3_class(s.hp)
    policy_cls = cls.policy_aliases[get_algorithm(s.cfg.algorithm).policy]
    # ARS's policy takes no learning-rate schedule (it has no optimizer of its own).
    takes_lr = "lr_schedule" in inspect.signature(policy_cls).parameters
    schedule = (FloatSchedule(s.hp["learning_rate"]),) if takes_lr else ()
    net = policy_cls(obs_space, act_space, *schedule, **_policy_kwargs(s, cls))
    state = s.documents[STATE]
    _load_state_dict(net, _field(state, "state_dicts", "policy"), s.tensors, "policy")
    net = net.to(device)
    net.set_training_mode(False)
    return Policy(net, _normalizer(s, _size(obs_space)), s.meta)


def _policy_kwargs(s: _Settings, cls: type[BaseAlgorithm]) -> dict[str, Any]:
    """The keyword arguments the algorithm itself gives its policy network: ours, as it
    adjusts them (DDPG sets one critic, n_critics=1, where TD3's policy has two). Read off the
    algorithm built without its model (no networks, no buffer), on the task's env (as many copies
    as it trained with: PPO checks its batch against them)."""
    task = s.cfg.resolved_task
    env = DummyVecEnv([lambda: make_task_env(task)] * int(s.hp.get("n_envs", 1)))
    build: Any = cls  # `_init_setup_model` is every concrete algorithm's, not BaseAlgorithm's
    try:
        probe = build(
            get_algorithm(s.cfg.algorithm).policy,
            env,
            device="cpu",
            verbose=0,
            _init_setup_model=False,
            **_sb3_kwargs(s),
        )
        return dict(probe.policy_kwargs)
    finally:
        env.close()


def _size(space: gym.Space[Any]) -> int:
    return int(np.prod(space.shape or ()))


def _field(state: Any, *path: str) -> Any:
    for key in path:
        if not isinstance(state, dict) or key not in state:
            raise ArtifactError(f"{STATE} lacks {'.'.join(path)}")
        state = state[key]
    return state


def _sb3_kwargs(s: _Settings) -> dict[str, Any]:
    from .training import sb3_kwargs

    return sb3_kwargs(s.cfg, s.hp)


def load_model(
    blob: bytes,
    config: Mapping[str, Any] | None = None,
    parameters: Mapping[str, Any] | None = None,
    *,
    device: str = "cpu",
) -> tuple[BaseAlgorithm, ObsNormalizer | None, dict[str, Any]]:
    """The whole SB3 model of an artifact (policy, optimizers, variables and counters as they
    were at the end of training) with its normalizer and meta.json: for SB3's tools, or to look
    at what a trial trained with. Built on the task's raw env, `n_envs` copies; checked as in
    load_policy."""
    s = _settings(blob, config, parameters)
    task = s.cfg.resolved_task
    venv = DummyVecEnv([lambda: make_task_env(task)] * int(s.hp.get("n_envs", 1)))
    _check_shapes(s, venv.observation_space, venv.action_space)
    cls = ALGORITHMS[s.cfg.algorithm].sb3_class(s.hp)
    model = cls(
        get_algorithm(s.cfg.algorithm).policy,
        venv,
        seed=s.meta.get("seed"),
        device=device,
        verbose=0,
        **_sb3_kwargs(s),
    )
    state = s.documents[STATE]
    dicts, variables = _state_names(model)
    _load_state_dict(model.policy, _field(state, "state_dicts", "policy"), s.tensors, "policy")
    for name in dicts:
        if name != "policy":  # optimizers: torch checks their layout against the parameters
            try:
                _get(model, name).load_state_dict(
                    restore(_field(state, "state_dicts", name), s.tensors, name)
                )
            except (ValueError, KeyError, TypeError, RuntimeError) as exc:
                raise ArtifactError(f"{name}: cannot load its state ({exc})") from exc
    for name in variables:
        value = restore(_field(state, "variables", name), s.tensors, name)
        target = _get(model, name)
        if not isinstance(value, torch.Tensor) or value.shape != target.shape:
            raise ArtifactError(f"{name}: not a tensor of shape {tuple(target.shape)}")
        target.data.copy_(value)
    attributes = _field(state, "attributes")
    for name in ALGORITHMS[s.cfg.algorithm].attributes(s.hp):
        value = attributes.get(name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ArtifactError(f"{STATE}: attribute {name} is not a number")
        setattr(model, name, value)
    return model, _normalizer(s, _size(venv.observation_space)), s.meta


def export_sb3(
    blob: bytes,
    out_dir: Path,
    config: Mapping[str, Any] | None = None,
    parameters: Mapping[str, Any] | None = None,
) -> dict[str, Path]:
    """SB3's own files for an artifact, built here from its safe parts: `model.zip`
    (`PPO.load` / `SAC.load` read it) and, where the run normalized observations,
    `vecnormalize.pkl` (`VecNormalize.load`). Both are SB3's pickle format."""
    model, normalizer, _ = load_model(blob, config, parameters)
    task = _settings(blob, config, parameters).cfg.resolved_task
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"sb3_model": out_dir / "model.zip"}
    model.save(paths["sb3_model"])
    if normalizer is not None:
        paths["sb3_vecnormalize"] = out_dir / "vecnormalize.pkl"
        normalizer.vec_normalize(task).save(str(paths["sb3_vecnormalize"]))
    return paths
