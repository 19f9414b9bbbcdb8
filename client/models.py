"""The wire format of the REST API, shared by the server (which validates requests with these
models) and the SDK (which parses responses into them). Field names are part of the contract."""

from __future__ import annotations

import math
from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

TrialStateName = Literal["queued", "active", "completed", "infeasible", "failed", "stopped"]
StudyStateName = Literal["running", "stopped", "completed"]
ParamValue = bool | int | float | str
Name = Field(min_length=1, max_length=200)
WorkerId = Field(min_length=1, max_length=200, pattern=r"^[\w.@:/+-]+$")


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _finite_metrics(metrics: dict[str, float]) -> dict[str, float]:
    bad = {k: v for k, v in metrics.items() if not math.isfinite(v)}
    if bad:
        raise ValueError(
            f"metrics must be finite numbers, got {bad}; "
            "report a diverged run with infeasible_reason instead"
        )
    return metrics


# --- requests ---------------------------------------------------------------------------------


class ParameterSpec(_Request):
    name: str = Field(min_length=1, max_length=100)
    type: Literal["float", "int", "categorical"]
    min: float | None = None
    max: float | None = None
    scale: Literal["linear", "log"] = "linear"
    values: list[ParamValue] | None = None

    @model_validator(mode="after")
    def _consistent(self) -> ParameterSpec:
        if self.type == "categorical":
            if self.min is not None or self.max is not None:
                raise ValueError(f"categorical parameter {self.name!r} takes values, not min/max")
            if not self.values:
                raise ValueError(f"categorical parameter {self.name!r} needs a non-empty 'values'")
            if len({repr(v) for v in self.values}) != len(self.values):
                raise ValueError(f"categorical parameter {self.name!r} has repeated values")
            return self
        if self.values is not None:
            raise ValueError(f"{self.type} parameter {self.name!r} takes min/max, not values")
        if self.min is None or self.max is None:
            raise ValueError(f"{self.type} parameter {self.name!r} needs both min and max")
        if not (math.isfinite(self.min) and math.isfinite(self.max)):
            raise ValueError(f"parameter {self.name!r} has a non-finite bound")
        if self.min >= self.max:
            raise ValueError(
                f"parameter {self.name!r} has min {self.min} >= max {self.max}; min must be less"
            )
        if self.scale == "log" and self.min <= 0:
            raise ValueError(f"log-scale parameter {self.name!r} needs min > 0, got {self.min}")
        if self.type == "int" and (self.min != int(self.min) or self.max != int(self.max)):
            raise ValueError(f"int parameter {self.name!r} needs integer bounds")
        return self


class StudySpec(_Request):
    name: str = Name
    goal: Literal["maximize", "minimize"] = "maximize"
    metric: str = Field(default="fitness", min_length=1, max_length=200)
    algorithm: Literal["gp_bandit", "random"] = "gp_bandit"
    parameters: list[ParameterSpec] = Field(default_factory=list, max_length=100)
    max_trials: int = Field(default=100, ge=1, le=1_000_000)
    parallel_trials: int = Field(default=10, ge=1, le=100_000)
    seed: int = Field(default=0, ge=0, le=2**31 - 1)
    config: dict[str, Any] = Field(default_factory=dict)
    executor: str | None = Field(default=None, min_length=1, max_length=100)

    @field_validator("parameters")
    @classmethod
    def _unique_names(cls, params: list[ParameterSpec]) -> list[ParameterSpec]:
        names = [p.name for p in params]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"duplicate parameter names: {dupes}")
        return params


class TrialCreate(_Request):
    parameters: dict[str, ParamValue]


class SuggestRequest(_Request):
    worker_id: str = WorkerId
    count: int = Field(default=1, ge=1, le=1000)


class WorkRequest(_Request):
    worker_id: str = WorkerId
    # Only studies whose `executor` is one of these; None: any running study.
    executors: list[str] | None = None


class WorkerRequest(_Request):
    worker_id: str = WorkerId


class MeasurementRequest(_Request):
    worker_id: str = WorkerId
    step: int = Field(ge=0)
    metrics: dict[str, float]

    @field_validator("metrics")
    @classmethod
    def _finite(cls, metrics: dict[str, float]) -> dict[str, float]:
        return _finite_metrics(metrics)


class CompleteRequest(_Request):
    worker_id: str = WorkerId
    metrics: dict[str, float] | None = None
    infeasible_reason: str | None = Field(default=None, min_length=1, max_length=10_000)

    @model_validator(mode="after")
    def _one_outcome(self) -> CompleteRequest:
        if (self.metrics is None) == (self.infeasible_reason is None):
            raise ValueError("give exactly one of 'metrics' and 'infeasible_reason'")
        if self.metrics is not None:
            _finite_metrics(self.metrics)
        return self


# --- responses --------------------------------------------------------------------------------


class Measurement(BaseModel):
    step: int
    metrics: dict[str, float]
    created_at: datetime | None = None


class Trial(BaseModel):
    id: int
    study_id: int
    number: int
    state: TrialStateName
    parameters: dict[str, Any]
    is_seed: bool = False
    worker_id: str | None = None
    attempt: int = 0
    lease_expires_at: datetime | None = None
    metrics: dict[str, float] | None = None
    value: float | None = None
    infeasible_reason: str | None = None
    failure_reason: str | None = None
    has_artifact: bool = False
    created_at: datetime | None = None
    started_at: datetime | None = None
    completed_at: datetime | None = None
    measurements: list[Measurement] = Field(default_factory=list)


class Study(BaseModel):
    id: int
    name: str
    state: StudyStateName
    goal: Literal["maximize", "minimize"]
    metric: str
    algorithm: str
    parameters: list[ParameterSpec]
    max_trials: int
    parallel_trials: int
    seed: int
    config: dict[str, Any]
    executor: str | None = None
    counts: dict[str, int] = Field(default_factory=dict)
    best_trial: Trial | None = None
    created_at: datetime | None = None


class StudyPage(BaseModel):
    studies: list[Study]
    total: int
    offset: int
    limit: int


class TrialPage(BaseModel):
    trials: list[Trial]
    total: int
    offset: int
    limit: int


class SuggestResponse(BaseModel):
    trials: list[Trial]


class Work(BaseModel):
    trial: Trial
    study: Study


class Lease(BaseModel):
    should_stop: bool
    lease_expires_at: datetime | None = None


class ArtifactInfo(BaseModel):
    trial_id: int
    size: int
    sha256: str


class StudyStatus(BaseModel):
    id: int
    name: str
    state: StudyStateName
    counts: dict[str, int]
    best_value: float | None
    max_trials: int


class WorkerStatus(BaseModel):
    id: str
    last_seen: datetime
    trial_id: int | None


class Status(BaseModel):
    version: str
    database: str
    uptime_seconds: float
    studies: list[StudyStatus]
    workers: list[WorkerStatus]
    completed_last_hour: int
    completed_per_hour: float
    suggestion_latency_ms: dict[str, float | None]
    suggestions: int
    gp_fits: int
    gp_fit_failures: int


# --- dashboard reads: cheap, incremental views for pages that poll ----------------------------


class StudyMeasurement(Measurement):
    id: int
    trial_id: int


class MeasurementPage(BaseModel):
    """Learning-curve points of a study in id order. `last_id` is the largest id returned (or the
    request's `after_id` when none), the next call's `after_id`; `more` says a page was full."""

    measurements: list[StudyMeasurement]
    last_id: int
    more: bool


class StudyThroughput(BaseModel):
    study_id: int
    finished_in_window: int  # trials completed, infeasible or failed within the window
    per_hour: float  # that count over the window, or over the time since the first start if less
    first_started_at: datetime | None = None


class Throughput(BaseModel):
    window_seconds: float
    studies: list[StudyThroughput]


class WorkerError(BaseModel):
    trial_id: int
    study_id: int
    state: TrialStateName
    reason: str | None = None
    at: datetime | None = None


class WorkerSummary(BaseModel):
    id: str
    first_seen: datetime
    last_seen: datetime
    trial_id: int | None = None  # the trial it runs now
    study_id: int | None = None
    completed_last_hour: int = 0
    completed_total: int = 0
    last_error: WorkerError | None = None  # its latest infeasible or failed trial


class WorkerList(BaseModel):
    workers: list[WorkerSummary]
    seen_seconds: float
