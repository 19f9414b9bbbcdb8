"""The study file: one study with its trials, learning curves and (optionally) trained policies,
as JSON Lines, for moving a study between servers and backends (`autorl study export` and
`autorl study import`; GET /api/v1/studies/{id}/export, POST /api/v1/studies/import).

Format "autorl-study", version 1. UTF-8, one JSON object per line, every line ending in "\\n",
every object with a `kind`, in this order:

    {"kind": "header", "format": "autorl-study", "version": 1, "artifacts": true, ...}
    {"kind": "study", "name": ..., "state": ..., the definition ..., "created_at": ...}
    {"kind": "trial", "number": 0, "state": ..., "parameters": {...}, ...}
    {"kind": "measurement", "trial": 0, "step": 1000, "metrics": {...}, "created_at": ...}
    {"kind": "artifact", "trial": 0, "size": ..., "sha256": ..., "content": "<base64>", ...}
    {"kind": "trial", "number": 1, ...}
    ...
    {"kind": "end", "trials": 2, "measurements": 1, "artifacts": 1}

Each trial is followed by its own measurements (in step order) and then its artifact, if any;
trials come in number order from 0. The end line's counts say the file is whole: a file cut
short is refused. Ids are not in the file (the server that imports a study assigns its own);
trials and measurements refer to trials by `number`. The records below are the schema; the
README ("Moving a study") says what an import keeps and what it changes.
"""

from __future__ import annotations

import base64
import hashlib
import json
from collections.abc import Iterator
from typing import Annotated, Any, Literal

from pydantic import AwareDatetime, Field, TypeAdapter, field_validator

from .models import (
    INT32_MAX,
    NO_NUL_PATTERN,
    Fingerprint,
    FiniteFloat,
    MetricName,
    MetricsField,
    Name,
    ParamValue,
    StudySpec,
    StudyStateName,
    TrialStateName,
    WorkerId,
    _check_no_nul,
    _finite_metrics,
    _Request,
)

__all__ = [
    "FORMAT",
    "MEDIA_TYPE",
    "VERSION",
    "ArtifactRecord",
    "EndRecord",
    "Header",
    "MeasurementRecord",
    "Record",
    "StudyRecord",
    "TrialRecord",
    "TrialRef",
    "artifact_lines",
    "line",
    "parse_record",
]

FORMAT: Literal["autorl-study"] = "autorl-study"
VERSION: Literal[1] = 1
MEDIA_TYPE = "application/x-ndjson"
# The base64 of an artifact is written in pieces of this many bytes of content (a multiple of 3,
# so the pieces' encodings join into the encoding of the whole).
_PIECE = 3 << 20

Number = Annotated[int, Field(ge=0, le=INT32_MAX)]
Count = Annotated[int, Field(ge=0, le=INT32_MAX)]
Reason = Annotated[
    str,
    Field(min_length=1, max_length=10_000, json_schema_extra={"pattern": NO_NUL_PATTERN}),
]
Sha256 = Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")]


class Header(_Request):
    """The first line. `artifacts`: whether the file holds the trials' policies."""

    format: Literal["autorl-study"] = FORMAT
    version: Literal[1] = VERSION
    kind: Literal["header"] = "header"
    artifacts: bool = False
    exported_at: AwareDatetime | None = None
    autorl_version: str | None = Field(default=None, max_length=100)


class StudyRecord(StudySpec):
    """The second line: the study's definition (as `POST /studies` takes it, checked by the same
    rules), its state and when it was created."""

    kind: Literal["study"] = "study"
    state: StudyStateName = "running"
    created_at: AwareDatetime | None = None


class TrialRef(_Request):
    """Another trial, by number: of this study (`study` null), or of the study named `study`
    (on the server the file is imported into; a reference to a trial that is not there becomes
    null)."""

    number: Number
    study: Name | None = None


class TrialRecord(_Request):
    """A trial as GET /trials/{id} shows it, less its ids and its curve (the measurement lines
    after it), the trials it names by TrialRef (`reused_from`, `waiting_for`), plus
    `expirations` (the leases of it that expired, which max_attempts counts) and `fingerprint`
    (the training it is, which a later identical training reuses: server/reuse.py)."""

    kind: Literal["trial"] = "trial"
    number: Number
    state: TrialStateName
    parameters: dict[str, ParamValue] = Field(max_length=100)
    is_seed: bool = False
    worker_id: WorkerId | None = None
    attempt: Count = 0
    expirations: Count = 0
    lease_expires_at: AwareDatetime | None = None
    metrics: Annotated[dict[MetricName, float], MetricsField] | None = None
    value: FiniteFloat | None = None
    infeasible_reason: Reason | None = None
    failure_reason: Reason | None = None
    has_artifact: bool = False
    artifact_sha256: Sha256 | None = None  # the policy's, when it has one
    created_at: AwareDatetime | None = None
    started_at: AwareDatetime | None = None
    completed_at: AwareDatetime | None = None
    reused_from: TrialRef | None = None  # completed as a copy of that trial's training
    waiting_for: TrialRef | None = None  # queued behind that identical training, in progress
    fingerprint: Fingerprint | None = None

    @field_validator("metrics")
    @classmethod
    def _finite(cls, metrics: dict[str, float] | None) -> dict[str, float] | None:
        return None if metrics is None else _finite_metrics(metrics)

    @field_validator("infeasible_reason", "failure_reason")
    @classmethod
    def _no_nul(cls, reason: str | None) -> str | None:
        return None if reason is None else _check_no_nul(reason)


class MeasurementRecord(_Request):
    """A point of the learning curve of trial number `trial`."""

    kind: Literal["measurement"] = "measurement"
    trial: Number
    step: Number
    metrics: Annotated[dict[MetricName, float], MetricsField]
    created_at: AwareDatetime | None = None

    @field_validator("metrics")
    @classmethod
    def _finite(cls, metrics: dict[str, float]) -> dict[str, float]:
        return _finite_metrics(metrics)


class ArtifactRecord(_Request):
    """The trained policy of trial number `trial`: `content` is its bytes in standard base64
    (with padding); `size` and `sha256` (lower-case hex) are checked against them."""

    kind: Literal["artifact"] = "artifact"
    trial: Number
    size: Count
    sha256: Sha256
    content: str
    worker_id: WorkerId | None = None
    created_at: AwareDatetime | None = None

    def decoded(self, *, verify: bool = True) -> bytes:
        """The content's bytes; ValueError when it is not base64 or does not have its size or
        (with `verify`) its digest."""
        try:
            data = base64.b64decode(self.content, validate=True)
        except ValueError as exc:
            raise ValueError(f"artifact of trial {self.trial}: content is not base64") from exc
        if len(data) != self.size:
            raise ValueError(
                f"artifact of trial {self.trial}: content holds {len(data)} bytes, size says "
                f"{self.size}"
            )
        digest = hashlib.sha256(data).hexdigest() if verify else self.sha256
        if digest != self.sha256:
            raise ValueError(
                f"artifact of trial {self.trial}: the content's sha256 is {digest}, the file "
                f"says {self.sha256}: the file is damaged"
            )
        return data


class EndRecord(_Request):
    """The last line: how many of each the file holds (a file cut short lacks it)."""

    kind: Literal["end"] = "end"
    trials: Count
    measurements: Count
    artifacts: Count


Record = Annotated[
    Header | StudyRecord | TrialRecord | MeasurementRecord | ArtifactRecord | EndRecord,
    Field(discriminator="kind"),
]
_RECORD: TypeAdapter[Any] = TypeAdapter(Record)


def parse_record(document: Any) -> Any:
    """One parsed line as its record (pydantic's ValidationError if it is none)."""
    return _RECORD.validate_python(document)


def line(record: _Request) -> bytes:
    """A record as one line of the file (fields at their defaults included: the file says
    everything)."""
    return record.model_dump_json().encode() + b"\n"


def artifact_lines(meta: dict[str, Any], content: bytes) -> Iterator[bytes]:
    """The artifact line of `content` in pieces, so that a large policy is never held as one
    encoded string: `meta` is the record's other fields, JSON-ready."""
    head = json.dumps({"kind": "artifact", **meta}, separators=(",", ":"))
    yield head[:-1].encode() + b',"content":"'
    for start in range(0, len(content), _PIECE):
        yield base64.b64encode(content[start : start + _PIECE])
    yield b'"}\n'
