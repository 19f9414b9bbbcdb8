"""What an env reports, found by stepping it with random actions: `autorl task check`.

`probe(env_id, packages, kwargs)` makes the env as a worker would (the packages imported first),
steps it a few hundred times and reports: the numeric info keys with their ranges, which of them
add up to the reward (with a constant per step when one is needed: HumanoidStandup's +1), the
residual, and per-episode statistics that could serve as the task objective. `verify(task)`
steps a declared task through the worker's own reward wrapper and objective, so that what a
worker would refuse is refused when the study is created.

Imports gymnasium and numpy: the CLI imports this module only in the commands that need it.
"""

from __future__ import annotations

import itertools
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from .envs import Task, plain_words
from .errors import InvalidConfig
from .objectives import EpisodeRecorder
from .rewards import (
    SUM_TOLERANCE,
    check_action_space,
    is_scalar,
    make_env,
    make_task_env,
)

__all__ = ["Probe", "probe", "verify"]

# Info keys whose names say they are reward terms: preferred when several sets of keys add up.
_TERM_NAME = re.compile(r"reward|rew_|cost|penalty|bonus|ctrl", re.IGNORECASE)
# The search over subsets of info keys tries at most 2**16 sets, on the first 300 steps.
_MAX_CANDIDATES = 16
_SEARCH_STEPS = 300
_CHUNK = 4096


@dataclass
class KeyStats:
    key: str
    steps: int  # steps whose info had it
    min: float
    max: float
    mean: float
    at_reset: bool  # the reset info has it too


@dataclass
class EpisodeStat:
    name: str  # "return", "length", or "<key>: <reduce>"
    mean: float
    std: float


@dataclass
class Probe:
    env_id: str
    packages: list[str]
    kwargs: dict[str, Any]
    observation_space: str
    action_space: str
    max_episode_steps: int | None
    steps: int
    episodes: int  # episodes that ended within the steps
    keys: list[KeyStats]
    terms: list[str]  # the info keys that add up to the reward
    constant: float  # ... plus this much every step
    exact: bool  # they do, on every step (within tolerance)
    residual: float  # the largest |reward - terms - constant| over the steps
    zero_terms: list[str] = field(default_factory=list)  # terms that were 0 on every step
    alternatives: list[list[str]] = field(default_factory=list)  # other sets that add up too
    statistics: list[EpisodeStat] = field(default_factory=list)

    def components(self) -> dict[str, str | float]:
        """A components table: a name for each term (from its key), and the constant."""
        out: dict[str, str | float] = {}
        for key in self.terms:
            name = plain_words(key)
            while name in out or name == "residual":
                name += "_"
            out[name] = key
        if self.constant:
            out["constant" if "constant" not in out else "constant_"] = self.constant
        return out

    def env_table(self) -> str:
        """The proposed `[env]` table, TOML to paste into an experiment file."""
        lines = ["[env]"]
        if self.packages:
            lines.append(f"packages = {json.dumps(self.packages)}")
        if self.kwargs:
            pairs = ", ".join(f"{k} = {json.dumps(v)}" for k, v in self.kwargs.items())
            lines.append(f"kwargs = {{ {pairs} }}")
        lines.append(f"complete = {'true' if self.exact else 'false'}")
        lines.append(f"objective = {self.objective_toml()}")
        lines.append("[env.components]")
        lines += [f"{name} = {json.dumps(v)}" for name, v in self.components().items()]
        return "\n".join(lines)

    def cli_flags(self) -> str:
        """The same declaration as `autorl study create` / `autorl run` flags."""
        flags = [f"--gym-package {p}" for p in self.packages]
        flags += [f"--env-kwarg {k}={json.dumps(v)}" for k, v in self.kwargs.items()]
        flags += [f"--component {n}={v}" for n, v in self.components().items()]
        if self.exact:
            flags.append("--complete")
        objective = self.objective_flag()
        if objective != "return":
            flags.append(f"--task-objective {objective}")
        return " ".join(flags)

    def objective_flag(self) -> str:
        if any(k.key == "x_position" and k.at_reset for k in self.keys):
            return "distance"
        return "return"

    def objective_toml(self) -> str:
        return json.dumps(self.objective_flag())

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["components"] = self.components()
        out["env_table"] = self.env_table()
        return out


def probe(
    env_id: str,
    packages: Sequence[str] = (),
    kwargs: Mapping[str, Any] | None = None,
    *,
    steps: int = 500,
    seed: int = 0,
) -> Probe:
    """Step the env with seeded random actions; InvalidConfig when it cannot be made (an
    unknown id, a package that does not import, bad kwargs) or has no Box action space."""
    task = Task(env_id, (), packages=tuple(packages), kwargs=dict(kwargs or {}))
    env = make_task_env(task)
    try:
        check_action_space(env, task)
        env.action_space.seed(seed)
        recorder = _Recorder()
        _, info = env.reset(seed=seed)
        recorder.reset(info)
        for _ in range(steps):
            _, reward, terminated, truncated, info = env.step(env.action_space.sample())
            recorder.step(info, float(reward))
            if terminated or truncated:
                recorder.end()
                _, info = env.reset()
                recorder.reset(info)
        spec = env.spec
        return recorder.report(
            Probe(
                env_id=env_id,
                packages=list(packages),
                kwargs=dict(kwargs or {}),
                observation_space=_brief(env.observation_space),
                action_space=_brief(env.action_space),
                max_episode_steps=spec.max_episode_steps if spec else None,
                steps=steps,
                episodes=0,
                keys=[],
                terms=[],
                constant=0.0,
                exact=False,
                residual=float("inf"),
            )
        )
    finally:
        env.close()


class _Recorder:
    """Each step's reward and numeric info values, and each episode's, for the report."""

    def __init__(self) -> None:
        self.rewards: list[float] = []
        self.rows: list[dict[str, float]] = []
        self.reset_keys: set[str] = set()
        self.episodes: list[tuple[dict[str, float], list[dict[str, float]], list[float]]] = []

    def reset(self, info: Mapping[str, Any]) -> None:
        start = _numeric(info)
        self.reset_keys |= set(start)
        self._episode: tuple[dict[str, float], list[dict[str, float]], list[float]] = (
            start,
            [],
            [],
        )

    def step(self, info: Mapping[str, Any], reward: float) -> None:
        row = _numeric(info)
        self.rewards.append(reward)
        self.rows.append(row)
        self._episode[1].append(row)
        self._episode[2].append(reward)

    def end(self) -> None:
        self.episodes.append(self._episode)

    def report(self, out: Probe) -> Probe:
        out.episodes = len(self.episodes)
        keys = list(dict.fromkeys(k for row in self.rows for k in row))  # in the info's order
        out.keys = [self._stats(k) for k in keys]
        always = [k for k in keys if all(k in row for row in self.rows)]
        out.terms, out.constant, out.exact, out.residual, out.alternatives = _terms(
            np.array(self.rewards),
            np.array([[row[k] for k in always] for row in self.rows]),
            always,
        )
        out.zero_terms = [k for k in out.terms if all(row[k] == 0.0 for row in self.rows)]
        out.statistics = self._statistics(keys, set(out.terms))
        return out

    def _stats(self, key: str) -> KeyStats:
        values = np.array([row[key] for row in self.rows if key in row])
        return KeyStats(
            key,
            len(values),
            float(values.min()),
            float(values.max()),
            float(values.mean()),
            key in self.reset_keys,
        )

    def _statistics(self, keys: list[str], terms: set[str]) -> list[EpisodeStat]:
        """Per episode (the unfinished one too, when none ended): the return, the length, and
        each key's final value, mean and max, and final minus initial where reset reports it
        (of a reward term, its final value only: Pusher's final reward_dist is the distance
        left)."""
        episodes = self.episodes or [self._episode]
        per: dict[str, list[float]] = {"return": [], "length": []}
        for start, rows, rewards in episodes:
            per["return"].append(float(np.sum(rewards)))
            per["length"].append(float(len(rows)))
            for key in keys:
                values = [row[key] for row in rows if key in row]
                if not values:
                    continue
                for name, value in _reductions(values, start.get(key), key in terms):
                    per.setdefault(f"{key}: {name}", []).append(value)
        return [EpisodeStat(n, float(np.mean(v)), float(np.std(v))) for n, v in per.items()]


def _reductions(values: list[float], initial: float | None, term: bool) -> list[tuple[str, float]]:
    if term:
        return [("final", values[-1])]
    out = [("final", values[-1])]
    if initial is not None:
        out.append(("final_minus_initial", values[-1] - initial))
    return [*out, ("mean", float(np.mean(values))), ("max", max(values))]


def _brief(space: gym.Space[Any]) -> str:
    text = str(space)
    if len(text) <= 60:
        return text
    return f"{type(space).__name__} of shape {space.shape}, {space.dtype}"


def _numeric(info: Mapping[str, Any]) -> dict[str, float]:
    return {k: float(v) for k, v in info.items() if isinstance(k, str) and is_scalar(v)}


def _terms(
    rewards: np.ndarray, values: np.ndarray, keys: list[str]
) -> tuple[list[str], float, bool, float, list[list[str]]]:
    """The set of info keys that adds up to the reward, exactly or with a constant per step:
    every subset of (at most _MAX_CANDIDATES) keys is tried. Among those that fit, the one with
    the most keys whose names say "reward", "cost", ... and the fewest others wins (Hopper's
    x_velocity equals its reward_forward; a bonus that never fired is 0 and still a term)."""
    if not keys:
        return [], float(rewards.mean()) if len(rewards) else 0.0, False, float("inf"), []
    named = [k for k in keys if _TERM_NAME.search(k)]
    pool = (named + [k for k in keys if k not in named])[:_MAX_CANDIDATES]
    idx = [keys.index(k) for k in pool]
    x = values[:_SEARCH_STEPS, idx]
    r = rewards[:_SEARCH_STEPS]
    tolerance = SUM_TOLERANCE * (1 + np.abs(r))
    fits: list[tuple[tuple[int, int, int, int], tuple[int, ...], float]] = []
    for masks in _mask_chunks(len(pool)):
        residual = r[None, :] - masks @ x.T
        mean = residual.mean(axis=1)
        exact = (np.abs(residual) <= tolerance).all(axis=1)
        constant = (np.abs(residual - mean[:, None]) <= tolerance).all(axis=1)
        for i in np.flatnonzero(exact | constant):
            chosen = tuple(int(j) for j in np.flatnonzero(masks[i]))
            n_named = sum(pool[j] in named for j in chosen)
            rank = (0 if exact[i] else 1, -n_named, len(chosen) - n_named, len(chosen))
            fits.append((rank, chosen, 0.0 if exact[i] else float(mean[i])))
    if not fits:
        chosen = tuple(range(len(named))) if named else ()
        return (*_fit(rewards, values, keys, [pool[j] for j in chosen], 0.0, False), [])
    fits.sort()
    best_rank, best, constant_value = fits[0]
    alternatives = [[pool[j] for j in c] for rank, c, _ in fits[1:4] if rank == best_rank]
    chosen_keys = [pool[j] for j in best]
    return (*_fit(rewards, values, keys, chosen_keys, constant_value, True), alternatives)


def _fit(
    rewards: np.ndarray,
    values: np.ndarray,
    keys: list[str],
    chosen: list[str],
    constant: float,
    fits: bool,
) -> tuple[list[str], float, bool, float]:
    """The chosen keys (in the info's order), the constant rounded where it is a round number,
    whether they fit every step (not just the searched ones), and the largest residual."""
    ordered = [k for k in keys if k in chosen]
    rounded = round(constant, 6)
    if abs(rounded - constant) <= 1e-9:
        constant = rounded
    total = values[:, [keys.index(k) for k in ordered]].sum(axis=1) if ordered else 0.0
    residual = rewards - total - constant
    largest = float(np.abs(residual).max()) if len(residual) else 0.0
    exact = fits and bool((np.abs(residual) <= SUM_TOLERANCE * (1 + np.abs(rewards))).all())
    return ordered, constant, exact, largest


def _mask_chunks(n: int) -> Any:
    """All 2**n subsets of n keys as 0/1 rows, in chunks (the empty set first)."""
    rows = itertools.product((0.0, 1.0), repeat=n)
    while chunk := list(itertools.islice(rows, _CHUNK)):
        yield np.array(chunk)


def verify(task: Task, *, steps: int = 200, seed: int = 0) -> None:
    """Step a declared task as the worker would (its reward wrapper at theta = 1, its
    objective on each episode): raise the InvalidConfig the worker would (an env it cannot
    make, an info key that never appears, a complete task whose components do not add up, an
    objective that fails)."""
    env = make_env(task, dict.fromkeys(task.component_names, 1.0))
    try:
        check_action_space(env, task)
        env.action_space.seed(seed)
        recorder = EpisodeRecorder(task.objective, residual=task.components)
        _, info = env.reset(seed=seed)
        recorder.reset(info, recorder.read_probe(env))
        for _ in range(steps):
            _, _, terminated, truncated, info = env.step(env.action_space.sample())
            recorder.step(info, float(info["standard_reward"]), recorder.read_probe(env))
            if terminated or truncated:
                recorder.outcome()
                _, info = env.reset()
                recorder.reset(info, recorder.read_probe(env))
        recorder.outcome()
    except gym.error.Error as exc:
        raise InvalidConfig(f"{task.env_id}: {exc}") from exc
    finally:
        env.close()
