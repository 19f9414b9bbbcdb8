"""The state of a training run's environments, as plain data: what an exact resume needs.

A run that resumes from a checkpoint must go on with the episodes that were under way (SB3's
own save/load resets the env, so a resumed run sees other episodes than an uninterrupted one:
DLR-RM/stable-baselines3#1643). Each env of the DummyVecEnv is captured through its wrappers:

- the wrappers: every one must be of a kind listed in `WRAPPERS` (its state, if any, is kept);
- the simulator: an `EnvSnapshot` of the unwrapped env's kind (`SNAPSHOTS`; MuJoCo's below);
- the env's own random generator (the next episodes' start states).

An env this module cannot capture (another simulator, an unknown wrapper) makes `capture`
answer None: the checkpoint then holds no env state and a resumed run starts new episodes
(documented as inexact). A new kind of env is one `EnvSnapshot` in `SNAPSHOTS`.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper

from autorl.rl.rewards import GuardedEnv, ReweightedReward

from .artifact import ArtifactError

__all__ = ["EnvSnapshot", "capture", "dummy_vec_env", "restore"]


class EnvSnapshot(Protocol):
    """How to capture and restore one kind of simulator's state (the unwrapped env's)."""

    def accepts(self, env: gym.Env) -> bool: ...

    def capture(self, env: gym.Env, prefix: str, tensors: dict[str, torch.Tensor]) -> Any:
        """A JSON tree of the state; its arrays go into `tensors` under `prefix`."""
        ...

    def restore(self, env: gym.Env, doc: Any, tensors: dict[str, torch.Tensor]) -> None:
        """Put the state back (ArtifactError when it does not fit this env)."""
        ...


# MjData's arrays whose size changes with the contacts of the moment (constraint rows,
# islands): recomputed from the integration state by the next mj_step, never read before it.
_VARIABLE = ("efc_", "iefc_", "island_", "map_", "iacc", "ifrc_")


class MujocoSnapshot:
    """gymnasium's MuJoCo envs: mj_getState's integration state (time, qpos, qvel, act,
    warm-start, controls, applied forces: what MuJoCo documents as enough to reproduce the
    simulation exactly), and every fixed-size array of MjData, because an env reads some
    derived quantities before its next step recomputes them (Humanoid's centre of mass, Ant's
    body positions for the forward reward)."""

    def accepts(self, env: gym.Env) -> bool:
        from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

        return isinstance(env, MujocoEnv)

    def _data(self, env: gym.Env) -> tuple[Any, Any]:
        return env.unwrapped.model, env.unwrapped.data  # type: ignore[attr-defined]

    def capture(self, env: gym.Env, prefix: str, tensors: dict[str, torch.Tensor]) -> Any:
        import mujoco

        model, data = self._data(env)
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        state = np.empty(mujoco.mj_stateSize(model, spec))
        mujoco.mj_getState(model, data, state, spec)
        tensors[f"{prefix}/integration"] = torch.from_numpy(state)
        names = []
        for name in _fixed_arrays(data):
            tensors[f"{prefix}/data/{name}"] = torch.from_numpy(np.array(getattr(data, name)))
            names.append(name)
        return {"kind": "mujoco", "arrays": names}

    def restore(self, env: gym.Env, doc: Any, tensors: dict[str, torch.Tensor]) -> None:
        import mujoco

        model, data = self._data(env)
        prefix = doc["prefix"]
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        state = _array(tensors, f"{prefix}/integration", (mujoco.mj_stateSize(model, spec),))
        fixed = set(_fixed_arrays(data))
        arrays = doc.get("arrays")
        if not isinstance(arrays, list) or set(arrays) != fixed:
            raise ArtifactError("the env state's MuJoCo arrays are not this env's")
        values = {n: _array(tensors, f"{prefix}/data/{n}", getattr(data, n).shape) for n in arrays}
        mujoco.mj_setState(model, data, state, spec)
        for name, value in values.items():
            getattr(data, name)[...] = value


def _fixed_arrays(data: Any) -> list[str]:
    return sorted(
        n
        for n in dir(data)
        if not n.startswith(("_", *_VARIABLE)) and isinstance(getattr(data, n), np.ndarray)
    )


def _array(tensors: dict[str, torch.Tensor], name: str, shape: tuple[int, ...]) -> np.ndarray:
    t = tensors.get(name)
    if not isinstance(t, torch.Tensor) or tuple(t.shape) != tuple(shape):
        raise ArtifactError(f"env state: {name} is missing or not of shape {tuple(shape)}")
    return t.numpy()


SNAPSHOTS: tuple[EnvSnapshot, ...] = (MujocoSnapshot(),)


@dataclass(frozen=True)
class _Wrapper:
    """A wrapper kind and its state (plain attributes): what a resumed env must hold again."""

    cls: type[gym.Wrapper[Any, Any, Any, Any]]
    attributes: tuple[str, ...] = ()


# Each wrapper a training env is made of (rl/rewards.make_env: gymnasium's make, the guard
# that names an env's failures, then the reward); ReweightedReward's weights come from the
# trial (its step count is kept), GuardedEnv keeps nothing, the checker's flags only warn.
WRAPPERS: tuple[_Wrapper, ...] = (
    _Wrapper(ReweightedReward, ("_steps",)),
    _Wrapper(GuardedEnv),
    _Wrapper(gym.wrappers.TimeLimit, ("_elapsed_steps",)),
    _Wrapper(gym.wrappers.OrderEnforcing, ("_has_reset",)),
    _Wrapper(gym.wrappers.PassiveEnvChecker),
)


def _chain(env: gym.Env) -> list[gym.Env]:
    out = [env]
    while isinstance(out[-1], gym.Wrapper):
        out.append(out[-1].env)
    return out


def _kind(layer: gym.Env) -> _Wrapper | None:
    return next((w for w in WRAPPERS if type(layer) is w.cls), None)


def _snapshot(env: gym.Env) -> EnvSnapshot | None:
    return next((s for s in SNAPSHOTS if s.accepts(env.unwrapped)), None)


def dummy_vec_env(venv: VecEnv) -> DummyVecEnv | None:
    """The DummyVecEnv under the VecEnv wrappers training puts on it (VecNormalize, the
    finiteness check), or None."""
    while isinstance(venv, VecEnvWrapper):
        venv = venv.venv
    return venv if isinstance(venv, DummyVecEnv) else None


def capture(venv: VecEnv, tensors: dict[str, torch.Tensor]) -> list[Any] | None:
    """Each env's state as a JSON tree (its arrays in `tensors`), or None when some env or
    wrapper is of a kind this module does not know."""
    dummy = dummy_vec_env(venv)
    if dummy is None:
        return None
    out = []
    for i, env in enumerate(dummy.envs):
        layers = _chain(env)
        kinds = [_kind(layer) for layer in layers[:-1]]
        snapshot = _snapshot(env)
        if snapshot is None or any(k is None for k in kinds):
            return None
        prefix = f"envs/{i}"
        doc = snapshot.capture(env, prefix, tensors)
        doc["prefix"] = prefix
        doc["wrappers"] = [
            {a: getattr(layer, a) for a in k.attributes}
            for layer, k in zip(layers, kinds, strict=False)
            if k is not None
        ]
        doc["np_random"] = generator_state(env.unwrapped.np_random)
        out.append(doc)
    return out


def restore(venv: VecEnv, docs: Sequence[Any], tensors: dict[str, torch.Tensor]) -> None:
    """Put each env's captured state back (after the VecEnv was reset once, so that its
    wrappers are ready). ArtifactError, having changed nothing, when it does not fit."""
    dummy = dummy_vec_env(venv)
    if dummy is None or not isinstance(docs, list) or len(docs) != len(dummy.envs):
        raise ArtifactError("the checkpoint's env states are not this run's envs")
    plans: list[Callable[[], None]] = []
    for env, doc in zip(dummy.envs, docs, strict=True):
        plans.append(_plan(env, doc, tensors))
    for apply in plans:
        apply()


def _plan(env: gym.Env, doc: Any, tensors: dict[str, torch.Tensor]) -> Callable[[], None]:
    """Check one env's state against the env, and answer what puts it back."""
    layers = _chain(env)
    kinds = [_kind(layer) for layer in layers[:-1]]
    snapshot = _snapshot(env)
    if not isinstance(doc, dict) or snapshot is None or any(k is None for k in kinds):
        raise ArtifactError("the checkpoint's env state does not fit this env")
    wrappers = doc.get("wrappers")
    if not isinstance(wrappers, list) or len(wrappers) != len(kinds):
        raise ArtifactError("the checkpoint's env wrappers are not this env's")
    for saved, kind in zip(wrappers, kinds, strict=True):
        assert kind is not None
        if not isinstance(saved, dict) or set(saved) != set(kind.attributes):
            raise ArtifactError(f"the checkpoint's {kind.cls.__name__} state is not readable")
    generator = generator_from(doc.get("np_random"))

    def apply() -> None:
        snapshot.restore(env, doc, tensors)
        for layer, saved in zip(layers, wrappers, strict=False):
            for name, value in saved.items():
                setattr(layer, name, value)
        env.unwrapped.np_random = generator

    return apply


def generator_state(generator: np.random.Generator) -> dict[str, Any]:
    # PCG64's state: two 128-bit integers and a cached word; JSON holds integers of any size.
    return copy.deepcopy(dict(generator.bit_generator.state))


def generator_from(state: Any) -> np.random.Generator:
    """A numpy Generator in the saved state (ArtifactError for anything but a valid state of
    one of numpy's bit generators)."""
    name = state.get("bit_generator") if isinstance(state, dict) else None
    cls = getattr(np.random, name, None) if name in ("PCG64", "PCG64DXSM", "MT19937") else None
    if cls is None:
        raise ArtifactError("the checkpoint's random generator state is not readable")
    bits = cls()
    try:
        bits.state = state
    except (TypeError, ValueError, KeyError) as exc:
        raise ArtifactError(f"the checkpoint's random generator is not valid ({exc})") from None
    return np.random.Generator(bits)
