"""Task objectives G(trajectory) and the standard return, computed from an episode's infos.

Pure arithmetic (no gymnasium): an EpisodeRecorder is fed the reset info and then each step's
info and standard reward, so it works on scripted episodes in tests and on live rollouts alike.

- distance (locomotion): final `info["x_position"]` minus the reset info's `x_position`. Not
  sum(x_velocity * dt): Humanoid's velocity is its centre of mass's, its x_position the torso's.
- height (HumanoidStandup): torso root z, `env.unwrapped.data.qpos[2]`, passed in by the caller
  (see `torso_height`). The objective is the FINAL height: the posture the policy holds when the
  1000-step episode ends (Standup never terminates early). The max height is reported too, but a
  policy can reach it by a single throw or jump (the paper's videos show a standard-reward policy
  in a jump-and-fall loop), which is not "standing up".
"""

from __future__ import annotations

import statistics
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from .tasks import ObjectiveKind

__all__ = [
    "HEIGHT_OBJECTIVE",
    "EpisodeOutcome",
    "EpisodeRecorder",
    "score_episode",
    "summarize",
    "torso_height",
]

HEIGHT_OBJECTIVE = "final"


@dataclass(frozen=True)
class EpisodeOutcome:
    length: int
    standard_return: float
    distance: float
    height_final: float | None = None
    height_max: float | None = None

    def task_objective(self, kind: ObjectiveKind) -> float:
        if kind == "distance":
            return self.distance
        if self.height_final is None:
            raise ValueError("a height objective needs the torso height of every step")
        return self.height_final


class EpisodeRecorder:
    """Accumulates one episode; `reset` starts the next."""

    def __init__(self, kind: ObjectiveKind) -> None:
        if kind not in ("distance", "height"):
            raise ValueError(f"unknown objective kind {kind!r}")
        self.kind = kind
        self._started = False

    def reset(self, info: Mapping[str, Any], height: float | None = None) -> None:
        self._x0 = self._x = float(info["x_position"])
        self._return = 0.0
        self._length = 0
        self._need_height(height)
        self._h_final = self._h_max = height
        self._started = True

    def step(
        self, info: Mapping[str, Any], standard_reward: float, height: float | None = None
    ) -> None:
        if not self._started:
            raise RuntimeError("EpisodeRecorder.step before reset")
        self._x = float(info["x_position"])
        self._return += float(standard_reward)
        self._length += 1
        self._need_height(height)
        if height is not None:
            self._h_final = height
            self._h_max = height if self._h_max is None else max(self._h_max, height)

    def outcome(self) -> EpisodeOutcome:
        if not self._started:
            raise RuntimeError("EpisodeRecorder.outcome before reset")
        return EpisodeOutcome(
            length=self._length,
            standard_return=self._return,
            distance=self._x - self._x0,
            height_final=None if self._h_final is None else float(self._h_final),
            height_max=None if self._h_max is None else float(self._h_max),
        )

    def _need_height(self, height: float | None) -> None:
        if self.kind == "height" and height is None:
            raise ValueError("a height objective needs the torso height at reset and every step")


def score_episode(
    kind: ObjectiveKind,
    reset_info: Mapping[str, Any],
    steps: Iterable[tuple[Mapping[str, Any], float]],
    heights: Sequence[float] | None = None,
) -> EpisodeOutcome:
    """Score a recorded episode: `steps` are (info, standard reward) pairs; `heights` (for a
    height objective) has one entry for the reset state and one per step."""
    recorder = EpisodeRecorder(kind)
    hs = iter(heights) if heights is not None else None
    recorder.reset(reset_info, next(hs) if hs else None)
    for info, reward in steps:
        recorder.step(info, reward, next(hs) if hs else None)
    return recorder.outcome()


def _mean_std(prefix: str, values: Sequence[float]) -> dict[str, float]:
    return {f"{prefix}_mean": statistics.fmean(values), f"{prefix}_std": statistics.pstdev(values)}


def summarize(
    outcomes: Sequence[EpisodeOutcome], kind: ObjectiveKind, objective: str
) -> dict[str, float]:
    """Both objectives over the episodes (cross-evaluation), plus `fitness`, the mean of the
    study's chosen one ("task" or "standard"). Standard deviations are over episodes (ddof 0)."""
    if not outcomes:
        raise ValueError("no episodes to summarize")
    if objective not in ("task", "standard"):
        raise ValueError(f"unknown objective {objective!r}")
    out = {
        **_mean_std("task_objective", [o.task_objective(kind) for o in outcomes]),
        **_mean_std("standard_return", [o.standard_return for o in outcomes]),
        **_mean_std("episode_length", [float(o.length) for o in outcomes]),
    }
    if kind == "height":
        out.update(_mean_std("height_final", [o.height_final or 0.0 for o in outcomes]))
        out.update(_mean_std("height_max", [o.height_max or 0.0 for o in outcomes]))
    out["fitness"] = out["task_objective_mean" if objective == "task" else "standard_return_mean"]
    return out


def torso_height(env: Any) -> float:
    """The torso root's z of a MuJoCo env (wrappers allowed): `env.unwrapped.data.qpos[2]`."""
    return float(env.unwrapped.data.qpos[2])
