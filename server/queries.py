"""The store's reads: one function per query, each taking the session of the caller's
transaction. Lease, heartbeat and completion paths use only index lookups here (`next_number`,
`is_done`, the open trials), never a scan of a study's history; the snapshot a designer takes
reads its history incrementally (`History`, `read_finished`)."""

from __future__ import annotations

import bisect
import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import bindparam, case, delete, func, select, update
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Session, aliased

from autorl.client import models as wire

from .designers.base import Observation
from .designers.stopping import Curve, StoppingRule, should_stop
from .errors import NotFoundError
from .models import (
    Artifact,
    Checkpoint,
    Measurement,
    Study,
    StudyState,
    Trial,
    TrialState,
    Worker,
)
from .reuse import free_condition

ACTIVE, QUEUED = TrialState.ACTIVE.value, TrialState.QUEUED.value


@dataclass
class History:
    """The finished trials of one study, read incrementally: finished trials never change, so a
    snapshot reads only those finished since the last one (plus a margin for transactions that
    committed late), and a count tells when anything was missed."""

    finished: dict[int, Observation] = field(default_factory=dict)
    ordered: list[Observation] = field(default_factory=list)
    last_number: int = -1  # the largest trial number in `ordered`
    watermark: datetime | None = None
    checked_at: float = -math.inf  # when the count was last compared (monotonic)
    lock: threading.Lock = field(default_factory=threading.Lock)


# A completion's timestamp is taken before its transaction commits; a snapshot re-reads this
# much before the newest timestamp it has seen, so a late commit (or another server's clock a
# little behind) is not missed. Anything older is caught by the count check and a full reload.
# Every trial finished within it is re-read (as numbers) by each snapshot: at 10 s that was 800
# rows a snapshot at 80 trials/s, the cost that grew until the window filled (bench/flat.py).
HISTORY_MARGIN = timedelta(seconds=2)
# The count check reads the size of the whole history (an index scan, the one cost of a snapshot
# that grew with the study: 0.72x the cycles/s at the 5000th trial as at the 100th on
# PostgreSQL, bench/flat.py), so it runs at most this often; a row it catches reaches the
# designer that much later.
HISTORY_CHECK_S = 30.0


# The statements of the lease, heartbeat and completion paths are built once, with bound
# parameters: building a statement costs SQLAlchemy about 57 us of expression code, more than
# SQLite takes to run it, and a cycle of POST /work ran sixteen. (The compiled SQL is cached by
# SQLAlchemy either way; a statement built once also keeps its cache key.)
_STUDY = select(Study).where(Study.id == bindparam("id"))
_STUDY_LOCKED = _STUDY.with_for_update()
_TRIAL = select(Trial).where(Trial.id == bindparam("id"))
_TRIAL_LOCKED = _TRIAL.with_for_update()
_LAST_NUMBER = (
    select(Trial.number)
    .where(Trial.study_id == bindparam("study_id"))
    .order_by(Trial.number.desc())
    .limit(1)
)
_SIBLING = aliased(Trial)
_TRIAL_AND_STUDY_LOCKED = (
    select(
        Trial,
        Study,
        # is_done's first lookup, for the completion that may end the study (see is_done).
        select(func.max(_SIBLING.number))
        .where(_SIBLING.study_id == Trial.study_id)
        .scalar_subquery()
        .label("last"),
    )
    .join(Study, Study.id == Trial.study_id)
    .where(Trial.id == bindparam("id"))
    .with_for_update(of=Trial)  # the trial's row only: completions never queue on the study
)
_ARTIFACT_DIGESTS = select(Artifact.trial_id, Artifact.sha256).where(
    Artifact.trial_id.in_(bindparam("ids", expanding=True))
)
_CURVE = (
    select(Measurement.step, Measurement.metrics, Measurement.created_at)
    .where(Measurement.trial_id == bindparam("trial_id"), Measurement.step > bindparam("after"))
    .order_by(Measurement.step)
    .limit(bindparam("limit"))
)


# What a lease reads of its study's open trials, in one statement (the study's lock is held
# until commit, and under load each round trip while holding it costs every other lease of the
# study its wait as well).
def _count(*where: Any) -> Any:
    return (
        select(func.count(Trial.id))
        .where(Trial.study_id == bindparam("study_id"), *where)
        .scalar_subquery()
    )


_OPEN_TRIALS = select(
    _count(Trial.state == ACTIVE).label("active"),
    _count(Trial.state == ACTIVE, Trial.lease_expires_at < bindparam("now")).label("expired"),
    _count(Trial.state == QUEUED).label("queued"),
    _LAST_NUMBER.scalar_subquery().label("last"),
)
_EXPIRED = select(Trial.id, Trial.state, Trial.attempt, Trial.worker_id, Trial.expirations).where(
    Trial.study_id == bindparam("study_id"),
    Trial.state == ACTIVE,
    Trial.lease_expires_at < bindparam("now"),
)
_QUEUED = (
    select(Trial)
    # Not a trial waiting for its twin's training (server/reuse.py) while the twin is open.
    .where(Trial.study_id == bindparam("study_id"), Trial.state == QUEUED, free_condition())
    .order_by(Trial.number)
    .limit(bindparam("limit"))
)
_ANY_OPEN = (
    select(Trial.id)
    .where(Trial.study_id == bindparam("study_id"), Trial.state.in_(wire.OPEN_STATES))
    .limit(1)
)
_RUNNING = (
    select(Study.id, Study.requires)
    .where(Study.state == StudyState.RUNNING.value)
    .order_by(Study.id)
)
_RUNNING_FOR = _RUNNING.where(Study.executor.in_(bindparam("executors", expanding=True)))
_ACTIVE_BY_STUDY = (
    select(Trial.study_id, func.count(Trial.id))
    .where(Trial.state == ACTIVE, Trial.study_id.in_(bindparam("ids", expanding=True)))
    .group_by(Trial.study_id)
)


def study(s: Session, study_id: int, *, lock: bool = False) -> Study:
    study = s.scalar(_STUDY_LOCKED if lock else _STUDY, {"id": study_id})
    if study is None:
        raise NotFoundError(f"study {study_id} not found")
    return study


def trial(s: Session, trial_id: int, *, lock: bool = False) -> Trial:
    trial = s.scalar(_TRIAL_LOCKED if lock else _TRIAL, {"id": trial_id})
    if trial is None:
        raise NotFoundError(f"trial {trial_id} not found")
    return trial


def locked_trial_and_study(s: Session, trial_id: int) -> tuple[Trial, Study, int]:
    """The trial, locked, its study (not locked) and the study's next trial number, in one
    statement."""
    row = s.execute(_TRIAL_AND_STUDY_LOCKED, {"id": trial_id}).one_or_none()
    if row is None:
        raise NotFoundError(f"trial {trial_id} not found")
    return row[0], row[1], 0 if row[2] is None else row[2] + 1


def next_number(s: Session, study_id: int) -> int:
    """Trials are never renumbered, so the next number is the last one plus one: an index
    lookup (uq_trials_study_number), not a count of the study's history."""
    last = s.scalar(_LAST_NUMBER, {"study_id": study_id})
    return 0 if last is None else last + 1


def open_trials(s: Session, study_id: int, now: datetime) -> Any:
    """The study's active, expired (active with a passed lease) and queued trial counts, and
    its last trial number (None before the first): a row with those four fields."""
    return s.execute(_OPEN_TRIALS, {"study_id": study_id, "now": now}).one()


def expired_trials(s: Session, study_id: int, now: datetime) -> Sequence[Any]:
    """(id, state, attempt, worker_id, expirations) of the study's active trials whose lease
    has passed."""
    return s.execute(_EXPIRED, {"study_id": study_id, "now": now}).all()


def queued_trials(s: Session, study_id: int, limit: int) -> list[Trial]:
    """The study's first `limit` queued trials that may be handed out, in number order."""
    return list(s.scalars(_QUEUED, {"study_id": study_id, "limit": limit}))


def is_done(s: Session, study: Study, next_number_: int | None = None) -> bool:
    """Every one of the study's `max_trials` trials has finished (two index lookups; one when
    the caller read the next number already). A next number read earlier in the transaction
    can only be lower than the current one if a trial was created since, and that trial is
    open: either way the answer is no."""
    if next_number_ is None:
        next_number_ = next_number(s, study.id)
    if next_number_ < study.max_trials:
        return False
    return s.scalar(_ANY_OPEN, {"study_id": study.id}) is None


def counts(s: Session, study_ids: Sequence[int] | None) -> dict[int, dict[str, int]]:
    """Trials by state of these studies (None: all), in one grouped query."""
    q = select(Trial.study_id, Trial.state, func.count(Trial.id)).group_by(
        Trial.study_id, Trial.state
    )
    if study_ids is not None:
        q = q.where(Trial.study_id.in_(study_ids))
    out: dict[int, dict[str, int]] = {}
    for sid, state, n in s.execute(q):
        out.setdefault(sid, {})[state] = n
    return out


def best_values(s: Session) -> dict[int, float]:
    rows = s.execute(
        select(Study.id, Study.goal, func.max(Trial.value), func.min(Trial.value))
        .join(Trial, Trial.study_id == Study.id)
        .where(Trial.state == TrialState.COMPLETED.value)
        .group_by(Study.id, Study.goal)
    ).all()
    best = {sid: hi if goal == "maximize" else lo for sid, goal, hi, lo in rows}
    return {sid: float(v) for sid, v in best.items() if v is not None}


def best_trial(s: Session, study: Study) -> Trial | None:
    order = Trial.value.desc() if study.goal == "maximize" else Trial.value.asc()
    return s.scalar(
        select(Trial)
        .where(Trial.study_id == study.id, Trial.state == TrialState.COMPLETED.value)
        .order_by(order, Trial.number)
        .limit(1)
    )


def artifact_digests(s: Session, trial_ids: list[int]) -> dict[int, str]:
    """The SHA-256 of the policy of each of these trials that has one."""
    if not trial_ids:
        return {}
    rows = s.connection().execute(_ARTIFACT_DIGESTS, {"ids": trial_ids})
    return {trial_id: sha for trial_id, sha in rows}


# A checkpoint's description, without its bytes.
_CHECKPOINTS = select(
    Checkpoint.trial_id,
    Checkpoint.step,
    Checkpoint.size,
    Checkpoint.sha256,
    Checkpoint.attempt,
    Checkpoint.worker_id,
    Checkpoint.source_trial_id,
    Checkpoint.created_at,
).where(Checkpoint.trial_id.in_(bindparam("ids", expanding=True)))


def checkpoints(s: Session, trial_ids: list[int]) -> dict[int, Any]:
    """The latest checkpoint of each of these trials that has one (rows without the bytes)."""
    if not trial_ids:
        return {}
    rows = s.connection().execute(_CHECKPOINTS, {"ids": trial_ids})
    return {row.trial_id: row for row in rows}


def drop_curve_after_checkpoint(s: Session, trial_id: int) -> int | None:
    """Delete the trial's learning-curve points past its checkpoint's step (all of them when it
    has none): what a new attempt keeps of the curve of the attempts before. Answers the step
    kept up to (None: nothing kept)."""
    kept = s.scalar(select(Checkpoint.step).where(Checkpoint.trial_id == trial_id))
    stmt = delete(Measurement).where(Measurement.trial_id == trial_id)
    if kept is not None:
        stmt = stmt.where(Measurement.step > kept)
    s.execute(stmt.execution_options(synchronize_session=False))
    return kept  # type: ignore[no-any-return]


def curve(s: Session, trial_id: int, *, limit: int, after_step: int = -1) -> list[Any]:
    """The trial's learning curve after `after_step`, at most `limit` (step, metrics,
    created_at) rows in step order."""
    params = {"trial_id": trial_id, "after": after_step, "limit": limit}
    return list(s.connection().execute(_CURVE, params))


def read_finished(s: Session, study: Study, history: History) -> list[Observation]:
    """Merge the trials finished since the history's watermark; reload them all when the
    count says some were missed. `history.lock` must be held."""
    finished = wire.OUTCOME_STATES
    q = select(Trial.number, Trial.parameters, Trial.state, Trial.value, Trial.completed_at)
    q = q.where(Trial.study_id == study.id, Trial.state.in_(finished))
    if history.watermark is None:
        new = _merge(history, s.execute(q).all())
    else:
        # The margin re-reads every trial finished in its last seconds (hundreds at the paper's
        # pace): their numbers first, the whole rows (parameters to decode) only of new ones.
        recent = s.execute(
            select(Trial.number, Trial.completed_at).where(
                Trial.study_id == study.id,
                Trial.state.in_(finished),
                Trial.completed_at >= history.watermark - HISTORY_MARGIN,
            )
        ).all()
        newest = max((at for _, at in recent if at is not None), default=history.watermark)
        history.watermark = max(newest, history.watermark)
        unseen = [number for number, _ in recent if number not in history.finished]
        new = _merge(history, s.execute(q.where(Trial.number.in_(unseen))).all()) if unseen else []
    now = time.monotonic()
    if now - history.checked_at >= HISTORY_CHECK_S:
        history.checked_at = now
        total = s.scalar(
            select(func.count(Trial.id)).where(
                Trial.study_id == study.id, Trial.state.in_(finished)
            )
        )
        if total != len(history.finished):  # missed or foreign rows: read everything again
            history.finished.clear()
            history.ordered, history.last_number, history.watermark = [], -1, None
            new = _merge(history, s.execute(q).all())
    if new and min(new) > history.last_number:  # the usual case: later trials, appended
        history.ordered += [history.finished[n] for n in sorted(new)]
        history.last_number = max(new)
    elif new:
        history.ordered = [history.finished[n] for n in sorted(history.finished)]
        history.last_number = max(history.finished)
    return list(history.ordered)


def _merge(history: History, rows: Sequence[Any]) -> list[int]:
    """Add the rows not seen yet; the numbers added."""
    added = []
    for number, params, state, value, completed_at in rows:
        if number not in history.finished:
            completed = state == TrialState.COMPLETED.value
            history.finished[number] = Observation(params, value if completed else None)
            added.append(number)
        if completed_at is not None and (
            history.watermark is None or completed_at > history.watermark
        ):
            history.watermark = completed_at
    return added


# How often the cached curves of a study are checked against the database's count of its
# points (a point this process missed: another server's, committed out of id order, or
# deleted with an earlier attempt), which reloads them all when they differ.
CURVES_CHECK_S = 5.0


@dataclass
class Curves:
    """A study's learning curves as its stopping rule needs them, read incrementally: each
    post reads the points added since the last one (an id range) and its own trial's curve, not
    every point of the study (a 10,000-point flood made each post re-read them all)."""

    metric: str = ""  # the judged metric the values are of (another: read everything again)
    values: dict[int, dict[int, float | None]] = field(default_factory=dict)  # trial->step->v
    max_id: int = 0
    checked_at: float = -math.inf
    # Per trial, its steps in order and the best (sign-adjusted) value up to each: a rule asks
    # for the best up to a step of each trial that reached it.
    _prefix: dict[int, tuple[list[int], list[float | None], list[float | None]]] = field(
        default_factory=dict
    )
    _sign: float = 1.0
    rows_read: int = 0  # points read from the database so far (a figure for tests and benches)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def forget(self, trial_id: int) -> None:
        """Drop a trial's points (a new attempt starts its curve afresh)."""
        self.keep_up_to(trial_id, None)

    def keep_up_to(self, trial_id: int, step: int | None) -> None:
        """Drop a trial's points past `step` (all of them for None): a new attempt goes on from
        its checkpoint's step, or starts its curve afresh."""
        with self.lock:
            points = self.values.pop(trial_id, None)
            self._prefix.pop(trial_id, None)
            if step is not None and points:
                self.values[trial_id] = {k: v for k, v in points.items() if k <= step}

    def _clear(self, metric: str, sign: float) -> None:
        self.values.clear()
        self._prefix.clear()
        self.metric, self._sign, self.max_id = metric, sign, 0

    def _merge(self, rows: Sequence[Any]) -> None:
        self.rows_read += len(rows)
        for mid, tid, step, value in rows:
            self.values.setdefault(tid, {})[step] = None if value is None else float(value)
            self._prefix.pop(tid, None)
            self.max_id = max(self.max_id, mid)

    def others(
        self,
        own: int,
        step: int,
        *,
        average: bool = False,
        completed: set[int] | None = None,
    ) -> list[Curve]:
        """The other trials that have reached `step`, each as its best value up to it (or, with
        `average`, its running average up to it: Vizier's median rule); with `completed`, only
        those trials, marked completed."""
        out = []
        for tid, points in self.values.items():
            if tid == own or not points or (completed is not None and tid not in completed):
                continue
            steps, best, mean = self._prefix_of(tid, points)
            if steps[-1] < step:
                continue
            i = bisect.bisect_right(steps, step) - 1
            b = mean[i] if average else best[i]
            if b is not None:  # the rule's best_up_to (or running average) on one point: itself
                done = completed is not None
                out.append(Curve([(step, self._sign * b)], steps[-1], done))
        return out

    def _prefix_of(
        self, tid: int, points: dict[int, float | None]
    ) -> tuple[list[int], list[float | None], list[float | None]]:
        """The trial's steps in order, and the (sign-adjusted) best and mean up to each."""
        cached = self._prefix.get(tid)
        if cached is None:
            steps = sorted(points)
            best: list[float | None] = []
            mean: list[float | None] = []
            top: float | None = None
            total, n = 0.0, 0
            for st in steps:
                v = points[st]
                if v is not None:
                    if top is None or self._sign * v > top:
                        top = self._sign * v
                    total, n = total + self._sign * v, n + 1
                best.append(top)
                mean.append(total / n if n else None)
            cached = self._prefix[tid] = (steps, best, mean)
        return cached


_COMPLETED_IDS = select(Trial.id).where(
    Trial.study_id == bindparam("study_id"), Trial.state == TrialState.COMPLETED.value
)


def _points_query(study_id: int, value: Any, after_id: int) -> Any:
    return (
        select(Measurement.id, Measurement.trial_id, Measurement.step, value)
        .join(Trial, Trial.id == Measurement.trial_id)
        .where(Trial.study_id == study_id, Measurement.id > after_id)
    )


def _refresh_curves(s: Session, study: Study, curves: Curves, metric: str, sign: float) -> None:
    """Bring `curves` up to date: the points with an id past the last one read, and all of
    them again when the count says some were missed (see CURVES_CHECK_S)."""
    value = Measurement.metrics[metric].as_float()
    if curves.metric != metric or curves._sign != sign:
        curves._clear(metric, sign)
    curves._merge(s.execute(_points_query(study.id, value, curves.max_id)).all())
    now = time.monotonic()
    if now - curves.checked_at >= CURVES_CHECK_S:
        curves.checked_at = now
        total = s.scalar(
            select(func.count(Measurement.id))
            .join(Trial, Trial.id == Measurement.trial_id)
            .where(Trial.study_id == study.id)
        )
        if total != sum(len(v) for v in curves.values.values()):
            curves._clear(metric, sign)
            curves._merge(s.execute(_points_query(study.id, value, 0)).all())


def early_stop(s: Session, trial_id: int, study: Study, step: int, curves: Curves) -> bool:
    """The study's early-stopping rule on the point just posted at `step`.

    The trial's own curve up to `step` is read afresh (an index range); the others' come from
    `curves`, the study's cache, fed with the points posted since the last call."""
    spec = wire.EarlyStopping.model_validate(study.early_stopping or {})
    if spec.rule == "none" or study.state != StudyState.RUNNING.value:
        return False
    metric = spec.metric or study.metric
    sign = 1.0 if study.goal == "maximize" else -1.0
    value = Measurement.metrics[metric].as_float()
    own = [
        (at, float(v))
        for at, v in s.execute(
            select(Measurement.step, value).where(
                Measurement.trial_id == trial_id, Measurement.step <= step, value.is_not(None)
            )
        ).all()
    ]
    # Vizier's median rule counts completed trials only, each by its running average.
    vizier = spec.rule == "median"
    done = set(s.scalars(_COMPLETED_IDS, {"study_id": study.id})) if vizier else None
    with curves.lock:
        _refresh_curves(s, study, curves, metric, sign)
        others = curves.others(trial_id, step, average=vizier, completed=done)
    curves.rows_read += len(own)
    rule = StoppingRule(
        rule=spec.rule,
        grace_steps=spec.grace_steps,
        min_trials=spec.min_trials,
        min_step=spec.min_step or 1,
        eta=spec.eta,
    )
    return should_stop(rule, goal=study.goal, step=step, own=own, others=others)


def best_trials(s: Session, studies: Sequence[Study]) -> dict[int, Trial]:
    """The best completed trial of each of these studies, in one query (a window over the
    page's studies, ordered by each study's goal), not one query per study."""
    if not studies:
        return {}
    signed = case((Study.goal == "maximize", -Trial.value), else_=Trial.value)
    rank = (
        func.row_number()
        .over(partition_by=Trial.study_id, order_by=(signed, Trial.number))
        .label("rank")
    )
    ranked = (
        select(Trial.id, rank)
        .join(Study, Study.id == Trial.study_id)
        .where(
            Trial.study_id.in_([st.id for st in studies]),
            Trial.state == TrialState.COMPLETED.value,
        )
        .subquery()
    )
    rows = s.scalars(select(Trial).join(ranked, ranked.c.id == Trial.id).where(ranked.c.rank == 1))
    return {t.study_id: t for t in rows}


def running_studies(s: Session, executors: list[str] | None) -> list[tuple[int, frozenset[str]]]:
    """Running studies meant for these executors: (id, what a worker must have to lease)."""
    if executors is None:
        rows = s.execute(_RUNNING)
    else:
        rows = s.execute(_RUNNING_FOR, {"executors": executors})
    return [(study_id, requirements(requires)) for study_id, requires in rows]


# What no worker can advertise: a stored `requires` that is not a list of strings (written by
# hand, say) makes its study wait rather than go to any worker.
UNREADABLE_REQUIREMENT = "(unreadable requirements)"


def requirements(stored: Any) -> frozenset[str]:
    """A study's `requires` column as a set (None: nothing)."""
    if stored is None:
        return frozenset()
    if not isinstance(stored, list) or not all(isinstance(r, str) for r in stored):
        return frozenset({UNREADABLE_REQUIREMENT})
    return frozenset(stored)


def waiting_for(requires: frozenset[str], workers: Sequence[frozenset[str]]) -> list[str]:
    """What a study waits for: nothing when one of these workers has all it requires, else
    what the closest of them lacks (all of it when there is none)."""
    if not requires:
        return []
    closest = requires
    for has in workers:
        if len(requires - has) < len(closest):
            closest = requires - has
    return sorted(closest)


def set_capabilities(s: Session, worker_id: str, capabilities: list[str]) -> None:
    """What a worker advertised last (its row exists: a lease touched it first)."""
    s.execute(
        update(Worker).where(Worker.id == worker_id).values(capabilities=capabilities),
        execution_options={"synchronize_session": False},
    )


def least_busy_first(s: Session, study_ids: list[int]) -> list[int]:
    """These studies, the least busy (fewest active trials) first."""
    if len(study_ids) < 2:
        return study_ids
    active = dict(s.execute(_ACTIVE_BY_STUDY, {"ids": study_ids}).all())
    return sorted(study_ids, key=lambda i: (active.get(i, 0), i))


def upserts(
    model: Any, key: Sequence[Any], updated: Sequence[str], **values: Any
) -> dict[str, Any]:
    """INSERT ... ON CONFLICT (key) DO UPDATE SET (the `updated` columns, from the new row),
    built once for each backend (SQLAlchemy has a dialect-specific insert for it)."""
    out = {}
    for backend, insert in (("postgresql", pg_insert), ("sqlite", sqlite_insert)):
        stmt = insert(model).values(**values)
        out[backend] = stmt.on_conflict_do_update(
            index_elements=list(key), set_={c: stmt.excluded[c] for c in updated}
        )
    return out


_WORKER_UPSERT = upserts(
    Worker,
    [Worker.id],
    ["last_seen", "trial_id"],
    id=bindparam("b_id"),
    first_seen=bindparam("b_now"),
    last_seen=bindparam("b_now"),
    trial_id=bindparam("b_trial"),
)


def touch_workers(s: Session, *, backend: str, now: datetime, seen: dict[str, int | None]) -> None:
    """Each worker seen now, holding its trial (or none): one statement for all (SQLAlchemy
    sends several rows as one multi-row INSERT, or one pipelined batch)."""
    # On the connection: a plain statement, without the ORM's bulk-DML handling around it.
    rows = [{"b_id": w, "b_now": now, "b_trial": t} for w, t in seen.items()]
    # One row (every heartbeat's touch) as a plain execute, not the executemany path.
    s.connection().execute(_WORKER_UPSERT[backend], rows[0] if len(rows) == 1 else rows)


_MEASUREMENT_UPSERT = upserts(
    Measurement,
    [Measurement.trial_id, Measurement.step],
    ["metrics", "created_at"],
    trial_id=bindparam("b_trial"),
    step=bindparam("b_step"),
    metrics=bindparam("b_metrics"),
    created_at=bindparam("b_at"),
)


def upsert_measurement(
    s: Session, *, backend: str, trial_id: int, step: int, metrics: dict[str, float], at: datetime
) -> None:
    """A learning-curve point (a repeat of the same step replaces it)."""
    s.connection().execute(
        _MEASUREMENT_UPSERT[backend],
        {"b_trial": trial_id, "b_step": step, "b_metrics": metrics, "b_at": at},
    )
