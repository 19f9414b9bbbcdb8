"""The study file (client/study_file.py has the format) read from an import's body and written
for an export: the reading is strict, every line checked against the format and against the
rules a study's own API enforces, and the first line that breaks one is named in the error.

Pure: no SQL. The import route reads a file twice with `read`: once to check all of it before
any write (so nothing slow or refused happens while the database is locked), then again as it
inserts what it reads, in one transaction (Store.import_study).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import IO, Any

from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError

from autorl.client import models as wire
from autorl.client import study_file as sf

from .. import __version__
from ..convert import search_space
from ..designers.space import SearchSpace, SpaceError
from ..errors import InvalidArgumentError
from ..transfer import Item, Policy
from .strict_json import check_body

FINISHED = wire.FINISHED_STATES
# Room for an artifact line's other fields beside its base64.
_ARTIFACT_LINE_EXTRA = 4096


@dataclass(frozen=True)
class Limits:
    """What one line may hold: a line the API would take in one request (`line_bytes`, the
    server's body limit), or an artifact of at most `artifact_bytes` (the upload limit)."""

    line_bytes: int
    artifact_bytes: int

    @property
    def longest_line(self) -> int:
        encoded = 4 * ((self.artifact_bytes + 2) // 3)
        return max(self.line_bytes, encoded + _ARTIFACT_LINE_EXTRA)


class _Bad(InvalidArgumentError):
    pass


def _bad(number: int, message: str) -> _Bad:
    return _Bad(f"line {number}: {message}")


# --- reading ----------------------------------------------------------------------------------


def read(
    file: IO[bytes], limits: Limits, *, name: str | None = None, again: bool = False
) -> Iterator[Item]:
    """The file's study, then each trial followed by its measurements and artifact, each checked;
    InvalidArgumentError naming the line of the first problem. `name`: the study's name instead
    of the file's. Nothing counts as read before the end line has been checked: consume it
    all. `again`: these very bytes passed a read before, so the costly checks (the strict JSON
    scan, the policies' digests) are skipped (the import's second read runs while the database
    is locked)."""
    parse = json.loads if again else _strict
    lines = _lines(file, limits.longest_line)
    first = next(lines, None)
    if first is None:
        raise InvalidArgumentError("the file is empty; export a study with `autorl study export`")
    header = _header(*first, parse)
    study_line = next(lines, None)
    if study_line is None:
        raise InvalidArgumentError("the file ends after its header, without the study")
    study = _study(*study_line, name, parse)
    yield study
    check = _Checker(header, study, verify=not again)
    ended = False
    number = study_line[0]
    for number, raw in lines:
        if ended:
            raise _bad(number, "there is more after the end line")
        record = _record(number, raw, parse)
        if len(raw) > limits.line_bytes and not isinstance(record, sf.ArtifactRecord):
            raise _bad(
                number,
                f"longer than this server's body limit of {limits.line_bytes} bytes "
                "(AUTORL_MAX_BODY_BYTES); only an artifact's line may be longer",
            )
        try:
            item = check.take(record, limits)
        except ValueError as exc:
            raise _bad(number, str(exc)) from None
        ended = isinstance(record, sf.EndRecord)
        if item is not None:
            yield item
    if not ended:
        raise InvalidArgumentError(
            f"the file ends at line {number} without its end line: it was cut off"
        )


def _lines(file: IO[bytes], limit: int) -> Iterator[tuple[int, bytes]]:
    number = 0
    while True:
        raw = file.readline(limit + 1)
        if not raw:
            return
        number += 1
        if len(raw) > limit:
            raise _bad(number, f"longer than {limit} bytes, more than any line may be")
        if not raw.strip():
            raise _bad(number, "is empty")
        yield number, raw


def _strict(raw: bytes) -> Any:
    """The line as strict JSON: finite numbers, UTF-8 strings, bounded nesting (ValueError)."""
    try:
        return check_body(raw)
    except RequestValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ()) if p != "body")
        raise ValueError(f"{where + ': ' if where else ''}{first.get('msg')}") from None


def _document(number: int, raw: bytes, parse: Callable[[bytes], Any]) -> Any:
    try:
        document = parse(raw)
    except ValueError as exc:
        raise _bad(number, str(exc)) from None
    if not isinstance(document, dict):
        raise _bad(number, f"holds a JSON {type(document).__name__}, not an object")
    return document


def _record(number: int, raw: bytes, parse: Callable[[bytes], Any]) -> Any:
    document = _document(number, raw, parse)
    try:
        return sf.parse_record(document)
    except ValidationError as exc:
        raise _bad(number, _describe(exc, document)) from None


def _header(number: int, raw: bytes, parse: Callable[[bytes], Any]) -> sf.Header:
    document = _document(number, raw, parse)
    if document.get("format") != sf.FORMAT:
        raise _bad(
            number,
            f'not an autorl study file: the first line must be its header {{"format": '
            f'"{sf.FORMAT}", "version": {sf.VERSION}, ...}}',
        )
    version = document.get("version")
    if version != sf.VERSION:
        raise _bad(
            number,
            f"the file is in format version {version!r}; this server (autorl {__version__}) "
            f"reads version {sf.VERSION}",
        )
    try:
        return sf.Header.model_validate(document)
    except ValidationError as exc:
        raise _bad(number, _describe(exc, document)) from None


def _study(
    number: int, raw: bytes, name: str | None, parse: Callable[[bytes], Any]
) -> sf.StudyRecord:
    document = _document(number, raw, parse)
    if document.get("kind") != "study":
        raise _bad(number, f"the study must come after the header, not a {document.get('kind')!r}")
    if name is not None:
        document["name"] = name
    try:
        return sf.StudyRecord.model_validate(document)
    except ValidationError as exc:
        raise _bad(number, "study: " + _describe(exc, document)) from None


def _describe(exc: ValidationError, document: dict[str, Any]) -> str:
    """The first problems of a record, in one line: where and what."""
    kind = document.get("kind")
    parts = []
    for error in exc.errors()[:3]:
        loc = [str(p) for p in error["loc"]]
        if loc and loc[0] == kind:  # the discriminated union names the record's kind first
            loc = loc[1:]
        parts.append(f"{'.'.join(loc) or 'line'}: {error['msg']}")
    what = f"{kind} {document.get('number', document.get('trial', ''))}".strip()
    return f"{what}: {'; '.join(parts)}" if kind in _KINDS else "; ".join(parts)


_KINDS = ("trial", "measurement", "artifact", "end")


class _Checker:
    """The rules of the file's body, line by line: trials in number order from 0 within the
    study's max_trials, each in a state it could be in, followed by its own curve in step order
    and by its artifact when it has one; then the end line's counts."""

    def __init__(self, header: sf.Header, study: sf.StudyRecord, *, verify: bool) -> None:
        self.header = header
        self.study = study
        self.verify = verify
        try:
            self.space: SearchSpace = search_space(study.parameters)
        except InvalidArgumentError as exc:
            raise InvalidArgumentError(f"line 2: study: {exc}") from None
        self.trials = self.measurements = self.artifacts = 0
        self.named = -1  # the largest number of this study's trials that a trial names
        self.trial: sf.TrialRecord | None = None
        self.last_step = -1
        self.policy_seen = False
        self.open = 0

    def take(self, record: Any, limits: Limits) -> Item | None:
        if isinstance(record, sf.TrialRecord):
            return self._trial(record)
        if isinstance(record, sf.MeasurementRecord):
            return self._measurement(record)
        if isinstance(record, sf.ArtifactRecord):
            return self._artifact(record, limits)
        if isinstance(record, sf.EndRecord):
            self._end(record)
            return None
        raise ValueError(f"a second {record.kind} line; a file holds one study")

    def _trial(self, t: sf.TrialRecord) -> sf.TrialRecord:
        self._close_trial()
        if t.number != self.trials:
            raise ValueError(
                f"trial number {t.number} where {self.trials} was expected (trials come in "
                "number order from 0)"
            )
        if t.number >= self.study.max_trials:
            limit = self.study.max_trials
            raise ValueError(f"trial {t.number} is past the study's max_trials={limit}")
        problem = _state_problem(t, self.study)
        if problem is not None:
            raise ValueError(f"trial {t.number}: {problem}")
        try:
            parameters = self.space.check(t.parameters)
        except SpaceError as exc:
            raise ValueError(f"trial {t.number}: {exc}") from None
        self.trials += 1
        self.open += t.state in wire.OPEN_STATES
        for ref in (t.reused_from, t.waiting_for):
            if ref is not None and ref.study is None:
                self.named = max(self.named, ref.number)
        self.trial, self.last_step, self.policy_seen = t, -1, False
        return t.model_copy(update={"parameters": parameters})

    def _measurement(self, m: sf.MeasurementRecord) -> sf.MeasurementRecord:
        t = self._owner(m.trial, "a measurement")
        if self.policy_seen:
            raise ValueError(f"a measurement of trial {t.number} after its artifact")
        if m.step <= self.last_step:
            raise ValueError(
                f"trial {t.number}'s step {m.step} after step {self.last_step} (a trial's "
                "measurements come in increasing step order)"
            )
        self.last_step = m.step
        self.measurements += 1
        return m

    def _artifact(self, a: sf.ArtifactRecord, limits: Limits) -> Policy:
        t = self._owner(a.trial, "an artifact")
        if not self.header.artifacts:
            raise ValueError("an artifact in a file whose header says artifacts: false")
        if not t.has_artifact:
            raise ValueError(f"an artifact of trial {t.number}, whose has_artifact is false")
        if self.policy_seen:
            raise ValueError(f"a second artifact of trial {t.number}")
        if a.sha256 != t.artifact_sha256:
            raise ValueError(
                f"the artifact's sha256 {a.sha256} is not its trial's artifact_sha256 "
                f"{t.artifact_sha256}"
            )
        if a.size > limits.artifact_bytes:
            raise ValueError(
                f"the artifact of trial {t.number} ({a.size} bytes) is over this server's "
                f"artifact limit of {limits.artifact_bytes} bytes (AUTORL_MAX_ARTIFACT_BYTES)"
            )
        content = a.decoded(verify=self.verify)
        self.policy_seen = True
        self.artifacts += 1
        return Policy(a.trial, content, a.sha256, a.worker_id, a.created_at)

    def _end(self, e: sf.EndRecord) -> None:
        self._close_trial()
        held = {"trials": self.trials, "measurements": self.measurements}
        held["artifacts"] = self.artifacts
        for what, n in held.items():
            said = getattr(e, what)
            if said != n:
                raise ValueError(f"the end line counts {said} {what}, the file holds {n}")
        if self.named >= self.trials:
            raise ValueError(
                f"a trial names trial {self.named} of this study (reused_from or waiting_for), "
                f"which holds {self.trials}"
            )
        if self.study.state == "completed" and (self.trials != self.study.max_trials or self.open):
            raise ValueError(
                f"the study is completed but holds {self.trials} trials of its "
                f"max_trials={self.study.max_trials}, {self.open} of them open"
            )

    def _owner(self, number: int, what: str) -> sf.TrialRecord:
        if self.trial is None or number != self.trial.number:
            after = "before any trial" if self.trial is None else f"after trial {self.trial.number}"
            raise ValueError(
                f"{what} of trial {number} {after} (each trial's measurements and artifact "
                "follow it)"
            )
        return self.trial

    def _close_trial(self) -> None:
        t = self.trial
        if t is not None and self.header.artifacts and t.has_artifact and not self.policy_seen:
            raise ValueError(f"trial {t.number} has an artifact, but no artifact line follows it")


def _state_problem(t: sf.TrialRecord, study: sf.StudyRecord) -> str | None:
    """What in the trial contradicts its state (and its study's), or None. The same rules the
    service's own transitions keep (server/transitions.py)."""
    finished = t.state in FINISHED
    # (A trial stopped while it waited for an identical training has no completed_at.)
    if finished and t.completed_at is None and t.state != "stopped":
        return f"a finished trial ({t.state}) needs completed_at"
    if not finished and t.completed_at is not None:
        return f"an open trial ({t.state}) has no completed_at"
    if t.reused_from is not None and t.state != "completed":
        return f"only a completed trial is reused from another; this one is {t.state}"
    if t.waiting_for is not None and t.state != "queued":
        return f"only a queued trial waits for another; this one is {t.state}"
    for ref in (t.reused_from, t.waiting_for):
        if ref is not None and ref.study is None and ref.number == t.number:
            return "a trial cannot be reused from, or wait for, itself"
    if t.has_artifact != (t.artifact_sha256 is not None):
        return "has_artifact and artifact_sha256 disagree (a policy has both, no policy neither)"
    if t.lease_expires_at is not None and t.state != "active":
        return f"only an active trial holds a lease (lease_expires_at); this one is {t.state}"
    if t.state == "active" and (t.worker_id is None or t.attempt < 1):
        return "an active trial needs its worker_id and an attempt of at least 1"
    if t.state == "completed":
        if t.metrics is None or study.metric not in t.metrics:
            return f"a completed trial needs metrics with the study's objective {study.metric!r}"
        if t.value != float(t.metrics[study.metric]):
            objective = t.metrics[study.metric]
            return f"value {t.value} is not its metrics' {study.metric!r} ({objective})"
    elif t.metrics is not None or t.value is not None:
        return f"only a completed trial has metrics and a value; this one is {t.state}"
    if (t.state == "infeasible") != (t.infeasible_reason is not None):
        return "infeasible_reason goes with the infeasible state, and only with it"
    if t.failure_reason is not None and t.state != "failed":
        return "failure_reason goes with the failed state only"
    if study.state == "completed" and not finished:
        return f"a completed study holds no {t.state} trial"
    if study.state == "stopped" and t.state == "queued":
        return "a stopped study holds no queued trial (stopping a study stops its queue)"
    return None


# --- writing ----------------------------------------------------------------------------------


def write(records: Iterable[Any], *, artifacts: bool) -> Iterator[bytes]:
    """The file's lines for what Store.export_study yields (its study, then each trial with its
    measurements and Policy), header and end line included."""
    header = sf.Header(
        artifacts=artifacts, exported_at=datetime.now(timezone.utc), autorl_version=__version__
    )
    yield sf.line(header)
    trials = measurements = policies = 0
    for record in records:
        if isinstance(record, Policy):
            policies += 1
            yield from sf.artifact_lines(_policy_meta(record), record.content)
            continue
        if isinstance(record, sf.TrialRecord):
            trials += 1
        elif isinstance(record, sf.MeasurementRecord):
            measurements += 1
        yield sf.line(record)
    yield sf.line(sf.EndRecord(trials=trials, measurements=measurements, artifacts=policies))


def _policy_meta(p: Policy) -> dict[str, Any]:
    meta = sf.ArtifactRecord(
        trial=p.trial,
        size=len(p.content),
        sha256=p.sha256,
        content="",
        worker_id=p.worker_id,
        created_at=p.created_at,
    ).model_dump(mode="json", exclude={"kind", "content"})
    return meta
