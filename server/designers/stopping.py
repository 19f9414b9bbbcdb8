"""Early stopping from learning curves: which running trial is not worth its remaining budget.

Two rules, asked each time a trial posts a learning-curve point at step `s`:

- median (Golovin et al. 2017, Google Vizier's median stopping rule; Optuna's MedianPruner):
  stop when the trial's best value up to `s` is strictly worse than the median of the other
  trials' best values up to `s`;
- asha (Li et al. 2020, asynchronous successive halving; Ray Tune's ASHAScheduler, Optuna's
  SuccessiveHalvingPruner): rungs at `min_step * eta**k`; a trial whose point is the first at or
  past a rung goes on only if its best value so far is among the top `max(1, n // eta)` of the
  `n` trials that have reached that step, itself included. Promotions are never revisited: a
  trial is judged only on the point that crosses a rung.

Either way only trials that have reached step `s` count as others (a trial still at step s/2
has no value at `s` yet), they are compared on their points up to `s` (the same stretch of
training), nothing is stopped before `grace_steps`, and nothing while fewer than `min_trials`
others have reached `s`. The rules are pure: curves in, a decision out; the goal is applied here
(values are turned so that larger is better), the store only fetches the data.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np

RuleName = Literal["none", "median", "asha"]
RULES: tuple[str, ...] = ("none", "median", "asha")


@dataclass(frozen=True)
class StoppingRule:
    rule: RuleName = "none"
    grace_steps: int = 0  # no trial is stopped at a step below this
    min_trials: int = 3  # others that must have reached the step before any decision
    min_step: int = 1  # asha: the first rung
    eta: int = 3  # asha: the reduction factor (top 1/eta go on at each rung)


class Curve(NamedTuple):
    """A trial's learning curve up to the step being judged, and how far the trial has got."""

    points: Sequence[tuple[int, float]]  # (step, value); steps past the judged one are ignored
    reached: int  # the furthest step the trial has measured (its points may stop before it)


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


def _others_best(others: Sequence[Curve], step: int, sign: float) -> list[float]:
    out = []
    for c in others:
        if c.reached < step:
            continue
        b = best_up_to([(s, sign * v) for s, v in c.points], step)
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
    theirs = _others_best(others, step, sign)
    if len(theirs) < rule.min_trials:
        return False
    if rule.rule == "median":
        return bool(mine < float(np.median(theirs)))
    if not _crosses_rung(rule, own, step):
        return False
    keep = max(1, (len(theirs) + 1) // rule.eta)
    better = sum(1 for v in theirs if v > mine)
    return better >= keep
