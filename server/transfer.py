"""The SQL of moving a study (Store.export_study, Store.import_study; the file's format is
client/study_file.py, its reading server/api/study_file.py).

Export reads a study a page at a time, each page in a short transaction of its own, so a study
of any size streams in bounded memory and no transaction stays open while a client reads.
Import writes what the checked file holds, in batches, inside the caller's one transaction.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import bindparam, insert, select, update
from sqlalchemy.orm import Session

from autorl.client import study_file as sf

from . import convert
from . import queries as q
from .models import Artifact, Measurement, Study, StudyState, Trial, TrialState

TRIAL_PAGE = 200  # trials read per export transaction
CURVE_PAGE = 5000  # measurements read per export transaction
_TRIAL_BATCH = 500  # trials inserted per statement on import
_CURVE_BATCH = 5000  # measurements inserted per statement

_INSERT_TRIALS = insert(Trial).returning(Trial.id, sort_by_parameter_order=True)
_INSERT_MEASUREMENTS = insert(Measurement)
_INSERT_ARTIFACT = insert(Artifact)


@dataclass(frozen=True)
class Policy:
    """An artifact of the file: its content (decoded and checked against its size and digest,
    on import) and what the database keeps with it."""

    trial: int  # the trial's number
    content: bytes
    sha256: str
    worker_id: str | None
    created_at: datetime | None


# What a study file holds after its header, in order (server/api/study_file.py reads and writes
# it): the study, then each trial followed by its measurements and its policy.
Item = sf.StudyRecord | sf.TrialRecord | sf.MeasurementRecord | Policy


# --- export -----------------------------------------------------------------------------------


def trial_page(s: Session, study_id: int, after: int, limit: int) -> list[tuple[int, Any]]:
    """(id, record) of the study's trials numbered after `after`, in number order."""
    rows = list(
        s.scalars(
            select(Trial)
            .where(Trial.study_id == study_id, Trial.number > after)
            .order_by(Trial.number)
            .limit(limit)
        )
    )
    digests = q.artifact_digests(s, [t.id for t in rows])
    named = {i for t in rows for i in (t.reused_from, t.waiting_for) if i is not None}
    refs = trial_refs(s, study_id, named)
    return [(t.id, convert.trial_record(t, artifact=digests.get(t.id), refs=refs)) for t in rows]


def trial_refs(s: Session, study_id: int, ids: Iterable[int]) -> dict[int, sf.TrialRef]:
    """The trials of these ids that exist, by number (and by their study's name when it is not
    `study_id`)."""
    ids = sorted(ids)
    if not ids:
        return {}
    rows = s.execute(
        select(Trial.id, Trial.study_id, Trial.number, Study.name)
        .join(Study, Study.id == Trial.study_id)
        .where(Trial.id.in_(ids))
    )
    return {
        tid: sf.TrialRef.model_construct(number=n, study=None if sid == study_id else name)
        for tid, sid, n, name in rows
    }


def curve_page(
    s: Session, trial_ids: list[int], after: tuple[int, int], limit: int
) -> list[sf.MeasurementRecord]:
    """The measurements of these trials after (trial number, step) `after`, in that order."""
    number, step = after
    rows = s.execute(
        select(Trial.number, Measurement.step, Measurement.metrics, Measurement.created_at)
        .join(Trial, Trial.id == Measurement.trial_id)
        .where(
            Measurement.trial_id.in_(trial_ids),
            (Trial.number > number) | ((Trial.number == number) & (Measurement.step > step)),
        )
        .order_by(Trial.number, Measurement.step)
        .limit(limit)
    )
    return [convert.measurement_record(*row) for row in rows]


def _curve_page(s: Session, *, trial_ids: list[int], after: tuple[int, int], limit: int) -> Any:
    return curve_page(s, trial_ids, after, limit)


def policy(s: Session, trial_id: int, number: int) -> Policy | None:
    art = s.get(Artifact, trial_id)
    if art is None:
        return None
    return Policy(number, art.content, art.sha256, art.worker_id, art.created_at)


# --- import -----------------------------------------------------------------------------------


def add_study(s: Session, r: sf.StudyRecord, now: datetime) -> Study:
    study = Study(
        **convert.study_columns(r),
        state=r.state,
        created_at=r.created_at or now,
        updated_at=now,
    )
    s.add(study)
    s.flush()
    return study


def add_contents(
    s: Session,
    study: Study,
    items: Iterable[Item],
    now: datetime,
    progress: Callable[[], None] = lambda: None,
) -> None:
    """Insert the trials, measurements and artifacts of a checked file, in batches; `progress`
    is called after each (Database.still_going: a long import is no hung transaction)."""
    batch = _Batch(s, study, now)
    for item in items:
        if isinstance(item, sf.TrialRecord):
            batch.trials.append(item)
        elif isinstance(item, sf.MeasurementRecord):
            batch.curve.append(item)
        elif isinstance(item, Policy):
            batch.flush()  # the artifact's trial needs its id
            _add_policy(s, batch.ids[item.trial], item, now)
            progress()
        if len(batch.trials) >= _TRIAL_BATCH or len(batch.curve) >= _CURVE_BATCH:
            batch.flush()
            progress()
    batch.flush()
    batch.link()


class _Batch:
    def __init__(self, s: Session, study: Study, now: datetime) -> None:
        self.s, self.study, self.now = s, study, now
        self.trials: list[sf.TrialRecord] = []
        self.curve: list[sf.MeasurementRecord] = []
        self.ids: dict[int, int] = {}  # trial number -> the id this database gave it
        # (trial number, column, the trial it names): set once every trial has its id
        self.refs: list[tuple[int, str, sf.TrialRef]] = []

    def flush(self) -> None:
        conn = self.s.connection()
        if self.trials:
            for t in self.trials:
                self.refs += [
                    (t.number, column, ref)
                    for column, ref in (
                        ("reused_from", t.reused_from),
                        ("waiting_for", t.waiting_for),
                    )
                    if ref is not None
                ]
            rows = [trial_row(t, self.study, self.now) for t in self.trials]
            ids = conn.execute(_INSERT_TRIALS, rows).scalars().all()
            self.ids.update(zip((t.number for t in self.trials), ids, strict=True))
            self.trials = []
        if self.curve:
            conn.execute(
                _INSERT_MEASUREMENTS,
                [
                    {
                        "trial_id": self.ids[m.trial],
                        "step": m.step,
                        "metrics": m.metrics,
                        "created_at": m.created_at or self.now,
                    }
                    for m in self.curve
                ],
            )
            self.curve = []

    def link(self) -> None:
        """The trials each trial names, as this database's ids: of this study by number, of
        another by its name and number (none when it is not here)."""
        for column in ("reused_from", "waiting_for"):
            rows = [
                {"b_id": self.ids[number], "b_to": self._resolve(ref)}
                for number, name, ref in self.refs
                if name == column
            ]
            rows = [r for r in rows if r["b_to"] is not None]
            if rows:
                self.s.connection().execute(_LINKS[column], rows)

    def _resolve(self, ref: sf.TrialRef) -> int | None:
        if ref.study is None:
            return self.ids.get(ref.number)
        return self.s.scalar(
            select(Trial.id)
            .join(Study, Study.id == Trial.study_id)
            .where(Study.name == ref.study, Trial.number == ref.number)
        )


_LINKS = {
    column: update(Trial)
    .where(Trial.id == bindparam("b_id"))
    .values({column: bindparam("b_to")})
    .execution_options(synchronize_session=False)
    for column in ("reused_from", "waiting_for")
}


def trial_row(t: sf.TrialRecord, study: Study, now: datetime) -> dict[str, Any]:
    """The row of an imported trial. Its lease is not: a trial active on the source is queued
    here (its worker is not this server's), or stopped if its study is stopped."""
    row: dict[str, Any] = {
        "study_id": study.id,
        "number": t.number,
        "state": t.state,
        "parameters": t.parameters,
        "is_seed": t.is_seed,
        "worker_id": t.worker_id,
        "attempt": t.attempt,
        "expirations": t.expirations,
        "lease_expires_at": None,
        "metrics": t.metrics,
        "value": t.value,
        "reason": t.infeasible_reason or t.failure_reason,
        "created_at": t.created_at or now,
        "started_at": t.started_at,
        "completed_at": t.completed_at,
        "fingerprint": t.fingerprint,
        "reused_from": None,  # ids of this database: set by _Batch.link
        "waiting_for": None,
    }
    if t.state == TrialState.ACTIVE.value:
        running = study.state == StudyState.RUNNING.value
        row["worker_id"] = None
        row["state"] = TrialState.QUEUED.value if running else TrialState.STOPPED.value
        row["completed_at"] = None if running else now
    return row


def _add_policy(s: Session, trial_id: int, p: Policy, now: datetime) -> None:
    s.connection().execute(
        _INSERT_ARTIFACT,
        {
            "trial_id": trial_id,
            "content": p.content,
            "size": len(p.content),
            "sha256": p.sha256,
            "worker_id": p.worker_id or "import",
            "created_at": p.created_at or now,
        },
    )


def curve_after(
    read: Any, trial_ids: list[int], limit: int = CURVE_PAGE
) -> Iterator[sf.MeasurementRecord]:
    """Every measurement of these trials in (number, step) order, read `limit` at a time
    through `read(fn)`, which runs `fn(session)` in a read transaction of its own."""
    after = (-1, -1)
    while True:
        page = read(functools.partial(_curve_page, trial_ids=trial_ids, after=after, limit=limit))
        yield from page
        if len(page) < limit:
            return
        after = (page[-1].trial, page[-1].step)
