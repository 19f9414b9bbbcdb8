"""The SQL schema as SQLAlchemy 2 typed models. The database gets it only from migrations/."""

from __future__ import annotations

import enum
from datetime import datetime, timezone
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


class UTCDateTime(TypeDecorator[datetime]):
    """Timestamps stored as naive UTC and read back as aware UTC, the same on every backend
    (SQLite keeps no time zone)."""

    impl = DateTime
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime given to a UTC column")
        return value.astimezone(timezone.utc).replace(tzinfo=None)

    def process_result_value(self, value: datetime | None, dialect: Any) -> datetime | None:
        return None if value is None else value.replace(tzinfo=timezone.utc)


# The states' names and meanings are defined once, in the wire format (autorl.client.models:
# TRIAL_STATES, FINISHED_STATES, OUTCOME_STATES, OPEN_STATES); these enums name the same strings
# for the SQL side, and tests/test_states.py checks that the two agree.
class StudyState(enum.StrEnum):
    RUNNING = "running"
    STOPPED = "stopped"
    COMPLETED = "completed"


class TrialState(enum.StrEnum):
    QUEUED = "queued"
    ACTIVE = "active"
    COMPLETED = "completed"
    INFEASIBLE = "infeasible"
    FAILED = "failed"
    STOPPED = "stopped"


class Base(DeclarativeBase):
    type_annotation_map = {datetime: UTCDateTime, dict[str, Any]: JSON, list[Any]: JSON}


# Ids the service hands out (studies, trials, measurements' `last_id`) are never reused: on
# SQLite a deleted row's id would otherwise go to the next insert, and a cache keyed on it, a
# client's or another server's, would take the new row for the old (migration 0006).
_NEVER_REUSED = {"sqlite_autoincrement": True}


class Study(Base):
    __tablename__ = "studies"
    __table_args__ = _NEVER_REUSED

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    state: Mapped[str] = mapped_column(String(16), default=StudyState.RUNNING.value)
    goal: Mapped[str] = mapped_column(String(16))
    metric: Mapped[str] = mapped_column(String(200))
    algorithm: Mapped[str] = mapped_column(String(32))
    parameters: Mapped[list[Any]]
    max_trials: Mapped[int]
    parallel_trials: Mapped[int]
    seed: Mapped[int] = mapped_column(Integer, default=0)
    config: Mapped[dict[str, Any]]
    # Which kind of worker runs this study's trials through POST /work; None: only /suggest.
    executor: Mapped[str | None] = mapped_column(String(100), index=True)
    # The wire EarlyStopping as a dict; None: no early stopping (and studies from before it).
    early_stopping: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    # The wire Population as a dict; None: no population rule (and studies from before it).
    population: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    # What a worker must advertise to lease its trials through POST /work (opaque strings);
    # None: nothing (and studies from before it).
    requires: Mapped[list[Any] | None] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow, onupdate=utcnow)

    trials: Mapped[list[Trial]] = relationship(back_populates="study", cascade="all, delete-orphan")


class Trial(Base):
    __tablename__ = "trials"
    __table_args__ = (
        UniqueConstraint("study_id", "number", name="uq_trials_study_number"),
        Index("ix_trials_study_state", "study_id", "state"),
        # No index may hold lease_expires_at: a heartbeat changes only that column, and on
        # PostgreSQL it then updates the row in place (HOT) instead of adding an entry to every
        # index of the table (migration 0005).
        # A snapshot's "finished since its last one" (queries.read_finished).
        Index("ix_trials_study_completed", "study_id", "completed_at"),
        _NEVER_REUSED,
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"))
    number: Mapped[int]
    state: Mapped[str] = mapped_column(String(16), default=TrialState.QUEUED.value)
    parameters: Mapped[dict[str, Any]]
    is_seed: Mapped[bool] = mapped_column(Boolean, default=False)
    worker_id: Mapped[str | None] = mapped_column(String(200))
    # Leases handed out (releases included); the compare-and-set transitions check it.
    attempt: Mapped[int] = mapped_column(Integer, default=0)
    # Leases that expired: what fails a trial (a release on SIGTERM is no failed attempt).
    expirations: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    lease_expires_at: Mapped[datetime | None]
    metrics: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    # The objective metric, copied out of `metrics` so that "best trial" is an indexed query.
    value: Mapped[float | None] = mapped_column(Float)
    reason: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None]
    completed_at: Mapped[datetime | None] = mapped_column(index=True)
    # What the trial trains, as its worker digests it (server/reuse.py): a training already in
    # the database is reused (`reused_from`: the trial it was copied from), one being trained
    # right now is waited for (`waiting_for`, while queued). Plain ids, no foreign keys: the twin
    # may be in another study, whose deletion must not reach this one (migration 0008).
    fingerprint: Mapped[str | None] = mapped_column(String(64), index=True)
    reused_from: Mapped[int | None]
    waiting_for: Mapped[int | None]

    study: Mapped[Study] = relationship(back_populates="trials")
    measurements: Mapped[list[Measurement]] = relationship(
        back_populates="trial", cascade="all, delete-orphan", order_by="Measurement.step"
    )


class Measurement(Base):
    __tablename__ = "measurements"
    __table_args__ = (
        UniqueConstraint("trial_id", "step", name="uq_measurements_trial_step"),
        _NEVER_REUSED,
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    trial_id: Mapped[int] = mapped_column(ForeignKey("trials.id", ondelete="CASCADE"))
    step: Mapped[int]
    metrics: Mapped[dict[str, Any]]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    trial: Mapped[Trial] = relationship(back_populates="measurements")


class Artifact(Base):
    """A trained policy, kept in the database so workers need no shared file system."""

    __tablename__ = "artifacts"

    trial_id: Mapped[int] = mapped_column(
        ForeignKey("trials.id", ondelete="CASCADE"), primary_key=True
    )
    content: Mapped[bytes] = mapped_column(LargeBinary)
    size: Mapped[int]
    sha256: Mapped[str] = mapped_column(String(64))
    worker_id: Mapped[str] = mapped_column(String(200))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Checkpoint(Base):
    """A running trial's latest checkpoint (worker/checkpoints.py): the whole training state at
    `step`, which a re-leased trial resumes from. One per trial, replaced by each upload (older
    ones are of no use), and not the trial's result: deleted when the trial completes; its
    policy is the artifact (migration 0010)."""

    __tablename__ = "checkpoints"

    trial_id: Mapped[int] = mapped_column(
        ForeignKey("trials.id", ondelete="CASCADE"), primary_key=True
    )
    step: Mapped[int]
    attempt: Mapped[int]  # the lease it was uploaded under
    worker_id: Mapped[str] = mapped_column(String(200))
    content: Mapped[bytes] = mapped_column(LargeBinary)
    size: Mapped[int]
    sha256: Mapped[str] = mapped_column(String(64))
    # The policy network's tensor layout (names, dtypes, shapes), digested: a checkpoint of
    # another layout cannot replace this one (it could not be loaded where this one can).
    layout: Mapped[str] = mapped_column(String(64))
    # A population study's exploit copied it from this member (migration 0011); None: its own.
    source_trial_id: Mapped[int | None]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class PopulationEvent(Base):
    """One decision of a population study for one member's report (migration 0011): its
    lineage. At most one per member and step (a unique constraint: two servers on one database
    never decide twice for the same report); an exploit also copied the donor's checkpoint
    into the member's and set its parameters, in the same transaction."""

    __tablename__ = "population_events"
    __table_args__ = (
        UniqueConstraint("trial_id", "step", name="uq_population_events_trial_step"),
        Index("ix_population_events_study", "study_id", "id"),
        _NEVER_REUSED,
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"))
    trial_id: Mapped[int] = mapped_column(ForeignKey("trials.id", ondelete="CASCADE"))
    step: Mapped[int]
    bucket: Mapped[int]  # step // interval: which of the member's decisions this is
    action: Mapped[str] = mapped_column(String(16))
    generation: Mapped[int]  # exploits in the member's line up to and with this one
    parameters_before: Mapped[dict[str, Any]]
    parameters: Mapped[dict[str, Any]]
    reason: Mapped[str] = mapped_column(Text)
    fitness: Mapped[float | None] = mapped_column(Float)
    # Exploit: the donor and its checkpoint's step. Plain ids: the donor is of the same study.
    source_trial_id: Mapped[int | None]
    source_step: Mapped[int | None]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Worker(Base):
    __tablename__ = "workers"

    id: Mapped[str] = mapped_column(String(200), primary_key=True)
    first_seen: Mapped[datetime] = mapped_column(default=utcnow)
    last_seen: Mapped[datetime] = mapped_column(default=utcnow, index=True)
    trial_id: Mapped[int | None]
    # What it last advertised on POST /work (WorkRequest.capabilities); None: nothing yet.
    capabilities: Mapped[list[Any] | None] = mapped_column(JSON)
