"""Population-based training in the store: a member's report gets one decision, kept.

`decide` runs inside the transaction of the curve point (Store.add_measurement) it answers,
which holds the member's row (its lease was just extended: server/transitions.py), so reports of
one member are serialized across threads, processes and servers on one PostgreSQL, and the
unique (trial, step) of `population_events` is the backstop: a member never gets two decisions
for one step. A repeated report (a retried POST) gets the decision already made.

What a decision needs is read here: every member's recent fitness (the mean of its last
`window` points of the rule's metric), its parameters, its checkpoint's step and layout; the
choice is the pure rule's (server/designers/population.py), seeded by the study's seed, the
member's number and the step, so the same history gives the same decision on any server. An
exploit, in the same transaction: the donor's checkpoint is copied into the member's (so a
member whose worker dies now is re-leased and resumes from the checkpoint it was told to load),
its parameters become the explored ones, and the event records its lineage.
"""

from __future__ import annotations

from collections import defaultdict
from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy import delete, func, insert, literal, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from autorl.client import models as wire

from . import convert, transitions
from .designers import population as rules
from .models import Checkpoint, Measurement, PopulationEvent, Study, StudyState, Trial, TrialState
from .transitions import Extended

__all__ = ["decide", "event_out", "history", "rule_of"]

# Members that can still be ranked and copied from: a failed or infeasible one has no policy.
_MEMBERS = (TrialState.QUEUED.value, TrialState.ACTIVE.value, TrialState.COMPLETED.value)


def rule_of(study: Study) -> wire.Population:
    return wire.Population.model_validate(study.population or {})


def _rule(spec: wire.Population) -> rules.PopulationRule:
    assert spec.interval is not None
    return rules.PopulationRule(
        rule=spec.rule,
        interval=spec.interval,
        quantile=spec.quantile,
        perturb=(spec.perturb[0], spec.perturb[1]),
        resample_probability=spec.resample_probability,
        beta=spec.beta,
    )


def decide(
    s: Session,
    held: Extended,
    study: Study,
    *,
    worker_id: str,
    step: int,
    diverged: bool,
    now: datetime,
) -> wire.PopulationDecision | None:
    """The decision for the member `held` reporting at `step` (None: none is due there, or the
    study has no population rule)."""
    spec = rule_of(study)
    if spec.rule == "none" or study.state != StudyState.RUNNING.value:
        return None
    made = s.scalar(
        select(PopulationEvent).where(
            PopulationEvent.trial_id == held.id, PopulationEvent.step == step
        )
    )
    if made is not None:
        return _decision_out(made)
    rule = _rule(spec)
    bucket = rules.bucket(rule, step)
    last, generation = s.execute(
        select(func.max(PopulationEvent.bucket), func.max(PopulationEvent.generation)).where(
            PopulationEvent.trial_id == held.id
        )
    ).one()
    if not diverged and (bucket < 1 or bucket <= (last or 0)):
        return None
    budget = study.config.get("train_steps")
    if isinstance(budget, int) and step >= budget:
        # The member's last point: its training is over, so an exploit now would only make it a
        # copy of its donor, with parameters it never trained with (Jaderberg et al. stop too).
        return None
    members, number = _members(s, study, spec)
    me = members[held.id]
    rng = np.random.default_rng([study.seed, number[held.id], step])
    choice = rules.decide(
        rule,
        me,
        list(members.values()),
        convert.search_space(study.parameters),
        rng,
        step=step,
        diverged=diverged,
        history=_improvements(s, study.id) if spec.rule == "pb2" else (),
    )
    exploit = choice.action == "exploit"
    if exploit and not _copy_checkpoint(s, held, choice, step=step, worker_id=worker_id, now=now):
        choice = rules.Decision("continue", dict(me.parameters), "its donor's checkpoint went")
        exploit = False
    event = PopulationEvent(
        study_id=study.id,
        trial_id=held.id,
        step=step,
        bucket=bucket,
        action=choice.action,
        generation=(generation or 0) + (1 if exploit else 0),
        parameters_before=dict(me.parameters),
        parameters=choice.parameters,
        reason=choice.reason,
        fitness=me.fitness,
        source_trial_id=choice.source,
        source_step=choice.source_step,
        created_at=now,
    )
    try:
        with s.begin_nested():  # the unique (trial, step): never two decisions for one report
            s.add(event)
            if exploit:
                transitions.explore(s, held.id, worker_id, choice.parameters)
    except IntegrityError:
        made = s.scalar(
            select(PopulationEvent).where(
                PopulationEvent.trial_id == held.id, PopulationEvent.step == step
            )
        )
        return None if made is None else _decision_out(made)
    return _decision_out(event)


def _members(
    s: Session, study: Study, spec: wire.Population
) -> tuple[dict[int, rules.Member], dict[int, int]]:
    """Every member with its recent fitness (larger is better), and each member's number."""
    metric = spec.metric or study.metric
    sign = 1.0 if study.goal == "maximize" else -1.0
    value = Measurement.metrics[metric].as_float()
    points: dict[int, list[float]] = defaultdict(list)
    rows = s.execute(
        select(Measurement.trial_id, value)
        .join(Trial, Trial.id == Measurement.trial_id)
        .where(Trial.study_id == study.id, value.is_not(None))
        .order_by(Measurement.trial_id, Measurement.step)
    )
    for trial_id, v in rows:
        points[trial_id].append(sign * float(v))
    kept = {
        row.trial_id: row
        for row in s.execute(
            select(Checkpoint.trial_id, Checkpoint.step, Checkpoint.layout)
            .join(Trial, Trial.id == Checkpoint.trial_id)
            .where(Trial.study_id == study.id)
        )
    }
    members, numbers = {}, {}
    for trial_id, number, parameters in s.execute(
        select(Trial.id, Trial.number, Trial.parameters).where(
            Trial.study_id == study.id, Trial.state.in_(_MEMBERS)
        )
    ):
        recent = points.get(trial_id, [])[-spec.window :]
        ckpt = kept.get(trial_id)
        members[trial_id] = rules.Member(
            trial_id=trial_id,
            parameters=dict(parameters),
            fitness=float(np.mean(recent)) if recent else None,
            checkpoint_step=None if ckpt is None else ckpt.step,
            layout=None if ckpt is None else ckpt.layout,
        )
        numbers[trial_id] = number
    return members, numbers


def _improvements(s: Session, study_id: int) -> list[rules.Improvement]:
    """PB2's data: each member's fitness gained between two consecutive decisions, the latter
    not right after an exploit (whose start is another member's policy), with the parameters
    it trained with over that interval."""
    out: list[rules.Improvement] = []
    previous: dict[int, PopulationEvent] = {}
    for e in s.scalars(
        select(PopulationEvent)
        .where(PopulationEvent.study_id == study_id)
        .order_by(PopulationEvent.trial_id, PopulationEvent.step)
    ):
        before = previous.get(e.trial_id)
        previous[e.trial_id] = e
        if before is None or before.action != "continue":
            continue
        if e.fitness is None or before.fitness is None:
            continue
        out.append(rules.Improvement(e.step, dict(e.parameters_before), e.fitness - before.fitness))
    return out


def _copy_checkpoint(
    s: Session, held: Extended, choice: rules.Decision, *, step: int, worker_id: str, now: datetime
) -> bool:
    """The donor's checkpoint becomes the member's (as of `step`, its own step count); False
    when the donor has none any more."""
    s.execute(delete(Checkpoint).where(Checkpoint.trial_id == held.id))
    attempt = select(Trial.attempt).where(Trial.id == held.id).scalar_subquery()
    copied = s.execute(
        insert(Checkpoint).from_select(
            [
                "trial_id",
                "step",
                "attempt",
                "worker_id",
                "content",
                "size",
                "sha256",
                "layout",
                "source_trial_id",
                "created_at",
            ],
            select(
                literal(held.id),
                literal(step),
                attempt,
                literal(worker_id),
                Checkpoint.content,
                Checkpoint.size,
                Checkpoint.sha256,
                Checkpoint.layout,
                literal(choice.source),
                literal(now),
            ).where(Checkpoint.trial_id == choice.source),
        )
    )
    return bool(copied.rowcount)  # type: ignore[attr-defined]


def _fields(e: PopulationEvent) -> dict[str, Any]:
    """What a decision says (the answer to a report and the recorded event alike)."""
    return {
        "step": e.step,
        "action": e.action,
        "parameters": e.parameters,
        "generation": e.generation,
        "reason": e.reason,
        "source_trial_id": e.source_trial_id,
        "source_step": e.source_step,
    }


def _decision_out(e: PopulationEvent) -> wire.PopulationDecision:
    return wire.PopulationDecision(**_fields(e))


def event_out(e: PopulationEvent, number: int) -> wire.PopulationEvent:
    return wire.PopulationEvent(
        **_fields(e),
        id=e.id,
        trial_id=e.trial_id,
        trial_number=number,
        parameters_before=e.parameters_before,
        fitness=e.fitness,
        created_at=e.created_at,
    )


def history(s: Session, study_id: int) -> list[wire.PopulationEvent]:
    """The study's decisions in the order they were made."""
    rows = s.execute(
        select(PopulationEvent, Trial.number)
        .join(Trial, Trial.id == PopulationEvent.trial_id)
        .where(PopulationEvent.study_id == study_id)
        .order_by(PopulationEvent.id)
    )
    return [event_out(e, number) for e, number in rows]
