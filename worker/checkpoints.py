"""Checkpoints: the whole state of a training run, so that another worker can resume it.

A checkpoint (format `autorl-checkpoint/1`, the container of worker/artifact.py: tensors in
safetensors, plain data in JSON, nothing pickled) is taken at a rollout's start, the one moment
of SB3's learn loop when no update is half done (PPO's rollout buffer is about to be refilled;
an off-policy learner's last gradient steps are done). It holds
- meta.json: what it belongs to (study, trial, attempt, step) and what it was trained with;
- state.json + state.safetensors: the model's state, as a policy artifact holds it (the policy,
  the optimizers, the torch variables, the algorithm's attributes);
- runtime.json + runtime.safetensors: what SB3's own save leaves out and an exact resume needs:
  the counters, the random generators (torch, numpy, Python, the action space's), the last
  observations, the VecNormalize statistics and running returns, and each env's state
  (worker/envstate.py: MuJoCo's simulation state, the time limit's step count, the env's own
  generator);
- replay.safetensors: an off-policy learner's replay buffer, where the study asks for it
  (`checkpoint_replay_buffer`).

Resuming from it on the same software and machine gives the very run an uninterrupted training
would have given (tests/test_checkpoints.py compares the weights bit for bit). Where something
is missing, the resume says so and goes on: envs it cannot restore start new episodes, and an
off-policy learner without its buffer refills it first (`learning_starts` more steps of
random actions, as at the start of training).
"""

from __future__ import annotations

import random
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from . import envstate
from .artifact import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_LIMITS,
    CHECKPOINT_MEMBERS,
    CHECKPOINT_META,
    CHECKPOINT_REPLAY,
    CHECKPOINT_RUNTIME,
    CHECKPOINT_RUNTIME_TENSORS,
    CHECKPOINT_STATE,
    CHECKPOINT_TENSORS,
    ArtifactError,
    flatten,
    pack,
    read_checkpoint_meta,
    restore,
    unpack,
)
from .policies import ALGORITHMS, load_model_state, model_state

__all__ = [
    "CHECKPOINT_FORMAT",
    "LIMITS",
    "Checkpoint",
    "Resumed",
    "pack_checkpoint",
    "read_checkpoint",
    "read_checkpoint_meta",
    "reseed",
    "resume",
]

META, STATE, TENSORS = CHECKPOINT_META, CHECKPOINT_STATE, CHECKPOINT_TENSORS
RUNTIME, RUNTIME_TENSORS = CHECKPOINT_RUNTIME, CHECKPOINT_RUNTIME_TENSORS
REPLAY, MEMBERS, LIMITS = CHECKPOINT_REPLAY, CHECKPOINT_MEMBERS, CHECKPOINT_LIMITS
# The replay buffer's arrays (SB3's ReplayBuffer; next_observations is None when it saves memory).
_REPLAY_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")
_COUNTERS = ("num_timesteps", "_n_updates", "_episode_num")


def _tensor(array: Any) -> torch.Tensor:
    # A C-ordered copy of its own, of the same shape (0-d included: ascontiguousarray makes 1-d).
    return torch.from_numpy(np.array(array, order="C", copy=True))


def _numpy_rng() -> dict[str, Any]:
    name, keys, pos, has_gauss, cached = np.random.get_state()  # type: ignore[misc]
    return {
        "bit_generator": name,
        "keys": [int(k) for k in keys],
        "pos": int(pos),
        "has_gauss": int(has_gauss),
        "cached_gaussian": float(cached),
    }


def _rngs(model: BaseAlgorithm, prefix: str, tensors: dict[str, torch.Tensor]) -> dict[str, Any]:
    version, keys, gauss = random.getstate()
    space_rng = getattr(model.action_space, "_np_random", None)
    cuda = None
    if model.device.type == "cuda":
        cuda = [flatten(t, f"{prefix}/cuda/{i}", tensors) for i, t in enumerate(_cuda_states())]
    return {
        "torch": flatten(torch.get_rng_state(), f"{prefix}/torch", tensors),
        "cuda": cuda,
        "numpy": _numpy_rng(),
        "python": [version, list(keys), gauss],
        "action_space": None if space_rng is None else envstate.generator_state(space_rng),
    }


def _cuda_states() -> list[torch.Tensor]:
    return list(torch.cuda.get_rng_state_all())


def _normalizer_state(vn: VecNormalize, tensors: dict[str, torch.Tensor]) -> dict[str, Any]:
    obs, ret = vn.obs_rms, vn.ret_rms
    assert isinstance(obs, RunningMeanStd), "dict observations are not normalized here"
    doc: dict[str, Any] = {
        "obs_count": float(obs.count),
        "ret_count": float(ret.count),
    }
    arrays = {
        "obs_mean": obs.mean,
        "obs_var": obs.var,
        "ret_mean": ret.mean,
        "ret_var": ret.var,
        "returns": vn.returns,
        "old_obs": getattr(vn, "old_obs", None),
        "old_reward": getattr(vn, "old_reward", None),
    }
    for name, value in arrays.items():
        doc[name] = None if value is None else flatten(_tensor(value), f"vn/{name}", tensors)
    return doc


def _replay(model: BaseAlgorithm, tensors: dict[str, torch.Tensor]) -> dict[str, Any]:
    buffer = model.replay_buffer  # type: ignore[attr-defined]
    upper = buffer.buffer_size if buffer.full else buffer.pos
    names = []
    for name in _REPLAY_ARRAYS:
        array = getattr(buffer, name, None)
        if isinstance(array, np.ndarray):
            tensors[f"replay/{name}"] = _tensor(array[:upper])
            names.append(name)
    return {"pos": int(buffer.pos), "full": bool(buffer.full), "arrays": names}


def _lstm(model: BaseAlgorithm, tensors: dict[str, torch.Tensor]) -> Any:
    states = getattr(model, "_last_lstm_states", None)
    if states is None:
        return None
    return flatten([list(states.pi), list(states.vf)], "lstm", tensors)


def pack_checkpoint(
    model: BaseAlgorithm,
    venv: VecEnv,
    normalizer: VecNormalize | None,
    meta: Mapping[str, Any],
    *,
    replay_buffer: bool,
    run: Mapping[str, Any],
) -> bytes:
    """The checkpoint of a run at a rollout's start. `meta` is the run's (what it belongs to and
    trained with), `run` what training keeps beside the model (its schedules and timings, handed
    back by `resume`)."""
    algorithm, hp = meta["algorithm"], meta["hyperparameters"]
    state_tensors: dict[str, torch.Tensor] = {}
    state = model_state(model, algorithm, hp, state_tensors)
    tensors: dict[str, torch.Tensor] = {}
    envs = envstate.capture(venv, tensors)
    original = getattr(model, "_last_original_obs", None)
    runtime: dict[str, Any] = {
        "counters": {name: int(getattr(model, name)) for name in _COUNTERS},
        "rng": _rngs(model, "rng", tensors),
        "last_obs": flatten(_tensor(model._last_obs), "last_obs", tensors),
        "last_episode_starts": flatten(
            _tensor(model._last_episode_starts), "last_episode_starts", tensors
        ),
        "last_original_obs": None
        if original is None
        else flatten(_tensor(original), "last_original_obs", tensors),
        "normalizer": None if normalizer is None else _normalizer_state(normalizer, tensors),
        "envs": envs,
        "lstm": _lstm(model, tensors),
        "replay": None,
        "run": dict(run),
    }
    blobs: dict[str, dict[str, torch.Tensor]] = {TENSORS: state_tensors, RUNTIME_TENSORS: tensors}
    has_buffer = getattr(model, "replay_buffer", None) is not None
    if has_buffer and replay_buffer:
        replay: dict[str, torch.Tensor] = {}
        runtime["replay"] = _replay(model, replay)
        blobs[REPLAY] = replay
    kept = "kept" if runtime["replay"] is not None else "dropped" if has_buffer else "none"
    head = {
        **meta,
        "format": CHECKPOINT_FORMAT,
        "step": int(model.num_timesteps),
        "envs": "kept" if envs is not None else "reset",
        "replay_buffer": kept,
        "exact": envs is not None and kept != "dropped",
        "observation_shape": list(model.observation_space.shape or ()),
        "action_shape": list(model.action_space.shape or ()),
    }
    return pack({META: head, STATE: state, RUNTIME: runtime}, blobs)


@dataclass
class Checkpoint:
    meta: dict[str, Any]
    state: Any
    runtime: dict[str, Any]
    tensors: dict[str, torch.Tensor]  # the model's
    runtime_tensors: dict[str, torch.Tensor]
    replay: dict[str, torch.Tensor] | None

    @property
    def step(self) -> int:
        return int(self.meta["step"])


def read_checkpoint(
    blob: bytes,
    *,
    algorithm: str,
    task: str,
    hyperparameters: Mapping[str, Any],
    mutable: Collection[str] = (),
) -> Checkpoint:
    """A checkpoint read within bounds and checked against the run that is to resume from it
    (its algorithm, task and hyperparameters, but for the `mutable` ones a population study
    changes between members); ArtifactError, saying why, for any other."""
    meta = read_checkpoint_meta(blob, limits=LIMITS)
    said = (meta.get("algorithm"), meta.get("task"))
    if said != (algorithm, task):
        raise ArtifactError(
            f"the checkpoint is of a {said[0]} run on {said[1]}; this trial trains {algorithm} "
            f"on {task}"
        )
    said_hp = meta.get("hyperparameters")
    fixed = {k: v for k, v in _as_json(hyperparameters).items() if k not in mutable}
    if (
        not isinstance(said_hp, dict)
        or {k: v for k, v in said_hp.items() if k not in mutable} != fixed
    ):
        raise ArtifactError("the checkpoint's hyperparameters are not those of this trial")
    documents, tensors = unpack(blob, MEMBERS, limits=LIMITS)
    for member in (STATE, RUNTIME):
        if member not in documents:
            raise ArtifactError(f"not an autorl checkpoint: no {member} in it")
    runtime = documents[RUNTIME]
    if not isinstance(runtime, dict):
        raise ArtifactError(f"{RUNTIME} is not an object")
    return Checkpoint(
        meta,
        documents[STATE],
        runtime,
        tensors.get(TENSORS, {}),
        tensors.get(RUNTIME_TENSORS, {}),
        tensors.get(REPLAY),
    )


def _as_json(value: Any) -> Any:
    import json

    return json.loads(json.dumps(value))


@dataclass(frozen=True)
class Resumed:
    """What a resume restored: the step, the run's own data (`pack_checkpoint`'s `run`), and
    whether the envs' episodes and the replay buffer were kept (both: an exact resume)."""

    step: int
    run: dict[str, Any]
    envs_kept: bool
    replay_buffer: str  # kept, dropped (refilled) or none (the learner has no buffer)

    @property
    def exact(self) -> bool:
        return self.envs_kept and self.replay_buffer != "dropped"


def resume(
    model: BaseAlgorithm,
    venv: VecEnv,
    normalizer: VecNormalize | None,
    ckpt: Checkpoint,
    *,
    algorithm: str,
    hyperparameters: Mapping[str, Any],
    at_step: int | None = None,
) -> Resumed:
    """Put a freshly built run (`model` on `venv`, as the trial's settings build it) into the
    checkpoint's state, so that `model.learn(remaining, reset_num_timesteps=False)` goes on
    where it was taken. ArtifactError when the checkpoint does not fit the run: what was set
    before it stays set, so the caller rebuilds the run to start over. `at_step`: the step the
    run goes on at, when it is not the checkpoint's (a population member loading another
    member's checkpoint keeps its own step count); also in place, into a run under way."""
    rt, tensors = ckpt.runtime, ckpt.runtime_tensors
    obs = venv.reset()  # the wrappers' first reset (gymnasium refuses a step before it)
    raw = obs if normalizer is None else normalizer.get_original_obs()
    load_model_state(model, ckpt.state, ckpt.tensors, algorithm, hyperparameters)
    ALGORITHMS[algorithm].after_load(model)
    envs_kept = False
    if rt.get("envs") is not None:
        envstate.restore(venv, rt["envs"], tensors)
        envs_kept = True
    if normalizer is not None:
        saved = _mapping(rt.get("normalizer"), "normalizer")
        _restore_normalizer(normalizer, saved, tensors, envs_kept)
    if envs_kept:
        model._last_obs = _like(rt.get("last_obs"), tensors, obs, "last_obs")  # type: ignore[assignment]
        model._last_episode_starts = _like(
            rt.get("last_episode_starts"), tensors, np.ones(venv.num_envs, bool), "episode starts"
        )
        if rt.get("last_original_obs") is not None:
            model._last_original_obs = _like(  # type: ignore[assignment]
                rt["last_original_obs"], tensors, raw, "last_original_obs"
            )
        _restore_lstm(model, rt.get("lstm"), tensors)
    else:  # new episodes, observed through the restored statistics
        model._last_obs, model._last_episode_starts = obs, np.ones((venv.num_envs,), dtype=bool)  # type: ignore[assignment]
        if normalizer is not None:
            original = normalizer.get_original_obs()
            model._last_obs = normalizer.normalize_obs(original)  # type: ignore[assignment]
            model._last_original_obs = original  # type: ignore[assignment]
    step = ckpt.step if at_step is None else at_step
    replay = _restore_replay(model, rt.get("replay"), ckpt.replay, step)
    counters = _mapping(rt.get("counters"), "counters")
    for name in _COUNTERS:
        value = counters.get(name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ArtifactError(f"{RUNTIME}: counter {name} is not a count")
        setattr(model, name, value)
    model.num_timesteps = step
    _restore_rngs(model, _mapping(rt.get("rng"), "rng"), tensors)  # last: nothing may draw after
    return Resumed(step, dict(_mapping(rt.get("run"), "run")), envs_kept, replay)


def _mapping(value: Any, what: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ArtifactError(f"{RUNTIME}: {what} is missing")
    return value


def _like(doc: Any, tensors: Mapping[str, torch.Tensor], like: Any, what: str) -> np.ndarray:
    """The saved array, which must have the shape and dtype of `like` (the run's own)."""
    value = restore(doc, tensors, what)
    want = np.asarray(like)
    if not isinstance(value, torch.Tensor):
        raise ArtifactError(f"{RUNTIME}: {what} is not a tensor")
    out = value.numpy()
    if out.shape != want.shape or out.dtype != want.dtype:
        raise ArtifactError(
            f"{RUNTIME}: {what} is {out.dtype}{list(out.shape)}, the run's "
            f"{want.dtype}{list(want.shape)}"
        )
    return out.copy()


def _restore_normalizer(
    vn: VecNormalize, doc: Mapping[str, Any], tensors: Mapping[str, torch.Tensor], envs_kept: bool
) -> None:
    obs, ret = vn.obs_rms, vn.ret_rms
    assert isinstance(obs, RunningMeanStd), "dict observations are not normalized here"
    obs.mean = _like(doc.get("obs_mean"), tensors, obs.mean, "obs_rms.mean")
    obs.var = _like(doc.get("obs_var"), tensors, obs.var, "obs_rms.var")
    ret.mean = _like(doc.get("ret_mean"), tensors, ret.mean, "ret_rms.mean")
    ret.var = _like(doc.get("ret_var"), tensors, ret.var, "ret_rms.var")
    for target, key in ((obs, "obs_count"), (ret, "ret_count")):
        count = doc.get(key)
        if isinstance(count, bool) or not isinstance(count, (int, float)) or not count >= 0:
            raise ArtifactError(f"{RUNTIME}: normalizer {key} is not a count")
        target.count = float(count)
    if not envs_kept:
        return  # new episodes: their discounted returns start at zero (VecNormalize.reset)
    vn.returns = _like(doc.get("returns"), tensors, vn.returns, "returns")
    for name in ("old_obs", "old_reward"):  # the last step's raw values (none before a step)
        if doc.get(name) is not None:
            value = restore(doc[name], tensors, name)
            if not isinstance(value, torch.Tensor) or len(value) != vn.num_envs:
                raise ArtifactError(f"{RUNTIME}: normalizer {name} is not one value per env")
            setattr(vn, name, value.numpy().copy())


def _restore_lstm(model: BaseAlgorithm, doc: Any, tensors: Mapping[str, torch.Tensor]) -> None:
    if doc is None or getattr(model, "_last_lstm_states", None) is None:
        return
    from sb3_contrib.common.recurrent.type_aliases import RNNStates

    value = restore(doc, tensors, "lstm")
    now = model._last_lstm_states  # type: ignore[attr-defined]
    try:
        (pi_h, pi_c), (vf_h, vf_c) = value
        for got, want in zip((pi_h, pi_c, vf_h, vf_c), (*now.pi, *now.vf), strict=True):
            if not isinstance(got, torch.Tensor) or got.shape != want.shape:
                raise ArtifactError(f"{RUNTIME}: the LSTM states are not of this policy's shape")
    except (TypeError, ValueError) as exc:
        raise ArtifactError(f"{RUNTIME}: the LSTM states are not readable ({exc})") from None
    device = now.pi[0].device
    model._last_lstm_states = RNNStates(  # type: ignore[attr-defined]
        (pi_h.to(device), pi_c.to(device)), (vf_h.to(device), vf_c.to(device))
    )


def _restore_replay(
    model: BaseAlgorithm, doc: Any, arrays: Mapping[str, torch.Tensor] | None, step: int
) -> str:
    buffer = getattr(model, "replay_buffer", None)
    if buffer is None:
        return "none"
    if doc is None or arrays is None:
        # Refilled as at the start: learning_starts more steps (random actions) before updates.
        model.learning_starts = step + model.learning_starts  # type: ignore[attr-defined]
        return "dropped"
    doc = _mapping(doc, "replay")
    pos, full, names = doc.get("pos"), doc.get("full"), doc.get("arrays")
    if not isinstance(pos, int) or not isinstance(full, bool) or not isinstance(names, list):
        raise ArtifactError(f"{RUNTIME}: the replay buffer's position is not readable")
    upper = buffer.buffer_size if full else pos
    if not 0 <= pos < buffer.buffer_size:
        raise ArtifactError("the checkpoint's replay buffer is not of this run's size")
    mine = [n for n in _REPLAY_ARRAYS if isinstance(getattr(buffer, n, None), np.ndarray)]
    if sorted(names) != sorted(mine):
        raise ArtifactError("the checkpoint's replay buffer holds other arrays than this run's")
    values = {}
    for name in mine:
        target = getattr(buffer, name)
        got = arrays.get(f"replay/{name}")
        if not isinstance(got, torch.Tensor):
            raise ArtifactError(f"the checkpoint's replay buffer lacks {name}")
        value = got.numpy()
        if value.dtype != target.dtype or value.shape != (upper, *target.shape[1:]):
            raise ArtifactError(f"the checkpoint's replay buffer's {name} is not this run's shape")
        values[name] = value
    for name, value in values.items():
        getattr(buffer, name)[:upper] = value
    buffer.pos, buffer.full = pos, full
    return "kept"


def _restore_rngs(
    model: BaseAlgorithm, doc: Mapping[str, Any], tensors: Mapping[str, torch.Tensor]
) -> None:
    state = restore(doc.get("torch"), tensors, "rng.torch")
    if not isinstance(state, torch.Tensor) or state.dtype != torch.uint8:
        raise ArtifactError(f"{RUNTIME}: the torch generator's state is not readable")
    np_state = _mapping(doc.get("numpy"), "numpy generator")
    py_state = doc.get("python")
    try:
        numpy_tuple = (
            np_state["bit_generator"],
            np.array(np_state["keys"], dtype=np.uint32),
            int(np_state["pos"]),
            int(np_state["has_gauss"]),
            float(np_state["cached_gaussian"]),
        )
        version, keys, gauss = py_state  # type: ignore[misc]
        python_tuple = (int(version), tuple(int(k) for k in keys), gauss)
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise ArtifactError(
            f"{RUNTIME}: the numpy or Python generator is unreadable ({exc})"
        ) from None
    saved_space = doc.get("action_space")
    space = None if saved_space is None else envstate.generator_from(saved_space)
    cuda = doc.get("cuda")
    try:
        np.random.set_state(numpy_tuple)
        random.setstate(python_tuple)
        torch.set_rng_state(state)
        if cuda is not None and model.device.type == "cuda":
            torch.cuda.set_rng_state_all([restore(c, tensors, "rng.cuda") for c in cuda])
    except (TypeError, ValueError, RuntimeError) as exc:
        raise ArtifactError(f"{RUNTIME}: a random generator's state is not valid ({exc})") from None
    if space is not None:
        model.action_space._np_random = space  # type: ignore[attr-defined]


def reseed(model: BaseAlgorithm, venv: VecEnv, seed: int) -> None:
    """Fresh random generators for a run that goes on from another member's checkpoint (a
    population's exploit): the global ones SB3 draws from, the action space's and each env's,
    so that the copy does not draw the same actions and episodes as its donor."""
    from stable_baselines3.common.utils import set_random_seed

    set_random_seed(seed, using_cuda=model.device.type == "cuda")
    model.action_space.seed(seed)
    dummy = envstate.dummy_vec_env(venv)
    for i, env in enumerate(dummy.envs if dummy is not None else ()):
        env.unwrapped.np_random = np.random.default_rng(seed + i)
