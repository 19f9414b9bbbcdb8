"""Early stopping from learning curves: which running trial is not worth its remaining budget.

Three rules, asked each time a trial posts a learning-curve point at step `s`:

- median: Google Vizier's median stopping rule as published (Golovin et al. 2017, section 3.2.1):
  stop when the trial's best value up to `s` is strictly worse than the median of the *running
  averages* up to `s` (the mean of each one's values at steps <= `s`) of the *completed* trials
  that reached `s`. Running and stopped-by-study trials are not counted; a trial the rule stopped
  early is completed (at fewer steps) and counts at the steps it reached.
- median_best: the rule autorl called `median` before (studies made then keep it: migration
  0009): the median of the other trials' *best* values up to `s`, counting every trial that has
  reached `s`, running ones included. A best is never below a running average, and running
  trials count from the start, so it stops at least as aggressively as Vizier's rule, and
  earlier in a study (Optuna's MedianPruner compares with the others' values at the step).
- asha: the stopping variant of asynchronous successive halving (Li et al. 2020, section 3;
  Ray Tune's ASHAScheduler and Optuna's SuccessiveHalvingPruner act so): rungs at
  `min_step * eta**k`; a trial whose point is the first at or past a rung goes on only if its
  best value so far is among the top `max(1, n // eta)` of the `n` trials that have reached that
  step, itself included. Decided once per rung and never revisited: a trial stopped at a rung is
  never promoted later, whereas the paper's ASHA pauses it and may promote it when the rung fills.

Only trials that have reached step `s` count as others (a trial still at step s/2 has no value at
`s` yet), they are compared on their points up to `s` (the same stretch of training), nothing is
stopped before `grace_steps`, and nothing while fewer than `min_trials` others count. The rules
are pure: curves in, a decision out; the goal is applied here (values are turned so that larger
is better), the store only fetches the data.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np

RuleName = Literal["none", "median", "median_best", "asha"]
RULES: tuple[str, ...] = ("none", "median", "median_best", "asha")


@dataclass(frozen=True)
class StoppingRule:
    rule: RuleName = "none"
    grace_steps: int = 0  # no trial is stopped at a step below this
    min_trials: int = 3  # others that must have reached the step before any decision
    min_step: int = 1  # asha: the first rung
    eta: int = 3  # asha: the reduction factor (top 1/eta go on at each rung)


class Curve(NamedTuple):
    """A trial's learning curve up to the step being judged, how far the trial has got, and
    whether it has completed (Vizier's median rule counts only completed trials)."""

    points: Sequence[tuple[int, float]]  # (step, value); steps past the judged one are ignored
    reached: int  # the furthest step the trial has measured (its points may stop before it)
    completed: bool = False


def best_up_to(points: Sequence[tuple[int, float]], step: int) -> float | None:
    """The best (largest) value among the points at steps <= `step`; None when there is none."""
    values = [v for s, v in points if s <= step]
    return max(values) if values else None


def rungs(min_step: int, eta: int, up_to: int) -> list[int]:
    """The rung steps min_step * eta**k that are <= up_to."""
    out, r = [], min_step
    while r <= up_to:
        out.append(r)
        r *= eta
    return out


def running_average_up_to(points: Sequence[tuple[int, float]], step: int) -> float | None:
    """The mean of the values at steps <= `step` (Vizier's running average); None if none."""
    values = [v for s, v in points if s <= step]
    return sum(values) / len(values) if values else None


def _others(
    others: Sequence[Curve], step: int, sign: float, *, completed: bool, average: bool
) -> list[float]:
    """Each counted other's best (or running average) up to `step`: those that reached `step`,
    and with `completed` only the completed ones."""
    summary = running_average_up_to if average else best_up_to
    out = []
    for c in others:
        if c.reached < step or (completed and not c.completed):
            continue
        b = summary([(s, sign * v) for s, v in c.points], step)
        if b is not None:
            out.append(b)
    return out


def _crosses_rung(rule: StoppingRule, own: Sequence[tuple[int, float]], step: int) -> bool:
    """`step` is the trial's first point at or past some rung (its previous point is before)."""
    previous = max((s for s, _ in own if s < step), default=-1)
    return any(previous < r for r in rungs(rule.min_step, rule.eta, step))


def should_stop(
    rule: StoppingRule,
    *,
    goal: str,
    step: int,
    own: Sequence[tuple[int, float]],
    others: Sequence[Curve],
) -> bool:
    """Whether the trial whose curve is `own` (its point at `step` among them) should stop now.

    `goal` is "maximize" or "minimize"; `others` are the study's other trials.
    """
    if rule.rule == "none" or step < rule.grace_steps:
        return False
    if not any(s == step for s, _ in own):
        return False  # the point at `step` lacks the judged metric: nothing is known at `step`
    sign = 1.0 if goal == "maximize" else -1.0
    mine = best_up_to([(s, sign * v) for s, v in own], step)
    assert mine is not None
    vizier = rule.rule == "median"
    theirs = _others(others, step, sign, completed=vizier, average=vizier)
    if len(theirs) < rule.min_trials:
        return False
    if rule.rule in ("median", "median_best"):
        return bool(mine < float(np.median(theirs)))
    if not _crosses_rung(rule, own, step):
        return False
    keep = max(1, (len(theirs) + 1) // rule.eta)
    better = sum(1 for v in theirs if v > mine)
    return better >= keep
