"""The trial state machine: every change of a trial's state is one compare-and-set UPDATE.

A transition names the state it read (`Seen`: state, attempt and holder) and writes only if the
row still holds it: `UPDATE trials SET ... WHERE id = :id AND state = :state AND attempt = :attempt
AND worker_id IS NOT DISTINCT FROM :worker`, with the row count checked. On PostgreSQL (READ
COMMITTED) an UPDATE that meets a row another transaction is changing waits for it and then
re-checks its WHERE against the committed row, so the loser of a race writes nothing instead of
writing a stale row back; on SQLite writers are serialized anyway. No code path assigns a trial's
state through the ORM, which would write by primary key alone (the race issue 7 measured: a
requeue undoing a completion that had been answered 200). `extend` changes no state and checks
the holder in its WHERE alone (see there).

    (new) ----------+  (a new suggestion is inserted leased: Store._lease_locked)
                    v
    queued --lease--> active --complete--> completed | infeasible
      ^                 |  \\--release--> queued (study running) | stopped
      |                 |   \\--extend (heartbeat, measurement)--> active
      +----expire-------+--expire--> failed (expiries exhausted) | stopped (study stopped)
    queued --stop--> stopped          queued(expired, same worker) --complete--> completed
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import bindparam, select, update
from sqlalchemy.orm import Session

from .models import Study, Trial, TrialState

ACTIVE, QUEUED = TrialState.ACTIVE.value, TrialState.QUEUED.value
COMPLETED, INFEASIBLE = TrialState.COMPLETED.value, TrialState.INFEASIBLE.value
FAILED, STOPPED = TrialState.FAILED.value, TrialState.STOPPED.value


@dataclass(frozen=True)
class Seen:
    """What a transition read of a trial, and requires to hold still when it writes."""

    id: int
    state: str
    attempt: int
    worker_id: str | None

    @classmethod
    def of(cls, trial: Trial) -> Seen:
        return cls(trial.id, trial.state, trial.attempt, trial.worker_id)


# A compare-and-set statement depends only on which columns it sets, whether the holder it read
# was nobody, and whether it requires the lease to have passed: each shape is built once, with
# bound parameters (building one cost more than running it on the completion path).
_Shape = tuple[tuple[str, ...], bool, bool]
_statements: dict[_Shape, Any] = {}


def _statement(shape: _Shape) -> Any:
    stmt = _statements.get(shape)
    if stmt is None:
        columns, no_holder, lease_passed = shape
        cond = [
            Trial.id == bindparam("seen_id"),
            Trial.state == bindparam("seen_state"),
            Trial.attempt == bindparam("seen_attempt"),
            Trial.worker_id.is_(None) if no_holder else Trial.worker_id == bindparam("seen_worker"),
        ]
        if lease_passed:
            cond.append(Trial.lease_expires_at < bindparam("passed_at"))
        stmt = _statements[shape] = (
            update(Trial)
            .where(*cond)
            .values({c: bindparam(f"new_{c}") for c in columns})
            .returning(Trial)
            .execution_options(synchronize_session=False, populate_existing=True)
        )
    return stmt


def _write(
    s: Session, seen: Seen, *, lease_passed_at: datetime | None = None, **values: Any
) -> Trial | None:
    """The one compare-and-set: the updated trial (refreshed in the session), or None when the
    row no longer holds what `seen` says (or, with `lease_passed_at`, its lease has not passed
    by then)."""
    columns = tuple(sorted(values))
    shape = (columns, seen.worker_id is None, lease_passed_at is not None)
    params = {f"new_{c}": values[c] for c in columns}
    params.update(seen_id=seen.id, seen_state=seen.state, seen_attempt=seen.attempt)
    if seen.worker_id is not None:
        params["seen_worker"] = seen.worker_id
    if lease_passed_at is not None:
        params["passed_at"] = lease_passed_at
    return s.scalars(_statement(shape), params).one_or_none()


def lease(s: Session, seen: Seen, worker_id: str, now: datetime, expires: datetime) -> Trial | None:
    """queued -> active for `worker_id`, as a new attempt."""
    assert seen.state == QUEUED
    return _write(
        s,
        seen,
        state=ACTIVE,
        worker_id=worker_id,
        attempt=seen.attempt + 1,
        lease_expires_at=expires,
        started_at=now,
    )


@dataclass(frozen=True)
class Extended:
    """A lease just extended: what the worker's answer needs."""

    id: int
    study_id: int
    lease_expires_at: datetime
    study_state: str


# The study's state comes back with the row (a stopped study tells its workers to stop), so a
# heartbeat is this one statement: no read of the trial before it, nor of the study after.
def _extend_statement(*where: Any) -> Any:
    return (
        update(Trial)
        .where(
            Trial.id == bindparam("b_id"),
            Trial.state == ACTIVE,
            Trial.worker_id == bindparam("b_worker"),
            *where,
        )
        .values(lease_expires_at=bindparam("b_expires"))
        .returning(
            Trial.id,
            Trial.study_id,
            Trial.lease_expires_at,
            select(Study.state).where(Study.id == Trial.study_id).scalar_subquery(),
        )
    )


_EXTEND = _extend_statement()
_EXTEND_ATTEMPT = _extend_statement(Trial.attempt == bindparam("b_attempt"))


def extend(
    s: Session, trial_id: int, worker_id: str, expires: datetime, attempt: int | None = None
) -> Extended | None:
    """active -> active with a later lease (a heartbeat or a measurement), if `worker_id` holds
    it (in `attempt`, when given): the one transition that needs no read first. None when it
    does not hold it."""
    params: dict[str, Any] = {"b_id": trial_id, "b_worker": worker_id, "b_expires": expires}
    if attempt is not None:
        params["b_attempt"] = attempt
    stmt = _EXTEND if attempt is None else _EXTEND_ATTEMPT
    row = s.connection().execute(stmt, params).one_or_none()
    return None if row is None else Extended(*row)


def expire(
    s: Session, seen: Seen, now: datetime, *, expirations: int, max_expirations: int, running: bool
) -> Trial | None:
    """An active trial whose lease has passed: back to the queue (its worker may still finish it
    while nobody has taken it over), or failed once its leases expired `max_expirations` times,
    or stopped when its study is. Only if the lease has still passed when the row is written: a
    heartbeat that got in first wins."""
    assert seen.state == ACTIVE
    n = expirations + 1
    if n >= max_expirations:
        values: dict[str, Any] = {
            "state": FAILED,
            "completed_at": now,
            "reason": f"lease expired {n} times (last worker {seen.worker_id!r})",
        }
    elif not running:
        values = {"state": STOPPED, "completed_at": now}
    else:
        values = {"state": QUEUED}
    return _write(s, seen, lease_passed_at=now, lease_expires_at=None, expirations=n, **values)


def complete(
    s: Session,
    seen: Seen,
    now: datetime,
    *,
    metrics: dict[str, float] | None,
    value: float | None,
    infeasible_reason: str | None,
    fingerprint: str | None = None,
) -> Trial | None:
    """active (or queued after an expiry, by the same worker) -> completed or infeasible.

    `fingerprint` is kept (or cleared, None) with the outcome: the training a completion is a
    full result of, which later identical trainings reuse (server/reuse.py)."""
    assert seen.state in (ACTIVE, QUEUED) and seen.worker_id is not None
    outcome: dict[str, Any] = (
        {"state": COMPLETED, "metrics": metrics, "value": value, "fingerprint": fingerprint}
        if metrics is not None
        else {"state": INFEASIBLE, "reason": infeasible_reason, "fingerprint": None}
    )
    return _write(s, seen, lease_expires_at=None, completed_at=now, **outcome)


def release(s: Session, seen: Seen, now: datetime, *, running: bool) -> Trial | None:
    """active -> queued (a worker giving its trial back; not a failed attempt), or stopped when
    the study is."""
    assert seen.state == ACTIVE
    values: dict[str, Any] = (
        {"state": QUEUED} if running else {"state": STOPPED, "completed_at": now}
    )
    return _write(s, seen, worker_id=None, lease_expires_at=None, **values)


def stop_queued(s: Session, study_id: int, now: datetime) -> None:
    """queued -> stopped for a whole study: a set-wise UPDATE that is conditional on each row's
    state, so a trial completed meanwhile stays completed."""
    s.execute(
        update(Trial)
        .where(Trial.study_id == study_id, Trial.state == QUEUED)
        .values(state=STOPPED, completed_at=now)
        .execution_options(synchronize_session=False)
    )


def stop_expired(s: Session, study_ids: Any, now: datetime) -> None:
    """active with a passed lease -> stopped, in stopped studies (`study_ids`: a subquery)."""
    s.execute(
        update(Trial)
        .where(Trial.state == ACTIVE, Trial.lease_expires_at < now, Trial.study_id.in_(study_ids))
        .values(state=STOPPED, lease_expires_at=None, completed_at=now)
        .execution_options(synchronize_session=False)
    )


def explore(s: Session, trial_id: int, worker_id: str, parameters: dict[str, Any]) -> bool:
    """active -> active with new parameters (a population study's exploit and explore), if
    `worker_id` holds it (the decision's transaction holds the row already: the curve point it
    answers extended the lease). False when it does not."""
    done = s.execute(
        update(Trial)
        .where(Trial.id == trial_id, Trial.state == ACTIVE, Trial.worker_id == worker_id)
        .values(parameters=parameters)
        .execution_options(synchronize_session=False)
    )
    return bool(done.rowcount)  # type: ignore[attr-defined]
