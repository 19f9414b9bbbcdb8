"""SB3 models from the registry's recipes (rl/algorithms.py): the one place that imports a
learner's class by name and constructs it.

Training (worker/training.py) and artifacts (worker/evaluation.py) build every algorithm through
`build` and `model_class`; so can a safe artifact format that rebuilds a model from its
hyperparameters and weights, and checkpoints (issue 22).
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import VecEnv

from autorl.rl.algorithms import Recipe, get_algorithm, recipe
from autorl.rl.tasks import InvalidConfig

__all__ = ["build", "import_class", "model_class"]


def import_class(path: str) -> type[BaseAlgorithm]:
    """The class named "module:Class"; InvalidConfig when its library is not installed (e.g.
    sb3-contrib on a worker without it)."""
    module, _, name = path.partition(":")
    try:
        cls = getattr(importlib.import_module(module), name)
    except ImportError as exc:
        raise InvalidConfig(
            f"{path} cannot be imported on this worker ({exc}); install autorl[worker]"
        ) from exc
    return cls  # type: ignore[no-any-return]


def model_class(algorithm: str) -> type[BaseAlgorithm]:
    """The class that loads `algorithm`'s saved models (a variant such as PPO's KL penalty
    loads as its base class)."""
    return import_class(get_algorithm(algorithm).cls)


def _action_noise(std: float, action_space: spaces.Space[Any]) -> NormalActionNoise:
    shape = action_space.shape or (1,)
    return NormalActionNoise(mean=np.zeros(shape), sigma=std * np.ones(shape))


def construct(
    how: Recipe, venv: VecEnv, *, seed: int | None, device: str, **extra: Any
) -> BaseAlgorithm:
    """A model as `how` says, on `venv`. `extra` keyword arguments go to the constructor too
    (e.g. `_init_setup_model=False` for a loader that sets the weights itself)."""
    kwargs = dict(how.kwargs)
    if how.action_noise_std:
        kwargs["action_noise"] = _action_noise(how.action_noise_std, venv.action_space)
    cls = import_class(how.cls)
    return cls(how.policy, venv, seed=seed, device=device, verbose=0, **kwargs, **extra)


def build(
    algorithm: str,
    hp: Mapping[str, Any],
    venv: VecEnv,
    *,
    train_steps: int,
    seed: int | None,
    device: str,
    **extra: Any,
) -> BaseAlgorithm:
    """The model of `algorithm` for complete hyperparameters `hp` (as a trial trained with:
    rl.algorithms.effective_hyperparameters, kept in an artifact's meta.json)."""
    return construct(recipe(algorithm, hp, train_steps), venv, seed=seed, device=device, **extra)
