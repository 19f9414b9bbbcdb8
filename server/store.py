"""The study store: every read and write of studies, trials, measurements, artifacts and workers.

Each public method is one transaction (a completion that ends its study: two; a lease may try
several studies, one transaction each, and shares it with the other requests of this process
that want the same study at the same time, see server/combiner.py; a heartbeat's single
statement runs in autocommit on PostgreSQL) and returns wire models (autorl.client.models),
so no ORM object or driver exception leaves this module. The hot paths' statements are built
once, at import.

Locking (SELECT ... FOR UPDATE on PostgreSQL; SQLite's BEGIN IMMEDIATE locks the whole file):
handing out trials locks the study's row, which is what makes leases exclusive across threads,
processes and servers. The per-trial writes (heartbeat, measurement, completion, release, upload)
lock only their trial's row, so a hundred workers reporting do not queue behind one study lock;
no transaction ever holds a trial lock while waiting for a study lock, so there is no deadlock.

Raises: NotFoundError (unknown id), ConflictError (contradicts the stored state: a taken name,
a lease held by another worker, a full or stopped study), InvalidArgumentError (a request that
does not fit the study: parameters outside the space, a missing objective), UnavailableError
(the database is busy or gone; safe to retry).
"""

from __future__ import annotations

import hashlib
import logging
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any, Protocol

from sqlalchemy import delete, func, insert, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from autorl.client import models as wire
from autorl.client import study_file as sf

from . import convert, population, reuse, transfer, transitions
from . import queries as q
from .checkpoints import CheckpointHeader
from .combiner import Combiner
from .db import Database
from .designers.base import Observation
from .designers.space import (
    SearchSpace,
    SpaceError,
)
from .errors import ConflictError, InvalidArgumentError, NotFoundError
from .models import (
    Artifact,
    Checkpoint,
    Measurement,
    PopulationEvent,
    Study,
    StudyState,
    Trial,
    TrialState,
    Worker,
    utcnow,
)

log = logging.getLogger(__name__)

ACTIVE, QUEUED = TrialState.ACTIVE.value, TrialState.QUEUED.value


@dataclass(frozen=True)
class StudyDefinition:
    """What a designer needs to know of a study."""

    id: int
    algorithm: str
    goal: str
    parallel_trials: int
    max_trials: int
    seed: int
    space: SearchSpace
    num_trials: int  # trials the study holds already, of every state: the next trial's number
    created_at: datetime | None = None  # with `id`, names the study even if an id is reused


@dataclass(frozen=True)
class Snapshot:
    """A study's history as a designer takes it, read in one transaction."""

    definition: StudyDefinition
    completed: list[Observation]  # completed and infeasible trials, in trial-number order
    pending: list[dict[str, Any]]  # parameters of active and queued trials


class SuggestionSource(Protocol):
    """Where the lease path gets new trials' parameters (server/suggestions.py): `take` answers
    from suggestions made ahead of demand and never computes, so nothing slow runs inside a
    write transaction; `fill` has them made from a snapshot, outside any transaction."""

    def take(self, store: Store, study: StudyDefinition, count: int) -> list[dict[str, Any]]:
        """Up to `count` ready suggestions for trials numbered from `study.num_trials` on."""
        ...

    def fill(self, store: Store, study_id: int) -> None:
        """None was ready: return once the study's next suggestions are made (from
        `store.snapshot(study_id)`, here or by whoever makes them), or after a bounded wait."""
        ...


@dataclass(frozen=True)
class _Ask:
    """One request's part of a combined lease (see Store._lease_combined)."""

    worker_id: str
    count: int
    touch_empty: bool  # record the worker as holding nothing when it gets nothing


@dataclass(frozen=True)
class _Leased:
    study: Study  # as read under the lock, detached
    trials: list[wire.Trial]
    short: bool  # it wanted new suggestions and none was ready


@dataclass(frozen=True)
class MetricsFigures:
    trials_by_state: dict[str, int]
    expired_leases: int
    workers_seen: int
    running: int


# New trials' INSERT, built once (see queries.py); one statement for several rows, their ids in
# the rows' order.
_INSERT_TRIAL = insert(Trial).returning(Trial.id, sort_by_parameter_order=True)

# Tries of the lease path: make ready suggestions outside the lock, then lease them, when
# other requests or servers took them first.
_LEASE_TRIES = 5
# How stale a worker's last_seen may be (see Store._touch_worker), and how many are remembered.
WORKER_TOUCH = timedelta(seconds=5)
_MAX_TOUCHED = 10_000
# Which running studies serve a worker's executors is read by every POST /work, and changes
# only when a study is created, stopped, completed or deleted: this process keeps the list this
# long, drops it on its own such changes, and reads it afresh before it answers "no work", so a
# study another server has just created is not missed (a second's staleness only orders leases).
RUNNING_TTL_S = 1.0
_MAX_RUNNING_KEYS = 1000  # executor sets remembered (workers name a few)
# A worker's capabilities are written when they change, and again after this long (another
# server process may have written others meanwhile).
CAPABILITIES_REFRESH_S = 60.0
_MAX_CURVES = 256  # studies whose learning curves this process keeps for early stopping


class Store:
    def __init__(
        self,
        db: Database,
        *,
        lease_seconds: float = 300.0,
        max_attempts: int = 3,
        clock: Callable[[], datetime] = utcnow,
    ) -> None:
        self.db = db
        self.lease_duration = timedelta(seconds=lease_seconds)
        self._lease_s = float(lease_seconds)
        self.max_attempts = max_attempts
        self.clock = clock
        self._histories: dict[tuple[int, datetime | None], q.History] = {}
        self._histories_lock = threading.Lock()
        self._curves: dict[tuple[int, datetime | None], q.Curves] = {}  # for early stopping
        self._touched: dict[str, tuple[int | None, datetime]] = {}  # worker -> trial, when
        self._touched_lock = threading.Lock()
        self._running: dict[
            tuple[str, ...] | None, tuple[float, list[tuple[int, frozenset[str]]]]
        ] = {}
        self._capabilities: dict[str, tuple[list[str], float]] = {}  # worker -> stored, when
        self._running_lock = threading.Lock()
        self._leases: Combiner[_Ask, _Leased] = Combiner()
        # Called with a study's id, after commit, when its trials got results other than by
        # their own completion (copies of a reused training): the suggester's refresh hook.
        self.outcome_listeners: list[Callable[[int], None]] = []

    # --- studies ------------------------------------------------------------------------------

    def create_study(self, spec: wire.StudySpec) -> wire.Study:
        """Raises ConflictError when the name is taken, InvalidArgumentError when the study's
        designer cannot take its space."""
        _check_designer(spec)
        with self.db.transaction(write=True) as s:
            if s.scalar(select(Study.id).where(Study.name == spec.name)) is not None:
                raise ConflictError(f"a study named {spec.name!r} exists already")
            study = Study(**convert.study_columns(spec), state=StudyState.RUNNING.value)
            s.add(study)
            try:
                s.flush()
            except IntegrityError as exc:  # a concurrent create of the same name
                raise ConflictError(f"a study named {spec.name!r} exists already") from exc
            self._add_given_trials(s, study, spec.trials)
            out = self._study_out(s, study)
        self._forget_running()  # once committed: a list read before would lack the study
        return out

    def get_study(self, study_id: int) -> wire.Study:
        with self.db.transaction(write=False) as s:
            return self._study_out(s, q.study(s, study_id))

    def list_studies(
        self,
        *,
        offset: int = 0,
        limit: int = 100,
        state: str | None = None,
        executor: str | None = None,
    ) -> wire.StudyPage:
        """A page of studies (only those in `state` / for `executor` when given), with their
        counts and best trials from two grouped queries, not two per study."""
        where = []
        if state is not None:
            where.append(Study.state == state)
        if executor is not None:
            where.append(Study.executor == executor)
        with self.db.transaction(write=False) as s:
            total = s.scalar(select(func.count(Study.id)).where(*where)) or 0
            rows = s.scalars(
                select(Study).where(*where).order_by(Study.id).offset(offset).limit(limit)
            ).all()
            counts = q.counts(s, [r.id for r in rows])
            best = q.best_trials(s, rows)
            return wire.StudyPage(
                studies=[self._study_out(s, r, counts, best=best) for r in rows],
                total=total,
                offset=offset,
                limit=limit,
            )

    def stop_study(self, study_id: int) -> wire.Study:
        """No more suggestions; queued trials are stopped, active ones told `should_stop`."""
        with self.db.transaction(write=True) as s:
            study = q.study(s, study_id, lock=True)
            if study.state == StudyState.RUNNING.value:
                study.state = StudyState.STOPPED.value
                transitions.stop_queued(s, study.id, self.clock())
            out = self._study_out(s, study)
        self._forget_running()
        return out

    def delete_study(self, study_id: int, *, force: bool = False) -> None:
        """Remove a study with its trials, measurements and artifacts.

        Raises ConflictError while trials are active, unless `force`: their workers then meet
        NotFoundError on their next call and stop.
        """
        with self.db.transaction(write=True) as s:
            study = q.study(s, study_id, lock=True)
            active = s.scalar(
                select(func.count(Trial.id)).where(
                    Trial.study_id == study.id, Trial.state == ACTIVE
                )
            )
            if active and not force:
                raise ConflictError(
                    f"study {study.id} has {active} active trial(s); stop it and let them "
                    "finish, or delete with force=true"
                )
            # Children first, not left to ON DELETE CASCADE: the same on every backend.
            trial_ids = select(Trial.id).where(Trial.study_id == study.id).scalar_subquery()
            s.execute(delete(Artifact).where(Artifact.trial_id.in_(trial_ids)))
            s.execute(delete(Checkpoint).where(Checkpoint.trial_id.in_(trial_ids)))
            s.execute(delete(PopulationEvent).where(PopulationEvent.study_id == study.id))
            s.execute(delete(Measurement).where(Measurement.trial_id.in_(trial_ids)))
            s.execute(delete(Trial).where(Trial.study_id == study.id))
            s.execute(delete(Study).where(Study.id == study.id))
        self._forget_running()
        with self._histories_lock:  # nothing kept for a study outlives it
            for key in [k for k in self._histories if k[0] == study_id]:
                del self._histories[key]
            for key in [k for k in self._curves if k[0] == study_id]:
                del self._curves[key]

    # --- trials -------------------------------------------------------------------------------

    def add_trial(self, study_id: int, *, parameters: dict[str, Any]) -> wire.Trial:
        """A trial with given parameters, handed out before any suggestion.

        Raises InvalidArgumentError when the parameters are outside the space, ConflictError when
        the study is stopped or holds `max_trials` trials already.
        """
        with self.db.transaction(write=True) as s:
            study = q.study(s, study_id, lock=True)
            self._check_open(s, study)
            try:
                params = convert.search_space(study.parameters).check(parameters)
            except SpaceError as exc:
                raise InvalidArgumentError(str(exc), loc=("body", "parameters")) from exc
            trial = self._new_seed_trial(s, study, params)
            return self._trial_out(s, trial)

    def _add_given_trials(self, s: Session, study: Study, trials: list[wire.TrialCreate]) -> None:
        """The trials a new study is created with (seed trials, numbered 0, 1, ...); raises
        InvalidArgumentError naming the first whose parameters are outside the space."""
        space = convert.search_space(study.parameters)
        for i, body in enumerate(trials):
            try:
                params = space.check(body.parameters)
            except SpaceError as exc:
                raise InvalidArgumentError(f"trials[{i}]: {exc}") from exc
            self._new_seed_trial(s, study, params)

    def get_trial(self, trial_id: int) -> wire.Trial:
        with self.db.transaction(write=False) as s:
            return self._trial_out(s, q.trial(s, trial_id), measurements=True)

    def trial_curve(
        self, trial_id: int, *, after_step: int = -1, limit: int = 1000
    ) -> wire.CurvePage:
        """A page of the trial's learning curve: the points after `after_step`, in step order."""
        with self.db.transaction(write=False) as s:
            q.trial(s, trial_id)
            rows = q.curve(s, trial_id, limit=limit + 1, after_step=after_step)
            points = [wire.Measurement(step=st, metrics=m, created_at=at) for st, m, at in rows]
            return wire.CurvePage(measurements=points[:limit], more=len(points) > limit)

    def list_trials(
        self, study_id: int, *, state: str | None = None, offset: int = 0, limit: int = 100
    ) -> wire.TrialPage:
        with self.db.transaction(write=False) as s:
            q.study(s, study_id)
            where = [Trial.study_id == study_id]
            if state is not None:
                where.append(Trial.state == state)
            return self._trial_page(s, where, offset=offset, limit=limit)

    def _trial_page(
        self, s: Session, where: list[Any], *, offset: int, limit: int
    ) -> wire.TrialPage:
        total = s.scalar(select(func.count(Trial.id)).where(*where)) or 0
        rows = s.scalars(
            select(Trial).where(*where).order_by(Trial.number).offset(offset).limit(limit)
        ).all()
        ids = [t.id for t in rows]
        digests, kept = q.artifact_digests(s, ids), q.checkpoints(s, ids)
        return wire.TrialPage(
            trials=[
                self._trial_out(s, t, artifact=digests.get(t.id), checkpoint=kept.get(t.id, False))
                for t in rows
            ],
            total=total,
            offset=offset,
            limit=limit,
        )

    # --- leases -------------------------------------------------------------------------------

    def lease(
        self, study_id: int, *, worker_id: str, count: int, source: SuggestionSource
    ) -> list[wire.Trial]:
        """Lease up to `count` trials of one study: queued ones first (seed trials and trials
        whose lease expired), then new suggestions, within `max_trials` in total and
        `parallel_trials` active at once. An empty list when the study has nothing to hand out.

        The write transaction only hands out suggestions made ahead; when none is ready it ends,
        the suggestions are made outside it (`source.fill`), and the lease is tried again."""
        leased: list[wire.Trial] = []
        for _ in range(_LEASE_TRIES):
            ask = _Ask(worker_id, count - len(leased), touch_empty=True)
            got = self._lease_combined(study_id, ask, source)
            leased += got.trials
            if not got.short or len(leased) >= count:
                break
            source.fill(self, study_id)
        return leased

    def lease_any(
        self,
        *,
        worker_id: str,
        executors: list[str] | None,
        source: SuggestionSource,
        capabilities: list[str] | None = None,
    ) -> wire.Work | None:
        """Lease one trial of any running study meant for these executors whose requirements
        are all among the worker's `capabilities`, the least busy first.

        Each study is tried in its own transaction, so no two study locks are ever held at once.
        The `study` of the answer is its definition: counts and best trial are left out (a
        worker needs neither, and they cost a read of the study's history; GET the study)."""
        running, cached = self._running_studies(executors, capabilities)
        work = self._lease_first(running, worker_id, source)
        if work is None and cached:  # a list up to a second old: read it afresh before "none"
            fresh, _ = self._running_studies(executors, capabilities, fresh=True)
            if fresh != running:
                work = self._lease_first(fresh, worker_id, source)
        changed = self._capabilities_changed(worker_id, capabilities)
        if work is None:
            with self.db.transaction(write=True) as s:
                self._touch_worker(s, worker_id, None)
                self._sweep_stopped(s)
                if changed is not None:
                    q.set_capabilities(s, worker_id, changed)
        elif changed is not None:  # (rarely: a worker says the same every time)
            with self.db.transaction(write=True) as s:
                q.set_capabilities(s, worker_id, changed)
        return work

    def _capabilities_changed(
        self, worker_id: str, capabilities: list[str] | None
    ) -> list[str] | None:
        """The capabilities to store for this worker, or None when this process stored the same
        less than CAPABILITIES_REFRESH ago (or the worker said none)."""
        if capabilities is None:
            return None
        caps = sorted(set(capabilities))
        now = time.monotonic()
        with self._touched_lock:
            last = self._capabilities.get(worker_id)
            if last is not None and last[0] == caps and now - last[1] < CAPABILITIES_REFRESH_S:
                return None
            self._capabilities[worker_id] = (caps, now)
            while len(self._capabilities) > _MAX_TOUCHED:
                self._capabilities.pop(next(iter(self._capabilities)))
        return caps

    def _lease_first(
        self, study_ids: list[int], worker_id: str, source: SuggestionSource
    ) -> wire.Work | None:
        if len(study_ids) > 1:
            with self.db.transaction(write=False) as s:
                study_ids = q.least_busy_first(s, study_ids)
        for _ in range(_LEASE_TRIES):
            short: list[int] = []
            for study_id in study_ids:
                try:
                    got = self._lease_combined(study_id, _Ask(worker_id, 1, False), source)
                except NotFoundError:  # deleted since the list was read
                    self._forget_running()
                    continue
                except InvalidArgumentError:  # an unreadable stored study: serve the others
                    log.warning("study %d cannot be leased from", study_id, exc_info=True)
                    continue
                if got.trials:  # no counts (see above)
                    study = convert.study_out(got.study, counts={}, best=None)
                    return wire.Work(trial=got.trials[0], study=study)
                if got.short:
                    short.append(study_id)
            if not short:
                break
            source.fill(self, short[0])
            study_ids = short
        return None

    def _lease_combined(self, study_id: int, ask: _Ask, source: SuggestionSource) -> _Leased:
        """Lease from one study for this request and for every other request of this process
        that wants to when the study's lock is taken: one transaction, one lock wait, for all of
        them (server/combiner.py says why)."""
        return self._leases.submit(
            (study_id, id(source)), ask, lambda _, asks: self._serve_leases(study_id, asks, source)
        )

    def lease_combining(self) -> tuple[int, int]:
        """This process's lease transactions so far, and the lease attempts they served."""
        return self._leases.batches, self._leases.served

    def _serve_leases(
        self, study_id: int, asks: Sequence[_Ask], source: SuggestionSource
    ) -> list[_Leased]:
        with self.db.transaction(write=True) as s:
            study = q.study(s, study_id, lock=True)
            shares, short = self._lease_locked(s, study, asks, source)
            self._touch_workers(
                s,
                [
                    (ask.worker_id, got[-1].id if got else None)
                    for ask, got in zip(asks, shares, strict=True)
                    if got or ask.touch_empty
                ],
            )
            # Only an earlier attempt can have left a checkpoint to resume from.
            again = [t.id for got in shares for t in got if t.attempt > 1]
            kept = q.checkpoints(s, again)
        # The answers are built once the study's lock is released. (A trial just leased has no
        # policy: an earlier attempt's went with its curve.)
        return [
            _Leased(
                study,
                [
                    convert.trial_out(
                        t,
                        artifact=None,
                        lease_seconds=self._lease_s,
                        checkpoint=convert.checkpoint_out(kept[t.id]) if t.id in kept else None,
                    )
                    for t in got
                ],
                short=short and len(got) < ask.count,
            )
            for ask, got in zip(asks, shares, strict=True)
        ]

    def snapshot(self, study_id: int, *, history: bool = True) -> Snapshot:
        """The study's history for its designer. Reads the trials finished since the last
        snapshot of this study in this process, not the whole history. `history=False`: the
        definition alone, with no trials (for a designer that ignores them)."""
        with self.db.transaction(write=False) as s:
            study = q.study(s, study_id)
            if not history:
                return Snapshot(self._definition(s, study), [], [])
            seen = self._history(study)
            with seen.lock:
                completed = q.read_finished(s, study, seen)
                pending = list(
                    s.scalars(
                        select(Trial.parameters)
                        .where(Trial.study_id == study.id, Trial.state.in_(wire.OPEN_STATES))
                        .order_by(Trial.number)
                    )
                )
                return Snapshot(self._definition(s, study), completed, pending)

    def heartbeat(self, trial_id: int, *, worker_id: str, attempt: int | None = None) -> wire.Lease:
        """Extend the lease. Raises ConflictError when the lease has passed to another worker
        (or to another attempt: `attempt`, when given, is the one the caller holds)."""
        # One statement (and a worker touch every WORKER_TOUCH): no transaction around them.
        with self.db.transaction(write=True, single=True) as s:
            held = self._held_trial(s, trial_id, worker_id, attempt)
            self._touch_worker(s, worker_id, held.id)
            return convert.lease_out(held, lease_seconds=self._lease_s)

    def add_measurement(
        self,
        trial_id: int,
        *,
        worker_id: str,
        step: int,
        metrics: dict[str, float],
        attempt: int | None = None,
        diverged: bool = False,
    ) -> wire.Lease:
        """Record a point of the learning curve (a repeat of the same step replaces it). In a
        population study, answer the member's decision when one is due at `step`
        (server/population.py); `diverged`: the member's training diverged at `step` (no point
        is kept; the decision replaces it by exploit when a donor has a checkpoint)."""
        with self.db.transaction(write=True) as s:
            held = self._held_trial(s, trial_id, worker_id, attempt)
            study = q.study(s, held.study_id)
            # After the trial's compare-and-set, which holds its row until commit: a curve point
            # is only ever written for the attempt that holds the lease.
            if not diverged:
                q.upsert_measurement(
                    s,
                    backend=self.db.backend,
                    trial_id=held.id,
                    step=step,
                    metrics=metrics,
                    at=self.clock(),
                )
            self._touch_worker(s, worker_id, held.id)
            stop = not diverged and q.early_stop(s, held.id, study, step, self._curves_of(study))
            decision = population.decide(
                s, held, study, worker_id=worker_id, step=step, diverged=diverged, now=self.clock()
            )
            return convert.lease_out(
                held, lease_seconds=self._lease_s, early_stop=stop, decision=decision
            )

    def population_history(self, study_id: int) -> wire.PopulationHistory:
        """A population study's decisions in the order they were made (its members' lineage)."""
        with self.db.transaction(write=False) as s:
            q.study(s, study_id)
            return wire.PopulationHistory(study_id=study_id, events=population.history(s, study_id))

    def complete(
        self,
        trial_id: int,
        *,
        worker_id: str,
        metrics: dict[str, float] | None = None,
        infeasible_reason: str | None = None,
        attempt: int | None = None,
        fingerprint: str | None = None,
    ) -> wire.Trial:
        """Finish a trial with its metrics (the objective among them) or as infeasible.

        `fingerprint`: the training these metrics are a full result of (a later identical
        training reuses them, and trials waiting for this one are completed as its copies);
        None for a result that is not, e.g. one stopped early.

        Repeating the same completion returns the trial unchanged; a different outcome for a
        finished trial, or a completion by a worker that no longer holds it (or of an `attempt`
        whose lease has passed), is a ConflictError.
        """
        _, out = self._complete(
            trial_id, worker_id, metrics, infeasible_reason, attempt, fingerprint, answer=True
        )
        assert out is not None
        return out

    def claim(
        self, trial_id: int, *, worker_id: str, fingerprint: str, attempt: int | None = None
    ) -> wire.Claim:
        """Before training a trial it holds, a worker says what the training is (its
        fingerprint): reuse a finished identical training, wait for one in progress, or train
        (server/reuse.py). ConflictError when the worker (in `attempt`, when given) no longer
        holds the trial."""
        with self.db.transaction(write=True) as s:
            trial, study, next_number = q.locked_trial_and_study(s, trial_id)
            self._check_holder(trial, worker_id, allow_requeued=False, attempt=attempt)
            got = reuse.claim(s, trial, study, fingerprint, self.clock())
            if got.action != "train":
                self._touch_worker(s, worker_id, None)
            out = self._trial_out(s, got.trial, measurements=got.action == "reused")
            last = got.action == "reused" and q.is_done(s, study, next_number)
        if last:
            with self.db.transaction(write=True) as s:
                self._maybe_finish_study(s, q.study(s, study.id, lock=True))
        if got.action == "reused":
            self._notify({study.id})
        return wire.Claim(action=got.action, trial=out, source_trial_id=got.source_trial_id)

    def _notify(self, study_ids: set[int]) -> None:
        for study_id in sorted(study_ids):
            for listener in self.outcome_listeners:
                listener(study_id)

    def _finish_studies(self, study_ids: set[int]) -> None:
        """Each study whose last trial may just have been completed by a copy."""
        for study_id in sorted(study_ids):
            with self.db.transaction(write=True) as s:
                self._maybe_finish_study(s, q.study(s, study_id, lock=True))

    def finish(
        self,
        trial_id: int,
        *,
        worker_id: str,
        metrics: dict[str, float] | None = None,
        infeasible_reason: str | None = None,
        attempt: int | None = None,
        fingerprint: str | None = None,
    ) -> int:
        """`complete`, answering only the trial's study id: for POST /work, which then leases
        the worker's next trial and answers with that. It skips what that answer does not need:
        reading the learning curve and the artifact, and touching the worker (the lease does)."""
        study_id, _ = self._complete(
            trial_id, worker_id, metrics, infeasible_reason, attempt, fingerprint, answer=False
        )
        return study_id

    def _complete(
        self,
        trial_id: int,
        worker_id: str,
        metrics: dict[str, float] | None,
        infeasible_reason: str | None,
        attempt: int | None,
        fingerprint: str | None = None,
        *,
        answer: bool,
    ) -> tuple[int, wire.Trial | None]:
        with self.db.transaction(write=True) as s:
            trial, study, next_number = q.locked_trial_and_study(s, trial_id)
            if trial.state in wire.FINISHED_STATES:
                if self._same_outcome(trial, worker_id, metrics, infeasible_reason, attempt):
                    same = self._trial_out(s, trial, measurements=True) if answer else None
                    return study.id, same
                raise ConflictError(f"trial {trial.id} is {trial.state} already")
            self._check_holder(trial, worker_id, allow_requeued=True, attempt=attempt)
            if metrics is not None and study.metric not in metrics:
                raise InvalidArgumentError(
                    f"metrics lack the study's objective {study.metric!r} (got {sorted(metrics)})",
                    loc=("body", "metrics", study.metric),
                    kind="missing",
                )
            value = None if metrics is None else float(metrics[study.metric])
            done = transitions.complete(
                s,
                transitions.Seen.of(trial),
                self.clock(),
                metrics=metrics,
                value=value,
                infeasible_reason=infeasible_reason,
                fingerprint=fingerprint if metrics is not None else None,
            )
            if done is None:  # cannot happen while we hold the row lock; refuse rather than guess
                raise self._lost(s, trial_id, worker_id)
            # Finished: nothing will resume from its checkpoint (its policy is the artifact);
            # a population study's completed member stays a donor until the study is done.
            if done.state != TrialState.COMPLETED.value or population.rule_of(study).rule == "none":
                s.execute(delete(Checkpoint).where(Checkpoint.trial_id == trial.id))
            copied: set[int] = set()
            if done.fingerprint is not None:
                copied = reuse.complete_waiters(s, done, self.clock())
            out = None
            if answer:
                self._touch_worker(s, worker_id, None)
                out = self._trial_out(s, done, measurements=True)
            last = q.is_done(s, study, next_number)
        if last:  # a separate transaction: take the study lock holding no trial lock
            with self.db.transaction(write=True) as s:
                self._maybe_finish_study(s, q.study(s, study.id, lock=True))
        if copied:
            self._finish_studies(copied)
            self._notify(copied)
        return study.id, out

    def release(self, trial_id: int, *, worker_id: str, attempt: int | None = None) -> wire.Trial:
        """Give a held trial back to the queue now (a worker shutting down)."""
        with self.db.transaction(write=True) as s:
            trial, study, _ = q.locked_trial_and_study(s, trial_id)
            self._check_holder(trial, worker_id, allow_requeued=False, attempt=attempt)
            running = study.state == StudyState.RUNNING.value
            released = transitions.release(
                s, transitions.Seen.of(trial), self.clock(), running=running
            )
            if released is None:
                raise self._lost(s, trial_id, worker_id)
            self._touch_worker(s, worker_id, None)
            return self._trial_out(s, released)

    # --- artifacts ----------------------------------------------------------------------------

    def put_artifact(
        self,
        trial_id: int,
        *,
        worker_id: str,
        content: bytes,
        attempt: int | None = None,
        sha256: str | None = None,
    ) -> wire.ArtifactInfo:
        """Store the trained policy of a trial this worker holds (in `attempt`, when given): it
        is active under its name, or back in the queue after its lease expired with nobody
        holding it since (its completion is still welcome then, and so is its policy).

        A finished trial's policy never changes: ConflictError. `sha256` (hex), when the
        uploader sent one, must be the content's: InvalidArgumentError otherwise."""
        digest = hashlib.sha256(content).hexdigest()
        if sha256 is not None and sha256 != digest:
            raise InvalidArgumentError(
                f"the body's SHA-256 is {digest}, not the {sha256} its Repr-Digest names: it "
                "changed on the way; upload it again"
            )
        with self.db.transaction(write=True) as s:
            trial = q.trial(s, trial_id, lock=True)
            if trial.state in wire.FINISHED_STATES:
                raise ConflictError(
                    f"trial {trial.id} is {trial.state}: a finished trial's policy cannot "
                    "change (upload it before completing the trial)"
                )
            self._check_holder(trial, worker_id, allow_requeued=True, attempt=attempt)
            art = s.get(Artifact, trial.id)
            if art is None:
                art = Artifact(trial_id=trial.id, content=content, worker_id=worker_id)
                s.add(art)
            art.content, art.size, art.sha256 = content, len(content), digest
            art.worker_id, art.created_at = worker_id, self.clock()
            return wire.ArtifactInfo(trial_id=trial.id, size=len(content), sha256=digest)

    def get_artifact(self, trial_id: int) -> tuple[bytes, str]:
        """The policy's bytes and their SHA-256 (hex), as stored with them at upload."""
        with self.db.transaction(write=False) as s:
            q.trial(s, trial_id)
            art = s.get(Artifact, trial_id)
            if art is None:
                raise NotFoundError(f"trial {trial_id} has no artifact")
            return art.content, art.sha256

    # --- checkpoints --------------------------------------------------------------------------

    def put_checkpoint(
        self,
        trial_id: int,
        *,
        worker_id: str,
        step: int,
        content: bytes,
        header: CheckpointHeader,
        attempt: int | None = None,
    ) -> wire.CheckpointInfo:
        """Keep a running trial's latest checkpoint (it replaces the one before), uploaded by the
        worker that holds its lease. Raises ConflictError when the worker does not hold it (or
        this attempt has uploaded a later one), InvalidArgumentError when the checkpoint says it
        is of another study, trial or step, or its policy's layout is not that of the trial's
        current checkpoint (it could not be resumed where that one can)."""
        with self.db.transaction(write=True) as s:
            trial = q.trial(s, trial_id, lock=True)
            self._check_holder(trial, worker_id, allow_requeued=False, attempt=attempt)
            if (header.study_id, header.trial_id) != (trial.study_id, trial.id):
                raise InvalidArgumentError(
                    f"this checkpoint is of trial {header.trial_id} of study {header.study_id}, "
                    f"not of trial {trial.id} of study {trial.study_id}; upload a trial's own"
                )
            if header.step != step:
                raise InvalidArgumentError(
                    f"the request says step {step}, the checkpoint step {header.step}"
                )
            kept = s.get(Checkpoint, trial.id)
            if kept is not None and kept.layout != header.layout:
                raise InvalidArgumentError(
                    "an incompatible architecture: this checkpoint's policy network (its tensors' "
                    f"names, dtypes and shapes) is not that of the trial's checkpoint at step "
                    f"{kept.step}, which the trial would resume from; delete that one first "
                    "(DELETE .../checkpoint) if the trial started over with another network"
                )
            if kept is not None and kept.attempt == trial.attempt and kept.step > step:
                raise ConflictError(
                    f"trial {trial.id} has a later checkpoint of this attempt (step {kept.step})"
                )
            if kept is None:
                kept = Checkpoint(trial_id=trial.id)
                s.add(kept)
            kept.step, kept.attempt, kept.worker_id = step, trial.attempt, worker_id
            kept.content, kept.size = content, len(content)
            kept.sha256, kept.layout = hashlib.sha256(content).hexdigest(), header.layout
            kept.source_trial_id = None
            kept.created_at = self.clock()
            s.flush()
            return convert.checkpoint_out(kept)

    def get_checkpoint(self, trial_id: int) -> tuple[bytes, wire.CheckpointInfo]:
        """The trial's latest checkpoint and its description; NotFoundError when it has none."""
        with self.db.transaction(write=False) as s:
            q.trial(s, trial_id)
            kept = s.get(Checkpoint, trial_id)
            if kept is None:
                raise NotFoundError(f"trial {trial_id} has no checkpoint")
            return kept.content, convert.checkpoint_out(kept)

    def delete_checkpoint(
        self, trial_id: int, *, worker_id: str, attempt: int | None = None
    ) -> None:
        """Drop the trial's checkpoint (its worker could not resume from it and started over).
        Raises ConflictError when the worker does not hold the trial (in `attempt`)."""
        with self.db.transaction(write=True) as s:
            trial = q.trial(s, trial_id, lock=True)
            self._check_holder(trial, worker_id, allow_requeued=False, attempt=attempt)
            s.execute(delete(Checkpoint).where(Checkpoint.trial_id == trial.id))

    # --- moving studies (server/transfer.py; the file: client/study_file.py) -------------------

    def export_study(self, study_id: int, *, artifacts: bool) -> Iterator[Any]:
        """The study's record, then each trial's record followed by its measurements and (with
        `artifacts`) its transfer.Policy, in number order: what server/api/study_file.write
        makes a file of. NotFoundError at once; the rest is read as it is consumed, a page per
        read transaction, so a study that runs meanwhile is exported as each page found it."""
        with self.db.transaction(write=False) as s:
            record = convert.study_record(q.study(s, study_id))
        return self._export(study_id, record, artifacts=artifacts)

    def _export(self, study_id: int, record: sf.StudyRecord, *, artifacts: bool) -> Iterator[Any]:
        yield record
        after = -1
        while True:
            with self.db.transaction(write=False) as s:
                page = transfer.trial_page(s, study_id, after, transfer.TRIAL_PAGE)
            if not page:
                return
            curve = transfer.curve_after(self._read, [trial_id for trial_id, _ in page])
            point = next(curve, None)
            for trial_id, t in page:
                yield t
                while point is not None and point.trial == t.number:
                    yield point
                    point = next(curve, None)
                if artifacts and t.has_artifact:
                    with self.db.transaction(write=False) as s:
                        policy = transfer.policy(s, trial_id, t.number)
                    if policy is None:  # the file would lack what its trial line promises
                        raise NotFoundError(f"trial {trial_id}'s policy went during the export")
                    yield policy
            after = page[-1][1].number

    def _read(self, fn: Callable[[Session], Any]) -> Any:
        with self.db.transaction(write=False) as s:
            return fn(s)

    def import_study(self, items: Iterable[transfer.Item]) -> wire.Study:
        """Create a study with its trials, curves and policies from a checked study file
        (server/api/study_file.read: the study first), in one transaction: all of it or
        nothing. Raises ConflictError when the name is taken, InvalidArgumentError when the
        study's designer cannot take its space. An active trial comes in queued (stopped, in a
        stopped study): its lease was the source's (transfer.trial_row)."""
        it = iter(items)
        record = next(it)
        assert isinstance(record, sf.StudyRecord)
        _check_designer(record)
        taken = ConflictError(
            f"a study named {record.name!r} exists already; import it under another name "
            "(the `name` query parameter; `autorl study import FILE --name NEW_NAME`)"
        )
        now = self.clock()
        with self.db.transaction(write=True) as s:
            if s.scalar(select(Study.id).where(Study.name == record.name)) is not None:
                raise taken
            try:
                study = transfer.add_study(s, record, now)
            except IntegrityError as exc:  # a concurrent create of the same name
                raise taken from exc
            transfer.add_contents(s, study, it, now, progress=lambda: self.db.still_going(s))
            out = self._study_out(s, study)
        self._forget_running()
        return out

    # --- status -------------------------------------------------------------------------------

    def metrics_figures(self, *, worker_seen_seconds: float = 600.0) -> MetricsFigures:
        """Aggregates for /metrics: a few grouped queries, read at scrape time."""
        since = self.clock() - timedelta(seconds=worker_seen_seconds)
        with self.db.transaction(write=False) as s:
            by_state = dict(
                s.execute(select(Trial.state, func.count(Trial.id)).group_by(Trial.state)).all()
            )
            expired = s.scalar(select(func.coalesce(func.sum(Trial.expirations), 0)))
            workers = s.scalar(select(func.count(Worker.id)).where(Worker.last_seen >= since))
            running = s.scalar(
                select(func.count(Study.id)).where(Study.state == StudyState.RUNNING.value)
            )
        return MetricsFigures(
            trials_by_state={st.value: int(by_state.get(st.value, 0)) for st in TrialState},
            expired_leases=int(expired or 0),
            workers_seen=int(workers or 0),
            running=int(running or 0),
        )

    def status(self, *, worker_seen_seconds: float) -> wire.Activity:
        now = self.clock()
        with self.db.transaction(write=False) as s:
            counts = q.counts(s, None)
            best = q.best_values(s)
            workers = [
                wire.WorkerStatus(
                    id=w.id,
                    last_seen=w.last_seen,
                    trial_id=w.trial_id,
                    capabilities=sorted(q.requirements(w.capabilities)),
                )
                for w in s.scalars(
                    select(Worker)
                    .where(Worker.last_seen >= now - timedelta(seconds=worker_seen_seconds))
                    .order_by(Worker.id)
                )
            ]
            has = [frozenset(w.capabilities) for w in workers]
            studies = [
                wire.StudyStatus(
                    id=st.id,
                    name=st.name,
                    state=st.state,  # type: ignore[arg-type]
                    counts=counts.get(st.id, {}),
                    best_value=best.get(st.id),
                    max_trials=st.max_trials,
                    waiting_for=q.waiting_for(q.requirements(st.requires), has)
                    if st.state == StudyState.RUNNING.value
                    else [],
                )
                for st in s.scalars(select(Study).order_by(Study.id))
            ]
            done: list[datetime] = [
                t
                for t in s.scalars(
                    select(Trial.completed_at).where(
                        Trial.state == TrialState.COMPLETED.value,
                        Trial.completed_at >= now - timedelta(hours=24),
                    )
                )
                if t is not None
            ]
        last_hour = sum(1 for t in done if t >= now - timedelta(hours=1))
        span_h = (now - min(done)).total_seconds() / 3600 if done else 0.0
        per_hour = len(done) / max(span_h, 1.0) if done else 0.0
        return wire.Activity(
            studies=studies,
            workers=workers,
            completed_last_hour=last_hour,
            completed_per_hour=per_hour,
        )

    # --- internals ----------------------------------------------------------------------------

    def _held_trial(
        self, s: Session, trial_id: int, worker_id: str, attempt: int | None
    ) -> transitions.Extended:
        """The trial this worker holds, its lease extended (heartbeats and measurements)."""
        expires = self.clock() + self.lease_duration
        extended = transitions.extend(s, trial_id, worker_id, expires, attempt)
        if extended is None:  # absent, or not this worker's: read it to say which
            trial = q.trial(s, trial_id)
            self._check_holder(trial, worker_id, allow_requeued=False, attempt=attempt)
            raise self._lost(s, trial_id, worker_id)
        return extended

    def _lost(self, s: Session, trial_id: int, worker_id: str) -> ConflictError:
        """The error for a compare-and-set that found the row changed under it (SQLite cannot
        take row locks, and a lock-free read may be stale): says what the trial is now."""
        trial = q.trial(s, trial_id)
        try:
            self._check_holder(trial, worker_id, allow_requeued=False)
        except ConflictError as exc:
            return exc
        return ConflictError(f"trial {trial_id} changed concurrently; retry")

    def _check_holder(
        self, trial: Trial, worker_id: str, *, allow_requeued: bool, attempt: int | None = None
    ) -> None:
        """The worker holds the trial: it is active under its name (an expired lease that
        nobody took over still counts), or, for a completion, it was put back in the queue
        after this worker's lease expired and nobody has taken it since. With `attempt`, in
        that attempt: one worker id can run two attempts (two processes, or a restart), and
        only the latest may write."""
        if attempt is not None and attempt != trial.attempt:
            raise ConflictError(
                f"trial {trial.id} is in attempt {trial.attempt}; attempt {attempt}, of this "
                "request, lost its lease: stop working on it"
            )
        if trial.worker_id == worker_id and (
            trial.state == ACTIVE or (allow_requeued and trial.state == QUEUED)
        ):
            return
        if trial.state == ACTIVE:
            raise ConflictError(
                f"trial {trial.id} is leased to worker {trial.worker_id!r} "
                f"(attempt {trial.attempt}), not to {worker_id!r}; stop working on it"
            )
        raise ConflictError(
            f"trial {trial.id} is {trial.state}, not leased to {worker_id!r}; stop working on it"
        )

    @staticmethod
    def _same_outcome(
        trial: Trial,
        worker_id: str,
        metrics: dict[str, float] | None,
        reason: str | None,
        attempt: int | None,
    ) -> bool:
        if trial.worker_id != worker_id or attempt not in (None, trial.attempt):
            return False
        if trial.state == TrialState.COMPLETED.value:
            return metrics is not None and trial.metrics == metrics
        return trial.state == TrialState.INFEASIBLE.value and trial.reason == reason

    def _check_open(self, s: Session, study: Study) -> None:
        if study.state != StudyState.RUNNING.value:
            raise ConflictError(f"study {study.id} is {study.state}; it takes no more trials")
        if q.next_number(s, study.id) >= study.max_trials:
            raise ConflictError(f"study {study.id} holds its max_trials={study.max_trials} trials")

    def _new_seed_trial(self, s: Session, study: Study, params: dict[str, Any]) -> Trial:
        """A queued trial with given parameters, numbered next (numbers run 0, 1, 2, ... within
        a study; suggested trials are inserted leased, in _lease_locked)."""
        trial = Trial(
            study_id=study.id,
            number=q.next_number(s, study.id),
            parameters=params,
            state=QUEUED,
            is_seed=True,
        )
        s.add(trial)
        s.flush()
        return trial

    def _requeue_expired(self, s: Session, study: Study, now: datetime) -> None:
        expired = q.expired_trials(s, study.id, now)
        running = study.state == StudyState.RUNNING.value
        for trial_id, state, attempt, worker, expirations in expired:
            # worker_id stays when requeued: that worker may still complete it.
            transitions.expire(
                s,
                transitions.Seen(trial_id, state, attempt, worker),
                now,
                expirations=expirations,
                max_expirations=self.max_attempts,
                running=running,
            )
        if expired:
            self._maybe_finish_study(s, study)

    def _sweep_stopped(self, s: Session) -> None:
        """Stop the expired trials of stopped studies: no lease path visits those studies, so a
        dead worker's trial would otherwise stay active there forever. Done when a worker finds
        no work, which is when the service has time for it."""
        stopped = select(Study.id).where(Study.state == StudyState.STOPPED.value)
        transitions.stop_expired(s, stopped.scalar_subquery(), self.clock())

    def _lease_locked(
        self, s: Session, study: Study, asks: Sequence[_Ask], source: SuggestionSource
    ) -> tuple[list[list[Trial]], bool]:
        """The trials leased for each ask, in order (each up to its count, the first asks first,
        queued trials before new ones), and whether new suggestions were wanted but not ready.

        Reads only the study's open trials and its last trial number, never its history."""
        shares: list[list[Trial]] = [[] for _ in asks]
        now = self.clock()
        # One statement for what four read (the lock is held until commit, and under load each
        # round trip while holding it costs every other lease of the study its wait as well).
        open_ = q.open_trials(s, study.id, now)
        if open_.expired:
            self._requeue_expired(s, study, now)
            open_ = q.open_trials(s, study.id, now)
        if study.state != StudyState.RUNNING.value:
            return shares, False
        # Who is to get each trial: the asks in order, each for as many as it wants.
        holders = [i for i, ask in enumerate(asks) for _ in range(ask.count)]
        capacity = min(len(holders), study.parallel_trials - open_.active)
        if capacity <= 0:
            return shares, False
        chosen = []
        if open_.queued:
            chosen = q.queued_trials(s, study.id, capacity)
        total = 0 if open_.last is None else open_.last + 1
        fresh = min(capacity - len(chosen), study.max_trials - total)
        short = False
        params: list[dict[str, Any]] = []
        if fresh > 0:
            params = source.take(self, self._definition(s, study, total), fresh)
            short = len(params) < fresh
        if not chosen and not params and not short:
            # Two last completions that commit together may each see the other still open.
            self._maybe_finish_study(s, study)
        # The lease clock starts now that the suggestions are made, not when the request came.
        now = self.clock()
        given = 0  # holders served
        for t in chosen:
            # A queued trial read above may have been completed since by the worker whose lease
            # had expired: the compare-and-set then leaves it alone.
            holder = holders[given]
            got = transitions.lease(
                s, transitions.Seen.of(t), asks[holder].worker_id, now, now + self.lease_duration
            )
            if got is None:
                continue
            if got.attempt > 1:
                # A new attempt starts afresh: its own policy, and its own curve but for the
                # points up to the checkpoint it resumes from (its curve goes on from there).
                kept = q.drop_curve_after_checkpoint(s, got.id)
                s.execute(delete(Artifact).where(Artifact.trial_id == got.id))
                self._curves_of(study).keep_up_to(got.id, kept)
            shares[holder].append(got)
            given += 1
        # New trials are born leased, their first attempt: no row existed to compare and set.
        # Inserted as plain rows, in one statement (the unit of work cost more than the INSERT),
        # and answered from objects outside the session, built from the same values.
        rows = [
            {
                "study_id": study.id,
                "number": total + i,
                "parameters": p,
                "state": ACTIVE,
                "is_seed": False,
                "worker_id": asks[holder].worker_id,
                "attempt": 1,
                "expirations": 0,
                "lease_expires_at": now + self.lease_duration,
                "created_at": now,
                "started_at": now,
            }
            for i, (p, holder) in enumerate(zip(params, holders[given:], strict=False))
        ]
        if rows:
            ids = s.connection().execute(_INSERT_TRIAL, rows).scalars().all()
            for trial_id, row, holder in zip(ids, rows, holders[given:], strict=False):
                shares[holder].append(Trial(id=trial_id, **row))
        return shares, short

    def _definition(
        self, s: Session, study: Study, num_trials: int | None = None
    ) -> StudyDefinition:
        return StudyDefinition(
            id=study.id,
            algorithm=study.algorithm,
            goal=study.goal,
            parallel_trials=study.parallel_trials,
            max_trials=study.max_trials,
            seed=study.seed,
            space=convert.search_space(study.parameters),
            num_trials=q.next_number(s, study.id) if num_trials is None else num_trials,
            created_at=study.created_at,
        )

    def _curves_of(self, study: Study) -> q.Curves:
        key = (study.id, study.created_at)
        with self._histories_lock:
            curves = self._curves.get(key)
            if curves is None:
                if len(self._curves) >= _MAX_CURVES:  # the least recently made goes
                    self._curves.pop(next(iter(self._curves)))
                curves = self._curves[key] = q.Curves()
            return curves

    def _history(self, study: Study) -> q.History:
        key = (study.id, study.created_at)
        with self._histories_lock:
            history = self._histories.get(key)
            if history is None:
                history = self._histories[key] = q.History()
            return history

    def _maybe_finish_study(self, s: Session, study: Study) -> None:
        """Mark a finished study completed; `study` must be locked."""
        if study.state == StudyState.RUNNING.value and q.is_done(s, study):
            study.state = StudyState.COMPLETED.value
            # No member resumes or is copied from any more (a population study's donors).
            ids = select(Trial.id).where(Trial.study_id == study.id).scalar_subquery()
            s.execute(delete(Checkpoint).where(Checkpoint.trial_id.in_(ids)))

    def _running_studies(
        self,
        executors: list[str] | None,
        capabilities: list[str] | None = None,
        *,
        fresh: bool = False,
    ) -> tuple[list[int], bool]:
        """The running studies for these executors that a worker with these capabilities can
        run (each requirement among them), and whether the list came from the cache (see
        RUNNING_TTL_S)."""
        key = None if executors is None else tuple(sorted(set(executors)))
        now = time.monotonic()
        rows: list[tuple[int, frozenset[str]]] | None = None
        with self._running_lock:
            hit = self._running.get(key)
            if not fresh and hit is not None and now - hit[0] < RUNNING_TTL_S:
                rows = hit[1]
        cached = rows is not None
        if rows is None:
            with self.db.transaction(write=False) as s:
                rows = q.running_studies(s, executors)
            with self._running_lock:
                if len(self._running) >= _MAX_RUNNING_KEYS:
                    self._running.clear()
                self._running[key] = (now, rows)
        has = frozenset(capabilities or ())
        return [study_id for study_id, needs in rows if needs <= has], cached

    def _forget_running(self) -> None:
        with self._running_lock:
            self._running.clear()

    def _touch_worker(self, s: Session, worker_id: str, trial_id: int | None) -> None:
        self._touch_workers(s, [(worker_id, trial_id)])

    def _touch_workers(self, s: Session, seen: list[tuple[str, int | None]]) -> None:
        """Record that each worker was seen, holding its trial: one upsert for all, leaving out
        a worker for which this process wrote the same trial less than `WORKER_TOUCH` ago (a
        hundred workers heartbeating every second would otherwise add a write per request for a
        time that is shown to the second). A skipped touch of a transaction that then rolled
        back leaves the row that much older, no more."""
        now = self.clock()
        rows: dict[str, int | None] = {}  # one row per worker: an upsert may not hit one twice
        with self._touched_lock:
            for worker_id, trial_id in seen:
                last = self._touched.get(worker_id)
                if last is not None and last[0] == trial_id and now - last[1] < WORKER_TOUCH:
                    continue
                self._touched[worker_id] = (trial_id, now)
                rows[worker_id] = trial_id
            while len(self._touched) > _MAX_TOUCHED:
                self._touched.pop(next(iter(self._touched)))
        if rows:
            q.touch_workers(s, backend=self.db.backend, now=now, seen=rows)

    def _study_out(
        self,
        s: Session,
        study: Study,
        counts: dict[int, dict[str, int]] | None = None,
        *,
        best: dict[int, Trial] | None = None,
    ) -> wire.Study:
        """`counts` and `best` (for a page of studies, each from one grouped query) save two
        queries per study. (The lease path leaves both out: convert.study_out directly.)"""
        if counts is None:
            counts = q.counts(s, [study.id])
        top = q.best_trial(s, study) if best is None else best.get(study.id)
        return convert.study_out(
            study,
            counts=counts.get(study.id, {}),
            best=None if top is None else self._trial_out(s, top),
        )

    def _trial_out(
        self,
        s: Session,
        t: Trial,
        *,
        measurements: bool = False,
        artifact: str | bool | None = True,
        checkpoint: Any = None,
    ) -> wire.Trial:
        """`artifact`: the policy's SHA-256 when the caller read it, None when there is none,
        True to look it up here; `checkpoint`: its row from queries.checkpoints, False when it
        has none, None to look it up here."""
        if artifact is True:
            artifact = q.artifact_digests(s, [t.id]).get(t.id)
        if checkpoint is None:
            checkpoint = q.checkpoints(s, [t.id]).get(t.id, False)
        # One point more than is shown tells whether there are more.
        curve = q.curve(s, t.id, limit=wire.CURVE_INLINE + 1) if measurements else []
        out = convert.trial_out(
            t,
            artifact=artifact or None,
            lease_seconds=self._lease_s,
            curve=curve[: wire.CURVE_INLINE],
            checkpoint=convert.checkpoint_out(checkpoint) if checkpoint is not False else None,
        )
        out.measurements_more = len(curve) > wire.CURVE_INLINE
        return out

    # --- dashboard reads (appended: incremental views for pages that poll) -------------------

    def trials_changed_since(
        self, study_id: int, *, since: datetime, offset: int = 0, limit: int = 100
    ) -> wire.TrialPage:
        """The trials that may have changed at or after `since`: every open (queued or active)
        one, and those created, started or finished since. Every state change either leaves a
        trial open or stamps one of those times, so a poller that keeps the previous answer and
        passes the latest time it saw (less a margin for transactions still in flight) misses
        nothing while reading a few rows instead of the whole study."""
        with self.db.transaction(write=False) as s:
            q.study(s, study_id)
            changed = (
                Trial.state.in_(wire.OPEN_STATES)
                | (Trial.created_at >= since)
                | (Trial.started_at >= since)
                | (Trial.completed_at >= since)
            )
            where = [Trial.study_id == study_id, changed]
            return self._trial_page(s, where, offset=offset, limit=limit)

    def study_measurements(
        self, study_id: int, *, after_id: int = 0, limit: int = 1000
    ) -> wire.MeasurementPage:
        """The study's learning-curve points with an id above `after_id`, in id order (a range
        of the primary key, so a poll reads only what is new)."""
        with self.db.transaction(write=False) as s:
            q.study(s, study_id)
            rows = s.execute(
                select(Measurement)
                .join(Trial, Trial.id == Measurement.trial_id)
                .where(Trial.study_id == study_id, Measurement.id > after_id)
                .order_by(Measurement.id)
                .limit(limit)
            ).scalars()
            points = [
                wire.StudyMeasurement(
                    id=m.id,
                    trial_id=m.trial_id,
                    step=m.step,
                    metrics=m.metrics,
                    created_at=m.created_at,
                )
                for m in rows
            ]
            return wire.MeasurementPage(
                measurements=points,
                last_id=points[-1].id if points else after_id,
                more=len(points) == limit,
            )

    def throughput(self, *, window_seconds: float) -> wire.Throughput:
        """Trials finished per hour, per study, over the last `window_seconds`."""
        now = self.clock()
        start = now - timedelta(seconds=window_seconds)
        finished = (
            TrialState.COMPLETED.value,
            TrialState.INFEASIBLE.value,
            TrialState.FAILED.value,
        )
        with self.db.transaction(write=False) as s:
            first = dict(
                s.execute(
                    select(Trial.study_id, func.min(Trial.started_at)).group_by(Trial.study_id)
                ).all()
            )
            recent = dict(
                s.execute(
                    select(Trial.study_id, func.count(Trial.id))
                    .where(Trial.state.in_(finished), Trial.completed_at >= start)
                    .group_by(Trial.study_id)
                ).all()
            )
            ids = list(s.scalars(select(Study.id).order_by(Study.id)))
        out = []
        for sid in ids:
            began, n = first.get(sid), recent.get(sid, 0)
            # A study younger than the window: its rate over its own life, at least a minute.
            span = (
                window_seconds
                if began is None
                else min(window_seconds, (now - began).total_seconds())
            )
            out.append(
                wire.StudyThroughput(
                    study_id=sid,
                    finished_in_window=n,
                    per_hour=n * 3600 / max(span, 60.0),
                    first_started_at=began,
                )
            )
        return wire.Throughput(window_seconds=window_seconds, studies=out)

    def workers_summary(self, *, seen_seconds: float) -> wire.WorkerList:
        """Workers seen within `seen_seconds`: what each runs, its completions, its last error."""
        now = self.clock()
        errors = (TrialState.INFEASIBLE.value, TrialState.FAILED.value)
        with self.db.transaction(write=False) as s:
            workers = list(
                s.scalars(
                    select(Worker)
                    .where(Worker.last_seen >= now - timedelta(seconds=seen_seconds))
                    .order_by(Worker.id)
                )
            )
            ids = [w.id for w in workers]
            done = Trial.state == TrialState.COMPLETED.value
            hour = now - timedelta(hours=1)
            per_worker = (
                select(Trial.worker_id, func.count(Trial.id))
                .where(done, Trial.worker_id.in_(ids))
                .group_by(Trial.worker_id)
            )
            total = dict(s.execute(per_worker).all())
            last_hour = dict(s.execute(per_worker.where(Trial.completed_at >= hour)).all())
            counts = {wid: (total.get(wid, 0), last_hour.get(wid, 0)) for wid in ids}
            latest = (
                select(Trial.worker_id, func.max(Trial.id).label("tid"))
                .where(Trial.state.in_(errors), Trial.worker_id.in_(ids))
                .group_by(Trial.worker_id)
                .subquery()
            )
            failed = {
                t.worker_id: t
                for t in s.scalars(select(Trial).join(latest, Trial.id == latest.c.tid))
            }
            running = dict(
                s.execute(
                    select(Trial.id, Trial.study_id).where(
                        Trial.id.in_([w.trial_id for w in workers if w.trial_id is not None])
                    )
                ).all()
            )
            return wire.WorkerList(
                seen_seconds=seen_seconds,
                workers=[
                    convert.worker_out(w, counts.get(w.id, (0, 0)), failed.get(w.id), running)
                    for w in workers
                ],
            )


def _check_designer(spec: wire.StudySpec) -> None:
    """InvalidArgumentError when the study's designer cannot take its search space."""
    from .designers.registry import check_space  # scipy's import, paid at the server's start

    try:
        check_space(spec.algorithm, convert.search_space(spec.parameters))
    except SpaceError as exc:
        raise InvalidArgumentError(str(exc)) from exc
