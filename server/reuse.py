"""A training done once is reused, never done again (issue 21).

A worker that leases a trial digests what it would train (its `fingerprint`: task, algorithm,
effective hyperparameters, reward weights, budget, training seed, evaluation, software versions;
worker/training.py `fingerprint`) and claims it before training (`Store.claim`):

- a completed trial of this database (any study) with the same fingerprint is **reused**: this
  trial is completed at once as a copy of it (metrics, learning curve, policy), `reused_from`
  naming the source, and nothing is trained;
- a twin being trained right now (an open trial with the fingerprint, itself waiting for
  nobody) is **waited for**: this trial goes back to the queue with `waiting_for` set, no lease
  hands it out while its twin is open, and the twin's completion completes it as a copy in the
  same transaction; if the twin ends any other way (infeasible, failed, stopped, or a result
  that did not train the full budget), the waiter is handed out as any queued trial;
- otherwise the trial is the fingerprint's **train**er: the fingerprint is recorded on it.

A completion keeps the fingerprint only when the worker says the result is a full training of
it (a trial stopped early is no result of the full budget): the completion's `fingerprint`.

Claims of one fingerprint are serialized (PostgreSQL: a transaction-scoped advisory lock on it;
SQLite: writers are serialized anyway), so two workers never both become its trainer.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Literal

from sqlalchemy import ColumnElement, and_, delete, insert, literal, select, text, update
from sqlalchemy.orm import Session, aliased

from .models import Artifact, Measurement, Study, Trial, TrialState
from .transitions import Seen

__all__ = ["Claimed", "claim", "complete_waiters", "free_condition"]

ACTIVE, QUEUED = TrialState.ACTIVE.value, TrialState.QUEUED.value
COMPLETED = TrialState.COMPLETED.value
OPEN = (ACTIVE, QUEUED)

Action = Literal["train", "reused", "deferred"]


@dataclass(frozen=True)
class Claimed:
    action: Action
    trial: Trial
    source_trial_id: int | None = None


def _serialize(s: Session, fingerprint: str) -> None:
    if s.get_bind().dialect.name == "postgresql":
        key = int(fingerprint[:15], 16)  # 60 bits: a bigint, and collisions only serialize more
        s.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": key})


def _source(s: Session, fingerprint: str, trial_id: int, metric: str) -> Trial | None:
    """A completed trial of this fingerprint whose metrics hold the objective, the first made."""
    rows = s.scalars(
        select(Trial)
        .where(
            Trial.fingerprint == fingerprint,
            Trial.state == COMPLETED,
            Trial.id != trial_id,
        )
        .order_by(Trial.id)
        .limit(20)
    )
    return next((t for t in rows if t.metrics and metric in t.metrics), None)


def _twin(s: Session, fingerprint: str, trial_id: int) -> int | None:
    return s.scalar(
        select(Trial.id)
        .where(
            Trial.fingerprint == fingerprint,
            Trial.state.in_(OPEN),
            Trial.waiting_for.is_(None),
            Trial.id != trial_id,
        )
        .order_by(Trial.id)
        .limit(1)
    )


def _write(s: Session, seen: Seen, **values: object) -> Trial | None:
    """Compare-and-set, as server/transitions.py does it (state, attempt and holder)."""
    holder = (
        Trial.worker_id.is_(None) if seen.worker_id is None else Trial.worker_id == seen.worker_id
    )
    return s.scalars(
        update(Trial)
        .where(
            Trial.id == seen.id,
            Trial.state == seen.state,
            Trial.attempt == seen.attempt,
            holder,
        )
        .values(**values)
        .returning(Trial)
        .execution_options(synchronize_session=False, populate_existing=True)
    ).one_or_none()


def _copy(s: Session, source: Trial, seen: Seen, metric: str, now: datetime) -> Trial | None:
    """Complete the trial `seen` as a copy of `source`: metrics, curve and policy."""
    assert source.metrics is not None
    done = _write(
        s,
        seen,
        state=COMPLETED,
        metrics=dict(source.metrics),
        value=float(source.metrics[metric]),
        fingerprint=source.fingerprint,
        reused_from=source.id,
        waiting_for=None,
        lease_expires_at=None,
        completed_at=now,
    )
    if done is None:
        return None
    # What an earlier attempt of this trial may have left (its curve, its policy) gives way.
    s.execute(delete(Measurement).where(Measurement.trial_id == done.id))
    s.execute(delete(Artifact).where(Artifact.trial_id == done.id))
    s.execute(
        insert(Measurement).from_select(
            ["trial_id", "step", "metrics", "created_at"],
            select(
                literal(done.id), Measurement.step, Measurement.metrics, Measurement.created_at
            ).where(Measurement.trial_id == source.id),
        )
    )
    _copy_artifact(s, source.id, done.id)
    return done


def _copy_artifact(s: Session, source_id: int, target_id: int) -> None:
    # INSERT ... SELECT: the policy's bytes never pass through Python.
    s.execute(
        insert(Artifact).from_select(
            ["trial_id", "content", "size", "sha256", "worker_id", "created_at"],
            select(
                literal(target_id),
                Artifact.content,
                Artifact.size,
                Artifact.sha256,
                Artifact.worker_id,
                Artifact.created_at,
            ).where(Artifact.trial_id == source_id),
        )
    )


def claim(s: Session, trial: Trial, study: Study, fingerprint: str, now: datetime) -> Claimed:
    """Decide what the worker holding `trial` (locked, active) does with its training."""
    _serialize(s, fingerprint)
    seen = Seen.of(trial)
    source = _source(s, fingerprint, trial.id, study.metric)
    if source is not None:
        done = _copy(s, source, seen, study.metric, now)
        if done is not None:
            return Claimed("reused", done, source.id)
    twin = _twin(s, fingerprint, trial.id)
    if twin is not None:
        # A study stopped meanwhile: the trial stops as a release would stop it, finished.
        running = study.state == "running"
        finished: dict[str, object] = {} if running else {"completed_at": now}
        waiting = _write(
            s,
            seen,
            state=QUEUED if running else TrialState.STOPPED.value,
            worker_id=None,
            lease_expires_at=None,
            fingerprint=fingerprint,
            waiting_for=twin if running else None,
            **finished,
        )
        if waiting is not None:
            return Claimed("deferred", waiting, twin)
    trained = _write(s, seen, fingerprint=fingerprint)
    assert trained is not None  # the caller holds the row lock and checked the holder
    return Claimed("train", trained)


def complete_waiters(s: Session, twin: Trial, now: datetime) -> set[int]:
    """The twin just completed a full training: complete every trial waiting for it as a copy.
    Returns the ids of the studies whose trials were completed."""
    waiters = list(
        s.scalars(
            select(Trial)
            .where(Trial.waiting_for == twin.id, Trial.state == QUEUED)
            .order_by(Trial.id)
            .with_for_update()
        )
    )
    touched: set[int] = set()
    for w in waiters:
        metric = s.scalar(select(Study.metric).where(Study.id == w.study_id))
        if metric is None or twin.metrics is None or metric not in twin.metrics:
            continue  # left waiting for a finished twin: handed out and trained (free_condition)
        if _copy(s, twin, Seen.of(w), metric, now) is not None:
            touched.add(w.study_id)
    return touched


def free_condition() -> ColumnElement[bool]:
    """The condition a queued trial meets to be handed out: it waits for nobody, or for a twin
    that is no longer open (it ended without a full training, or was deleted). The lease's
    queued-trials query applies it (server/queries.py)."""
    twin = aliased(Trial)
    return Trial.waiting_for.is_(None) | ~(
        select(twin.id).where(and_(twin.id == Trial.waiting_for, twin.state.in_(OPEN))).exists()
    )
