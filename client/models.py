"""The wire format of the REST API, shared by the server (which validates requests with these
models) and the SDK (which parses responses into them). Field names are part of the contract."""

from __future__ import annotations

import math
import re
from datetime import datetime
from typing import Annotated, Any, Literal, get_args

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    field_validator,
    model_validator,
)

TrialStateName = Literal["queued", "active", "completed", "infeasible", "failed", "stopped"]
StudyStateName = Literal["running", "stopped", "completed"]
# The one definition of what each trial state means; the server's enum, the store, the CLI and
# the experiment runner all read these. (`server/models.py` checks its enum against them.)
TRIAL_STATES: tuple[str, ...] = get_args(TrialStateName)
OPEN_STATES = frozenset({"queued", "active"})  # waiting for, or held by, a worker
# Finished for good: a result (completed, infeasible), a worker's failure, or its study stopped
# it. A study is done when all its `max_trials` trials are finished.
FINISHED_STATES = frozenset({"completed", "infeasible", "failed", "stopped"})
OUTCOME_STATES = frozenset({"completed", "infeasible"})  # finished with a result designers see
STUDY_STATES: tuple[str, ...] = get_args(StudyStateName)

# The widest integer the server stores or looks up: PostgreSQL's INTEGER (int4). SQLite would take
# more, but both backends must answer alike.
INT32_MAX = 2**31 - 1
# A study's requirements and a worker's capabilities (opaque strings; see StudySpec.requires).
MAX_REQUIREMENTS = 50
MAX_CAPABILITIES = 1000
# Integers a float (a search-space bound, the GP's encoding) holds exactly.
SAFE_INT = 2**53

# A name has a visible character and no control character (NUL breaks PostgreSQL, the others
# break logs and tables). The pattern is published in the schema; the validator gives the message.
_CONTROL = r"\x00-\x1f\x7f-\x9f"
NAME_PATTERN = rf"^[^{_CONTROL}]*[^\s{_CONTROL}][^{_CONTROL}]*$"
NO_NUL_PATTERN = r"^[^\x00]*$"


def _check_name(value: str) -> str:
    if not re.fullmatch(NAME_PATTERN, value):
        raise ValueError(
            f"{value!r} is not a usable name: it needs a visible character and may hold no "
            "control characters (such as NUL, tab or newline)"
        )
    return value


def _check_no_nul(value: str) -> str:
    if "\x00" in value:
        raise ValueError("text may not contain NUL characters")
    return value


_NameRule = AfterValidator(_check_name)
Name = Annotated[
    str, Field(min_length=1, max_length=200, json_schema_extra={"pattern": NAME_PATTERN}), _NameRule
]
ShortName = Annotated[
    str, Field(min_length=1, max_length=100, json_schema_extra={"pattern": NAME_PATTERN}), _NameRule
]
# A dict key: pydantic would publish a key pattern as patternProperties, which admits other keys.
MetricName = Annotated[str, Field(min_length=1, max_length=200), _NameRule]
# Metrics of one curve point or completion: every answer that carries them stays small (a point
# is at most ~25 KiB, so a page of them is bounded too).
MAX_METRICS = 100
MetricsField = Field(
    max_length=MAX_METRICS,
    json_schema_extra={
        "propertyNames": {"minLength": 1, "maxLength": 200, "pattern": NAME_PATTERN},
        "additionalProperties": {"type": "number"},
    },
)
WORKER_ID_PATTERN = r"^[\w.@:/+-]+$"
WorkerId = Annotated[str, Field(min_length=1, max_length=200, pattern=WORKER_ID_PATTERN)]
# A training's digest (server/reuse.py): lower-case hex, as long as the column holds.
Fingerprint = Annotated[str, Field(min_length=16, max_length=64, pattern=r"^[0-9a-f]+$")]
# Which lease of a trial a worker's call belongs to (wire.Trial.attempt, as it was leased): a
# call of an attempt whose lease has since passed to another is refused, so a trial's metrics,
# curve and policy all come from the attempt that completed it. None: a worker from before
# attempts were sent, matched by its worker id alone.
Attempt = Annotated[int | None, Field(ge=1, le=2**31 - 1)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
SafeInt = Annotated[int, Field(ge=-SAFE_INT, le=SAFE_INT)]
ParamValue = bool | SafeInt | FiniteFloat | str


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
    name: ShortName
    type: Literal["float", "int", "categorical"]
    min: FiniteFloat | None = None
    max: FiniteFloat | None = None
    scale: Literal["linear", "log"] = "linear"
    values: list[ParamValue] | None = Field(default=None, max_length=1000)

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
        if not math.isfinite(self.max - self.min):
            raise ValueError(f"parameter {self.name!r} spans more than a float can hold")
        if self.min >= self.max:
            raise ValueError(
                f"parameter {self.name!r} has min {self.min} >= max {self.max}; min must be less"
            )
        if self.scale == "log" and self.min <= 0:
            raise ValueError(f"log-scale parameter {self.name!r} needs min > 0, got {self.min}")
        if self.type == "int" and (self.min != int(self.min) or self.max != int(self.max)):
            raise ValueError(f"int parameter {self.name!r} needs integer bounds")
        if self.type == "int" and max(abs(self.min), abs(self.max)) > SAFE_INT:
            raise ValueError(f"int parameter {self.name!r} needs bounds within ±2**53")
        return self


class EarlyStopping(_Request):
    """Stop unpromising trials from the learning curves their workers post (server-side;
    server/designers/stopping.py has the rules). A stopped trial's worker evaluates the policy it
    has and completes the trial with `stopped_early` 1.0 and the `train_steps` it reached."""

    # median: Vizier's rule (running averages of completed trials); median_best: against every
    # trial's best so far (stops more; autorl's `median` before 0.2); asha: the stopping variant.
    rule: Literal["none", "median", "median_best", "asha"] = "none"
    # The curve metric judged; None: the study's metric. The study's goal says which way is better.
    metric: MetricName | None = None
    grace_steps: int = Field(default=0, ge=0, le=INT32_MAX)  # nothing is stopped before it
    min_trials: int = Field(default=3, ge=1, le=1_000_000)  # others at the step, to decide at all
    min_step: int | None = Field(default=None, ge=1, le=INT32_MAX)  # asha: the first rung
    eta: int = Field(default=3, ge=2, le=1000)  # asha: rungs min_step * eta**k, top 1/eta go on

    @model_validator(mode="after")
    def _asha_rungs(self) -> EarlyStopping:
        if self.rule == "asha" and self.min_step is None:
            raise ValueError(
                "early_stopping rule 'asha' needs min_step, the step of its first rung "
                "(e.g. train_steps / eta**2)"
            )
        return self


class Population(_Request):
    """Population-based training of a study's trials (its members, trained at the same time;
    server/designers/population.py has the rules). Every `interval` steps a member's
    learning-curve point is answered with a decision: continue, or exploit (the checkpoint of a
    member of the top `quantile` is copied into this one) and explore (new parameters: pbt
    perturbs the donor's, pb2 picks them with a GP bandit). The members must take checkpoints
    (config `checkpoint_every`)."""

    rule: Literal["none", "pbt", "pb2"] = "none"
    interval: int | None = Field(default=None, ge=1, le=INT32_MAX)  # steps between decisions
    # The curve metric members are ranked by; None: the study's metric (its goal says which way).
    metric: MetricName | None = None
    quantile: float = Field(default=0.25, gt=0.0, le=0.5)  # the bottom (and top) share
    window: int = Field(default=1, ge=1, le=100)  # recent fitness: the mean of the last points
    # pbt's explore: each parameter resampled with this probability, else multiplied by one of
    # `perturb` (and kept within its range).
    perturb: list[Annotated[float, Field(gt=0.0, allow_inf_nan=False)]] = Field(
        default_factory=lambda: [0.8, 1.2], min_length=2, max_length=2
    )
    resample_probability: float = Field(default=0.25, ge=0.0, le=1.0)
    beta: float = Field(default=2.0, gt=0.0, le=100.0)  # pb2: mean + sqrt(beta) * std

    @model_validator(mode="after")
    def _interval(self) -> Population:
        if self.rule != "none" and self.interval is None:
            raise ValueError(
                f"population rule {self.rule!r} needs interval, the steps between a member's "
                "decisions (e.g. a tenth of train_steps)"
            )
        return self


class TrialCreate(_Request):
    parameters: dict[str, ParamValue] = Field(max_length=100)


MAX_CONFIG_BYTES = 64 * 1024


class StudySpec(_Request):
    name: Name
    goal: Literal["maximize", "minimize"] = "maximize"
    metric: Name = "fitness"
    algorithm: Literal["gp_bandit", "random"] = "gp_bandit"
    parameters: list[ParameterSpec] = Field(default_factory=list, max_length=100)
    max_trials: int = Field(default=100, ge=1, le=1_000_000)
    parallel_trials: int = Field(default=10, ge=1, le=100_000)
    seed: int = Field(default=0, ge=0, le=2**31 - 1)
    config: dict[str, Any] = Field(default_factory=dict)
    executor: ShortName | None = None
    early_stopping: EarlyStopping = Field(default_factory=EarlyStopping)
    population: Population = Field(default_factory=Population)
    # Trials with given parameters, created with the study in one transaction (numbers 0, 1,
    # ...), so that no worker can lease a suggestion of the study before they exist: a study of
    # given configurations only (a re-training, a confirmation) never runs a designer's pick.
    trials: list[TrialCreate] = Field(default_factory=list, max_length=1000)
    # What a worker must advertise (WorkRequest.capabilities) to be handed this study's trials
    # through POST /work: opaque to the server, which only checks that each is among them
    # (autorl's RL studies say `package:NAME` for each package the env needs, `gpu`).
    requires: list[ShortName] = Field(default_factory=list, max_length=MAX_REQUIREMENTS)

    @field_validator("config")
    @classmethod
    def _small_config(cls, config: dict[str, Any]) -> dict[str, Any]:
        import json

        # Every study listing and every lease's answer carries it.
        size = len(json.dumps(config))
        if size > MAX_CONFIG_BYTES:
            raise ValueError(f"config is {size} bytes of JSON; at most {MAX_CONFIG_BYTES}")
        return config

    @field_validator("parameters")
    @classmethod
    def _unique_names(cls, params: list[ParameterSpec]) -> list[ParameterSpec]:
        names = [p.name for p in params]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"duplicate parameter names: {dupes}")
        return params

    @field_validator("requires")
    @classmethod
    def _unique_requirements(cls, requires: list[str]) -> list[str]:
        dupes = sorted({r for r in requires if requires.count(r) > 1})
        if dupes:
            raise ValueError(f"repeated requirements: {dupes}")
        return requires

    @model_validator(mode="after")
    def _trials_fit(self) -> StudySpec:
        if len(self.trials) > self.max_trials:
            raise ValueError(f"{len(self.trials)} trials given but max_trials is {self.max_trials}")
        return self


class SuggestRequest(_Request):
    worker_id: WorkerId
    count: int = Field(default=1, ge=1, le=1000)


class WorkerRequest(_Request):
    worker_id: WorkerId
    attempt: Attempt = None


class MeasurementRequest(_Request):
    worker_id: WorkerId
    attempt: Attempt = None
    step: int = Field(ge=0, le=INT32_MAX)
    metrics: dict[MetricName, float] = MetricsField
    # A population study's member whose training diverged at `step` (metrics then empty): no
    # point is kept, and the answer's decision replaces it by exploit when it can.
    diverged: bool = False

    @field_validator("metrics")
    @classmethod
    def _finite(cls, metrics: dict[str, float]) -> dict[str, float]:
        return _finite_metrics(metrics)


class Outcome(_Request):
    """How a trial ended: its metrics (the study's objective among them) or why it could not."""

    metrics: Annotated[dict[MetricName, float], MetricsField] | None = None
    infeasible_reason: (
        Annotated[
            str,
            Field(min_length=1, max_length=10_000, json_schema_extra={"pattern": NO_NUL_PATTERN}),
            AfterValidator(_check_no_nul),
        ]
        | None
    ) = None

    # The training these metrics are a full result of (the worker's digest, server/reuse.py):
    # a later identical training reuses them. Left out for a result that is not one (a trial
    # stopped early) and for any infeasible outcome.
    fingerprint: Fingerprint | None = None

    @model_validator(mode="after")
    def _one_outcome(self) -> Outcome:
        if (self.metrics is None) == (self.infeasible_reason is None):
            raise ValueError("give exactly one of 'metrics' and 'infeasible_reason'")
        if self.metrics is not None:
            _finite_metrics(self.metrics)
        return self


class CompleteRequest(Outcome):
    worker_id: WorkerId
    attempt: Attempt = None


class ClaimRequest(_Request):
    """Before it trains a trial it holds, a worker names the training (server/reuse.py)."""

    worker_id: WorkerId
    attempt: Attempt = None
    fingerprint: Fingerprint


class FinishedTrial(Outcome):
    """The trial a worker finished, completed in the same round trip as its next lease."""

    trial_id: int = Field(ge=1, le=INT32_MAX)
    attempt: Attempt = None


class WorkRequest(_Request):
    worker_id: WorkerId
    # Only studies whose `executor` is one of these; None: any running study.
    executors: list[ShortName] | None = Field(default=None, max_length=100)
    # What this worker can run: only studies whose every `requires` entry is among these are
    # handed to it (None: none that requires anything).
    capabilities: list[ShortName] | None = Field(default=None, max_length=MAX_CAPABILITIES)
    # Complete this trial first, then lease the next: one round trip per trial. Refused as a
    # whole (nothing leased) when the completion is (a 409: the trial went to another worker).
    finished: FinishedTrial | None = None


# --- responses --------------------------------------------------------------------------------


class ErrorBody(BaseModel):
    """Every error answer: a message for people and a stable code for programs."""

    detail: str
    code: str


class FieldError(BaseModel):
    loc: list[str | int]
    msg: str
    type: str


class ValidationErrorBody(ErrorBody):
    """A 422: `detail` names each bad field; `errors` lists them one by one."""

    errors: list[FieldError] = Field(default_factory=list)


class Measurement(BaseModel):
    step: int
    metrics: dict[str, float]
    created_at: datetime | None = None


class CheckpointInfo(BaseModel):
    """A running trial's latest checkpoint (the whole training state at `step`): a trial
    leased again resumes from it. Not the trial's result (that is the policy artifact); deleted
    when the trial completes."""

    trial_id: int
    step: int
    size: int
    sha256: str
    attempt: int  # the lease it was uploaded under
    worker_id: str
    # A population study's exploit copied it from this member's checkpoint; None: its own.
    source_trial_id: int | None = None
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
    # The lease's length while the trial is active: a worker heartbeats well within it, by its
    # own clock (comparing lease_expires_at with a clock that is off would mislead it).
    lease_seconds: float | None = None
    metrics: dict[str, float] | None = None
    value: float | None = None
    infeasible_reason: str | None = None
    failure_reason: str | None = None
    has_artifact: bool = False
    # Its latest checkpoint, where its study takes them (config checkpoint_every) and it has one.
    checkpoint: CheckpointInfo | None = None
    # The stored policy's SHA-256 (hex), also sent with the download (Repr-Digest, ETag).
    artifact_sha256: str | None = None
    created_at: datetime | None = None
    started_at: datetime | None = None
    completed_at: datetime | None = None
    # The first CURVE_INLINE points by step; `measurements_more`: there are others (GET
    # /trials/{id}/measurements pages through all of them; the SDK's Client.trial_curve).
    measurements: list[Measurement] = Field(default_factory=list)
    measurements_more: bool = False
    # A completed copy of an identical training (the trial it reused): nothing was trained.
    reused_from: int | None = None
    # Queued while an identical training (this trial) goes on: completed as its copy after it.
    waiting_for: int | None = None


class Claim(BaseModel):
    """What to do with a claimed trial: `train` it; it was `reused` (completed now as a copy of
    `source_trial_id`, a finished identical training: train nothing); or `deferred` (an
    identical training, `source_trial_id`, is going on: the trial went back to the queue to
    wait for it, and is completed as its copy when it ends). `trial` is the trial after it."""

    action: Literal["train", "reused", "deferred"]
    trial: Trial
    source_trial_id: int | None = None


# Points of a learning curve in one answer: GET /trials/{id} carries this many at most.
CURVE_INLINE = 500


class CurvePage(BaseModel):
    """A page of one trial's learning curve, in step order: the points after `after_step`
    (the previous page's last step; -1 for the first page). `more`: a page was full."""

    measurements: list[Measurement]
    more: bool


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
    early_stopping: EarlyStopping = Field(default_factory=EarlyStopping)
    population: Population = Field(default_factory=Population)
    requires: list[str] = Field(default_factory=list)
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


class PopulationDecision(BaseModel):
    """A population study's answer to a member's report at `step`: what the member does next.
    `exploit`: the trial's checkpoint is now a copy of `source_trial_id`'s (at its step
    `source_step`): load it, go on at `step` with `parameters`. `continue`: go on as it is."""

    step: int
    action: Literal["continue", "exploit"]
    parameters: dict[str, Any]  # in effect from `step` on
    generation: int  # exploits in this member's line so far
    reason: str
    source_trial_id: int | None = None
    source_step: int | None = None


class Lease(BaseModel):
    should_stop: bool
    # Why: the study was stopped, or its early-stopping rule stopped this trial. None: go on (or
    # a server from before early stopping, which stopped trials only with their study).
    stop_reason: Literal["study_stopped", "early_stopped"] | None = None
    lease_expires_at: datetime | None = None
    lease_seconds: float | None = None  # how long the lease now runs (None: an older server)
    # A population study's decision for the point just posted, when one was due at its step.
    decision: PopulationDecision | None = None


class PopulationEvent(BaseModel):
    """One decision of a population study, as kept (its lineage: parent, generation, step)."""

    id: int
    trial_id: int
    trial_number: int
    step: int
    action: Literal["continue", "exploit"]
    generation: int
    parameters_before: dict[str, Any]
    parameters: dict[str, Any]
    reason: str
    fitness: float | None = None  # the member's recent fitness it was judged on
    source_trial_id: int | None = None
    source_step: int | None = None
    created_at: datetime | None = None


class PopulationHistory(BaseModel):
    """A population study's decisions in the order they were made."""

    study_id: int
    events: list[PopulationEvent]


class ArtifactInfo(BaseModel):
    trial_id: int
    size: int
    sha256: str


def digest_header(sha256_hex: str) -> str:
    """The Repr-Digest header (RFC 9530) of content with this SHA-256: `sha-256=:<base64>:`."""
    import base64

    return f"sha-256=:{base64.b64encode(bytes.fromhex(sha256_hex)).decode()}:"


def digest_from_header(value: str | None) -> str | None:
    """The SHA-256 (hex) a Repr-Digest header names; None when it names none (or is malformed,
    which the caller then treats as a mismatch only if it required one)."""
    import base64
    import binascii

    for part in (value or "").split(","):
        algorithm, _, encoded = part.strip().partition("=")
        if algorithm.strip().lower() != "sha-256":
            continue
        try:
            raw = base64.b64decode(encoded.strip().strip(":"), validate=True)
        except (binascii.Error, ValueError):
            return None
        return raw.hex() if len(raw) == 32 else None
    return None


class StudyStatus(BaseModel):
    id: int
    name: str
    state: StudyStateName
    counts: dict[str, int]
    best_value: float | None
    max_trials: int
    # A running study with work left whose requirements no worker seen recently advertised
    # (all of them): what the closest worker lacks, or all of them when no worker was seen.
    waiting_for: list[str] = Field(default_factory=list)


class WorkerStatus(BaseModel):
    id: str
    last_seen: datetime
    trial_id: int | None
    capabilities: list[str] = Field(default_factory=list)  # as it last advertised them


class Activity(BaseModel):
    """What the store reports for the status endpoint: studies, recent workers, throughput."""

    studies: list[StudyStatus]
    workers: list[WorkerStatus]
    completed_last_hour: int
    completed_per_hour: float


class Status(Activity):
    version: str
    database: str
    uptime_seconds: float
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
