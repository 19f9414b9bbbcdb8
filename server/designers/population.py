"""Population-based training: at a member's report, continue, or exploit and explore.

A population study trains its members (trials) at the same time; every `interval` steps a
member posts a learning-curve point and this rule decides, from the members' recent fitness:

- continue: it is not in the bottom `quantile` of the members that have reported (or too few
  have, or no member above it has a checkpoint to copy);
- exploit and explore: it is in the bottom quantile (or it diverged: a diverged member is
  always replaced, never allowed to go on), so it copies the checkpoint of a member drawn from
  the top quantile and goes on from there with new parameters:
  - pbt (Jaderberg et al. 2017, "truncation selection" with "perturb"): each of the donor's
    parameters is resampled from its range with probability `resample_probability`, otherwise
    multiplied by one of the `perturb` factors (0.8 or 1.2) and kept within its range;
  - pb2 (Parker-Holder et al. 2020): the parameters that maximize an upper confidence bound of
    a GP fitted to the population's improvements so far (the fitness gained over each interval
    against the parameters it was trained with and the step it ended at; time is an input of
    the GP, so recent intervals weigh most, a stand-in for PB2's time-varying kernel), at the
    present step. Until two improvements are known it explores as pbt does.

Pure and seeded: the members, the history and the random generator in, a decision out; the
store fetches the data, keeps the decision and copies the checkpoint. The goal is applied by the
caller (fitness here is larger-is-better).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from .gp import GPFitError, Posterior, cholesky, fit_params, kernel
from .space import CategoricalParam, FloatParam, IntParam, SearchSpace

RuleName = Literal["none", "pbt", "pb2"]
RULES: tuple[str, ...] = ("none", "pbt", "pb2")
Action = Literal["continue", "exploit"]


@dataclass(frozen=True)
class PopulationRule:
    rule: RuleName = "none"
    interval: int = 1  # steps between a member's decisions
    quantile: float = 0.25  # the bottom (and top) share of the ranked members
    perturb: tuple[float, float] = (0.8, 1.2)
    resample_probability: float = 0.25
    beta: float = 2.0  # pb2: the confidence bound's width (mean + sqrt(beta) * std)


@dataclass(frozen=True)
class Member:
    """One member as a decision sees it."""

    trial_id: int
    parameters: dict[str, Any]  # those in effect now
    fitness: float | None  # its recent fitness (larger is better); None: it has not reported
    checkpoint_step: int | None  # its latest checkpoint's step; None: none to copy
    layout: str | None = None  # its checkpoint's policy layout (a donor must share it)


@dataclass(frozen=True)
class Improvement:
    """One interval of one member's training: pb2's data."""

    step: int  # where it ended
    parameters: dict[str, Any]  # what it trained with
    gain: float  # fitness at its end minus at its start (larger is better)


@dataclass(frozen=True)
class Decision:
    action: Action
    parameters: dict[str, Any]  # in effect from the decision on
    reason: str
    source: int | None = None  # exploit: the donor's trial id
    source_step: int | None = None  # ... and its checkpoint's step


def bucket(rule: PopulationRule, step: int) -> int:
    """Which decision a report at `step` is for: the k-th is due at the first point at or past
    k * interval."""
    return step // rule.interval


def decide(
    rule: PopulationRule,
    me: Member,
    members: Sequence[Member],
    space: SearchSpace,
    rng: np.random.Generator,
    *,
    step: int,
    diverged: bool = False,
    history: Sequence[Improvement] = (),
) -> Decision:
    """The decision for member `me` reporting at `step` (`members` holds every member, `me`
    among them; `diverged`: its training met NaN/inf and cannot go on)."""
    keep = Decision("continue", dict(me.parameters), "not in the bottom quantile")
    # A diverged member is ranked last whatever its earlier points said.
    alive = [m for m in members if m.fitness is not None]
    alive = [m for m in alive if not (diverged and m.trial_id == me.trial_id)]
    ranked = sorted(alive, key=lambda m: (-float(m.fitness or 0.0), m.trial_id))
    if not diverged and len(ranked) < 2:
        return Decision("continue", dict(me.parameters), "too few members have reported")
    k = max(1, math.floor(rule.quantile * len(ranked)))
    bottom = {m.trial_id for m in ranked[-k:]}
    if not diverged and me.trial_id not in bottom:
        return keep
    donors = [
        m
        for m in ranked[:k]
        if m.trial_id != me.trial_id
        and m.checkpoint_step is not None
        and (me.layout is None or m.layout is None or m.layout == me.layout)
    ]
    if not donors:
        why = "no member of the top quantile has a checkpoint to copy"
        return Decision("continue", dict(me.parameters), why)
    donor = donors[int(rng.integers(len(donors)))]
    if rule.rule == "pb2":
        parameters = explore_pb2(rule, donor.parameters, space, history, step, rng)
    else:
        parameters = explore_pbt(rule, donor.parameters, space, rng)
    reason = "diverged" if diverged else "in the bottom quantile"
    return Decision("exploit", parameters, reason, donor.trial_id, donor.checkpoint_step)


def explore_pbt(
    rule: PopulationRule, parameters: dict[str, Any], space: SearchSpace, rng: np.random.Generator
) -> dict[str, Any]:
    """Jaderberg et al.'s explore: resample each parameter, or perturb it by a factor."""
    out: dict[str, Any] = {}
    for p in space.parameters:
        fresh = space.decode(rng.random(space.dim))[p.name]
        if isinstance(p, CategoricalParam) or rng.random() < rule.resample_probability:
            keep = isinstance(p, CategoricalParam) and rng.random() >= rule.resample_probability
            out[p.name] = parameters[p.name] if keep else fresh
            continue
        assert isinstance(p, (FloatParam, IntParam))
        value = float(parameters[p.name]) * float(rule.perturb[int(rng.integers(2))])
        value = min(max(value, p.min), p.max)
        out[p.name] = round(value) if isinstance(p, IntParam) else value
    return out


_CANDIDATES = 512


def explore_pb2(
    rule: PopulationRule,
    parameters: dict[str, Any],
    space: SearchSpace,
    history: Sequence[Improvement],
    step: int,
    rng: np.random.Generator,
) -> dict[str, Any]:
    """PB2's explore: the parameters of the largest upper confidence bound on the next
    interval's improvement, from a GP over (step, parameters) -> improvement."""
    if len(history) < 2:
        return explore_pbt(rule, parameters, space, rng)
    horizon = max(max(h.step for h in history), step, 1)
    x = np.array([[h.step / horizon, *space.encode(h.parameters)] for h in history])
    gains = np.array([h.gain for h in history], dtype=float)
    spread = float(gains.std())
    if not spread > 1e-12:
        return explore_pbt(rule, parameters, space, rng)
    y = (gains - gains.mean()) / spread
    try:
        params = fit_params(x, y)
        lower = cholesky(kernel(x, x, params) + params.noise_variance * np.eye(len(x)))
    except (GPFitError, np.linalg.LinAlgError):
        return explore_pbt(rule, parameters, space, rng)
    posterior = Posterior(x, y, params, lower)
    units = np.vstack([space.encode(parameters), rng.random((_CANDIDATES, space.dim))])
    at = np.hstack([np.full((len(units), 1), step / horizon), units])
    mean, var = posterior.predict(at)
    best = int(np.argmax(mean + math.sqrt(rule.beta) * np.sqrt(var)))
    return space.decode(units[best])
