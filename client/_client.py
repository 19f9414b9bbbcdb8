"""A typed, retrying client over httpx for the autorl REST API."""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import random
import ssl
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any, TypeVar

import httpx
from pydantic import BaseModel, ValidationError

from . import models as m
from . import study_file as sf
from ._errors import (
    APIError,
    DigestMismatch,
    NotFound,
    ServerUnavailable,
    UnexpectedResponse,
    WrongServer,
    error_for,
)

log = logging.getLogger("autorl.client")
T = TypeVar("T", bound=BaseModel)
X = TypeVar("X")

DEFAULT_TIMEOUT = httpx.Timeout(30.0, connect=5.0)
API = "/api/v1"
# 503 is the server's "the database was busy, nothing was done": always safe to repeat.
_RETRY_ALWAYS = {503}
_RETRY_IF_IDEMPOTENT = {500, 502, 504}


@functools.cache
def tls_context() -> ssl.SSLContext:
    """httpx's default TLS context (certifi's CAs, or SSL_CERT_FILE / SSL_CERT_DIR), made once
    per process and shared by its clients. Making it reads the whole CA bundle, about 20 ms of
    CPU, which every httpx.Client pays when it makes its own, even for an http:// URL: a
    process that starts a hundred clients (bench/scale.py's workers, a script per trial) spent
    two seconds on it, holding the GIL from its other threads."""
    return httpx.create_ssl_context()


class Client:
    """One method per endpoint. Calls that are safe to repeat (reads, heartbeats, measurements,
    completions, uploads) are retried with exponential backoff and jitter on connection errors
    and 5xx; the others (create, suggest, work) only when the request never reached the server
    or the server said it did nothing (503).

    `transport` is injectable (e.g. `httpx.ASGITransport(app)` or `httpx.MockTransport`).
    """

    def __init__(
        self,
        url: str,
        *,
        token: str | None = None,
        timeout: float | httpx.Timeout = DEFAULT_TIMEOUT,
        retries: int = 5,
        backoff: float = 0.5,
        max_backoff: float = 30.0,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        headers = {"User-Agent": "autorl-client"}
        if token:
            headers["Authorization"] = f"Bearer {token}"
        self.url = check_base_url(url)
        self._base_checked = False  # whether /healthz answered as autorl's (see _not_found)
        self.retries = retries
        self.backoff = backoff
        self.max_backoff = max_backoff
        self._http = httpx.Client(
            base_url=self.url,
            headers=headers,
            timeout=timeout,
            transport=transport,
            verify=tls_context(),
        )

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- studies ------------------------------------------------------------------------------

    def create_study(self, spec: m.StudySpec | Mapping[str, Any]) -> m.Study:
        return self._call("POST", "/studies", m.Study, json=_body(spec), idempotent=False)

    def list_studies(
        self,
        *,
        offset: int = 0,
        limit: int = 100,
        state: m.StudyStateName | None = None,
        executor: str | None = None,
    ) -> m.StudyPage:
        """A page of studies in id order; `state` and `executor` filter on the server."""
        params: dict[str, Any] = {"offset": offset, "limit": limit}
        if state is not None:
            params["state"] = state
        if executor is not None:
            params["executor"] = executor
        return self._call("GET", "/studies", m.StudyPage, params=params)

    def iter_studies(
        self,
        *,
        state: m.StudyStateName | None = None,
        executor: str | None = None,
        page_size: int = 1000,
    ) -> Iterator[m.Study]:
        """Every study (or those in `state`, meant for `executor`), a page at a time."""

        def fetch(offset: int) -> tuple[list[m.Study], int]:
            page = self.list_studies(offset=offset, limit=page_size, state=state, executor=executor)
            return page.studies, page.total

        return walk_pages(fetch)

    def get_study(self, study_id: int) -> m.Study:
        return self._call("GET", f"/studies/{study_id}", m.Study)

    def find_study(self, name: str) -> m.Study | None:
        """The study with this name, or None (walks the pages)."""
        return next((s for s in self.iter_studies() if s.name == name), None)

    def lookup_study(self, ref: int | str) -> m.Study:
        """A study by id (an int or a string of digits) or by name; NotFound if there is none."""
        if isinstance(ref, int) or ref.isdigit():
            return self.get_study(int(ref))
        study = self.find_study(ref)
        if study is None:
            raise NotFound(404, f"no study named {ref!r}", "not_found")
        return study

    def stop_study(self, study_id: int) -> m.Study:
        return self._call("POST", f"/studies/{study_id}/stop", m.Study)

    def delete_study(self, study_id: int, *, force: bool = False) -> None:
        """Remove the study with its trials, measurements and artifacts. Conflict while trials
        are active, unless `force`. NotFound if there is no such study (also when a retried
        call finds the first one had done it)."""
        params = {"force": "true"} if force else None
        self._request("DELETE", f"{API}/studies/{study_id}", params=params)

    def add_trial(self, study_id: int, parameters: Mapping[str, Any]) -> m.Trial:
        return self._call(
            "POST",
            f"/studies/{study_id}/trials",
            m.Trial,
            json={"parameters": dict(parameters)},
            idempotent=False,
        )

    def list_trials(
        self,
        study_id: int,
        *,
        state: m.TrialStateName | None = None,
        offset: int = 0,
        limit: int = 1000,
    ) -> m.TrialPage:
        params: dict[str, Any] = {"offset": offset, "limit": limit}
        if state is not None:
            params["state"] = state
        return self._call("GET", f"/studies/{study_id}/trials", m.TrialPage, params=params)

    def iter_trials(
        self, study_id: int, *, state: m.TrialStateName | None = None, page_size: int = 1000
    ) -> Iterator[m.Trial]:
        """Every trial of a study in number order (or those in `state`), a page at a time."""

        def fetch(offset: int) -> tuple[list[m.Trial], int]:
            page = self.list_trials(study_id, state=state, offset=offset, limit=page_size)
            return page.trials, page.total

        return walk_pages(fetch)

    def all_trials(self, study_id: int, *, state: m.TrialStateName | None = None) -> list[m.Trial]:
        return list(self.iter_trials(study_id, state=state))

    def trials_dataframe(self, study_id: int) -> Any:
        """The study's trials as a pandas DataFrame, one row per trial in number order, like
        Optuna's `Study.trials_dataframe()`: `number`, `value`, `state`, `datetime_start`,
        `datetime_complete`, `duration` (a Timedelta), `params_<name>` for each parameter,
        `metrics_<name>` for each reported metric (Optuna's user attributes), and `id`,
        `attempt`, `worker_id`, `is_seed`, `datetime_created`, `infeasible_reason`,
        `failure_reason`. Needs pandas (`autorl[dataframe]`)."""
        try:
            import pandas as pd
        except ImportError as exc:
            raise ImportError(
                "trials_dataframe needs pandas: pip install 'autorl[dataframe]'"
            ) from exc
        rows = [_trial_row(t) for t in self.iter_trials(study_id)]
        frame = pd.DataFrame(rows, columns=_frame_columns(rows))
        for column in ("datetime_created", "datetime_start", "datetime_complete"):
            frame[column] = pd.to_datetime(frame[column], utc=True)
        frame["duration"] = frame["datetime_complete"] - frame["datetime_start"]
        return frame

    def suggest(self, study_id: int, worker_id: str, count: int = 1) -> list[m.Trial]:
        body = {"worker_id": worker_id, "count": count}
        resp = self._call(
            "POST", f"/studies/{study_id}/suggest", m.SuggestResponse, json=body, idempotent=False
        )
        return resp.trials

    # --- work and trials ----------------------------------------------------------------------

    def work(
        self,
        worker_id: str,
        executors: list[str] | None = None,
        *,
        finished: m.FinishedTrial | Mapping[str, Any] | None = None,
        capabilities: list[str] | None = None,
    ) -> m.Work | None:
        """Lease one trial of any running study (meant for `executors`); None if there is none.

        `finished` ({"trial_id", "metrics"} or {"trial_id", "infeasible_reason"}) completes that
        trial first, in the same round trip; if the completion is refused (Conflict, NotFound,
        Invalid) nothing is leased. Not retried after the request may have reached the server
        (a lease is not safe to repeat); a retried completion alone is: call `complete`.
        `capabilities`: what this worker can run; only studies whose every `requires` entry is
        among them are handed out (None: only studies that require nothing)."""
        body: dict[str, Any] = {"worker_id": worker_id}
        if executors is not None:
            body["executors"] = executors
        if capabilities is not None:
            body["capabilities"] = capabilities
        if finished is not None:
            body["finished"] = _body(finished)
        resp = self._request("POST", f"{API}/work", json=body, idempotent=False)
        return None if resp.status_code == 204 else _parse(m.Work, resp)

    def get_trial(self, trial_id: int) -> m.Trial:
        """The trial with the first `CURVE_INLINE` points of its curve (`trial_curve`: all)."""
        return self._call("GET", f"/trials/{trial_id}", m.Trial)

    def trial_curve(self, trial_id: int, *, page_size: int = 1000) -> list[m.Measurement]:
        """Every point of the trial's learning curve, in step order, a page at a time."""
        points: list[m.Measurement] = []
        while True:
            after = points[-1].step if points else -1
            params = {"after_step": after, "limit": page_size}
            page = self._call("GET", f"/trials/{trial_id}/measurements", m.CurvePage, params=params)
            points += page.measurements
            if not page.more or not page.measurements:
                return points

    # `attempt` (the trial's `attempt` as leased) ties a call to that lease: once the trial has
    # been leased again, to this worker id or another, the call is a Conflict. Workers send it.

    def heartbeat(self, trial_id: int, worker_id: str, *, attempt: int | None = None) -> m.Lease:
        body = _holder(worker_id, attempt)
        return self._call("POST", f"/trials/{trial_id}/heartbeat", m.Lease, json=body)

    def add_measurement(
        self,
        trial_id: int,
        worker_id: str,
        step: int,
        metrics: Mapping[str, float],
        *,
        attempt: int | None = None,
        diverged: bool = False,
    ) -> m.Lease:
        """A learning-curve point (`diverged`: a population member's training diverged at
        `step`; `metrics` then empty). The answer's `decision`, in a population study, says what
        the member does next."""
        body: dict[str, Any] = {
            **_holder(worker_id, attempt),
            "step": step,
            "metrics": dict(metrics),
        }
        if diverged:
            body["diverged"] = True
        return self._call("POST", f"/trials/{trial_id}/measurements", m.Lease, json=body)

    def population_history(self, study_id: int) -> m.PopulationHistory:
        """A population study's decisions in order: its members' parameters over their steps
        and lineage."""
        return self._call("GET", f"/studies/{study_id}/population", m.PopulationHistory)

    def complete(
        self,
        trial_id: int,
        worker_id: str,
        metrics: Mapping[str, float] | None = None,
        *,
        infeasible_reason: str | None = None,
        attempt: int | None = None,
        fingerprint: str | None = None,
    ) -> m.Trial:
        """`fingerprint`: the training these metrics fully result from (see `claim`)."""
        body: dict[str, Any] = _holder(worker_id, attempt)
        if metrics is not None:
            body["metrics"] = dict(metrics)
        if infeasible_reason is not None:
            body["infeasible_reason"] = infeasible_reason
        if fingerprint is not None:
            body["fingerprint"] = fingerprint
        return self._call("POST", f"/trials/{trial_id}/complete", m.Trial, json=body)

    def claim(
        self, trial_id: int, worker_id: str, fingerprint: str, *, attempt: int | None = None
    ) -> m.Claim:
        """Name the training of a held trial before training it: `train`, or it was `reused`
        (completed as a copy of a finished identical training) or `deferred` (waits for one in
        progress). Safe to repeat: a claim whose answer was lost finds the trial reused or
        deferred, and the repeat answers Conflict (the trial is no longer this worker's)."""
        body = {**_holder(worker_id, attempt), "fingerprint": fingerprint}
        return self._call("POST", f"/trials/{trial_id}/claim", m.Claim, json=body)

    def release(self, trial_id: int, worker_id: str, *, attempt: int | None = None) -> m.Trial:
        body = _holder(worker_id, attempt)
        return self._call("POST", f"/trials/{trial_id}/release", m.Trial, json=body)

    def upload_artifact(
        self, trial_id: int, worker_id: str, data: bytes, *, attempt: int | None = None
    ) -> m.ArtifactInfo:
        """Store the trial's policy, before completing it (a finished trial's policy cannot
        change: Conflict). The server checks the bytes against their digest, sent along."""
        sha256 = hashlib.sha256(data).hexdigest()
        info = self._call(
            "PUT",
            f"/trials/{trial_id}/artifact",
            m.ArtifactInfo,
            params=_holder(worker_id, attempt),
            content=data,
            headers={
                "Content-Type": "application/octet-stream",
                "Repr-Digest": m.digest_header(sha256),
            },
        )
        if info.sha256 != sha256:
            raise DigestMismatch(f"trial {trial_id}: the server stored {info.sha256}, not {sha256}")
        return info

    def download_artifact(self, trial_id: int, *, sha256: str | None = None) -> bytes:
        """The trial's policy, checked against the digest the server stored with it (and
        against `sha256`, e.g. the trial's `artifact_sha256`, when given): DigestMismatch if the
        bytes are not what was uploaded."""
        resp = self._request("GET", f"{API}/trials/{trial_id}/artifact")
        return _checked(resp, f"trial {trial_id}: the policy", sha256)

    def upload_checkpoint(
        self, trial_id: int, worker_id: str, step: int, data: bytes, *, attempt: int | None = None
    ) -> m.CheckpointInfo:
        """Replace the trial's checkpoint with this one (a worker's, at `step`)."""
        return self._call(
            "PUT",
            f"/trials/{trial_id}/checkpoint",
            m.CheckpointInfo,
            params={**_holder(worker_id, attempt), "step": step},
            content=data,
            headers={"Content-Type": "application/octet-stream"},
        )

    def download_checkpoint(self, trial_id: int) -> bytes:
        """The trial's latest checkpoint, checked against the digest the server stored with it
        (DigestMismatch); NotFound when it has none."""
        resp = self._request("GET", f"{API}/trials/{trial_id}/checkpoint")
        return _checked(resp, f"trial {trial_id}: the checkpoint", None)

    def delete_checkpoint(
        self, trial_id: int, worker_id: str, *, attempt: int | None = None
    ) -> None:
        """Drop the trial's checkpoint (its worker could not resume from it)."""
        self._request(
            "DELETE", f"{API}/trials/{trial_id}/checkpoint", params=_holder(worker_id, attempt)
        )

    # --- moving studies (the file's format: autorl.client.study_file) ------------------------

    def export_study(
        self, study_id: int, out: IO[bytes], *, artifacts: bool = False
    ) -> sf.EndRecord:
        """Write the study's file to `out` as the server streams it (bounded memory, however
        large the study): the study, its trials and curves, and with `artifacts` their policies.
        The end line's counts are the answer; UnexpectedResponse when the file lacks it (the
        stream was cut off: discard what was written)."""
        params = {"artifacts": "true" if artifacts else "false"}
        path = f"{API}/studies/{study_id}/export"
        resp = self._request("GET", path, params=params, stream=True)
        tail = b""
        try:
            for chunk in resp.iter_bytes():
                out.write(chunk)
                tail = (tail + chunk)[-_END_LINE_MAX:]
        except httpx.TransportError as exc:
            raise ServerUnavailable(f"the export of study {study_id} broke off: {exc}") from exc
        finally:
            resp.close()
        return _end_line(tail, study_id)

    def import_study(self, file: str | os.PathLike[str], *, name: str | None = None) -> m.Study:
        """Create a study on this server from a study file (`export_study`'s), streamed from
        disk: all of it, or nothing and Invalid naming the first bad line, or Conflict when the
        name is taken (give `name`). Not retried once the file may have reached the server."""
        path = Path(file)
        size = path.stat().st_size
        return self._call(
            "POST",
            "/studies/import",
            m.Study,
            params=None if name is None else {"name": name},
            content=_FileChunks(path),
            headers={"Content-Type": sf.MEDIA_TYPE, "Content-Length": str(size)},
            # The server checks every line, then writes them all, before it answers.
            timeout=httpx.Timeout(None, connect=DEFAULT_TIMEOUT.connect),
            idempotent=False,
        )

    # --- service ------------------------------------------------------------------------------

    def status(self) -> m.Status:
        return self._call("GET", "/status", m.Status)

    def health(self) -> bool:
        try:
            return self._request("GET", "/healthz", retries=0).status_code == 200
        except (ServerUnavailable, APIError):
            return False

    # --- plumbing -----------------------------------------------------------------------------

    def _call(
        self, method: str, path: str, model: type[T], *, idempotent: bool = True, **kw: Any
    ) -> T:
        resp = self._request(method, API + path, idempotent=idempotent, **kw)
        return _parse(model, resp)

    def _request(
        self,
        method: str,
        path: str,
        *,
        idempotent: bool = True,
        retries: int | None = None,
        stream: bool = False,
        **kw: Any,
    ) -> httpx.Response:
        """`stream`: answer once the head has come, the body left to read (close the response);
        an error's body is read first."""
        attempts = (self.retries if retries is None else retries) + 1
        for attempt in range(attempts):
            last = attempt == attempts - 1
            try:
                resp = self._http.send(self._http.build_request(method, path, **kw), stream=stream)
            except (httpx.ConnectError, httpx.ConnectTimeout) as exc:
                # The request never reached the server: safe to repeat whatever it was.
                if last:
                    raise ServerUnavailable(f"cannot reach {self.url}: {exc}") from exc
                self._sleep(attempt, f"{method} {path}: {exc}")
                continue
            except httpx.TransportError as exc:
                if last or not idempotent:
                    raise ServerUnavailable(f"{method} {path} to {self.url} failed: {exc}") from exc
                self._sleep(attempt, f"{method} {path}: {exc}")
                continue
            retry = resp.status_code in _RETRY_ALWAYS or (
                idempotent and resp.status_code in _RETRY_IF_IDEMPOTENT
            )
            if stream and (retry or resp.status_code >= 400):
                resp.read()
                resp.close()
            if retry and not last:
                self._sleep(attempt, f"{method} {path}: HTTP {resp.status_code}")
                continue
            if resp.status_code == 404:
                raise self._not_found(resp)
            if resp.status_code >= 400:
                raise _api_error(resp)
            return resp
        raise AssertionError("unreachable")

    def _not_found(self, resp: httpx.Response) -> APIError | WrongServer:
        """NotFound, or WrongServer when the 404 is not autorl's (no study or trial named: a
        route this URL does not have) and /healthz does not answer as autorl's either, i.e. the
        URL is no autorl server's base. Checked once per client, on the first such 404."""
        err = _api_error(resp)
        unnamed = err.code is None or err.message == "Not Found"  # Starlette's route miss
        if self._base_checked or not unnamed or resp.request.url.path.endswith("/healthz"):
            return err
        try:
            health = self._request("GET", "/healthz", retries=0)
            ok = health.json() == {"status": "ok"}
        except (ServerUnavailable, APIError, WrongServer, ValueError):
            ok = False
        if ok:
            self._base_checked = True
            return err
        request = f"{resp.request.method} {resp.request.url.path}"
        bare = self.url.removesuffix(API) if self.url.endswith(API) else None
        form = f"{bare}, without {API}" if bare else "http://HOST:PORT (the server's own address)"
        return WrongServer(
            f"{self.url} is not an autorl server's address: {request} and /healthz answered "
            f"404 there; give the base URL, {form}"
        )

    def _sleep(self, attempt: int, why: str) -> None:
        # Full jitter: a hundred workers that lost the server together do not return together.
        delay = random.uniform(0, min(self.max_backoff, self.backoff * 2**attempt))
        log.info("retrying in %.1fs after %s", delay, why)
        time.sleep(delay)


def _checked(resp: httpx.Response, what: str, sha256: str | None) -> bytes:
    """A download's bytes, checked against the digest the server stored with them (its
    Repr-Digest) and against `sha256` when given: DigestMismatch if they differ."""
    got = hashlib.sha256(resp.content).hexdigest()
    header = resp.headers.get("repr-digest")
    stored = m.digest_from_header(header)
    if header is not None and stored is None:
        raise DigestMismatch(f"{what}: unreadable Repr-Digest {header!r:.100}")
    for want, source in ((stored, "the server's Repr-Digest"), (sha256, "the one asked for")):
        if want is not None and want != got:
            raise DigestMismatch(
                f"{what} downloaded has SHA-256 {got}, not {want} ({source}); it was changed "
                "or cut short: do not load it"
            )
    return resp.content


def check_base_url(url: str) -> str:
    """The server URL without a trailing slash; WrongServer if it cannot be one (no http:// or
    https://, no host), saying the form it takes."""
    base = url.strip().rstrip("/")
    try:
        parsed = httpx.URL(base)
    except httpx.InvalidURL:
        parsed = None
    if parsed is None or parsed.scheme not in ("http", "https") or not parsed.host:
        example = url.strip().split("://", 1)[-1].strip("/") or "HOST:PORT"
        raise WrongServer(
            f"server URL {url!r} needs http:// or https:// and a host: e.g. http://{example}"
        )
    return base


def walk_pages(fetch: Callable[[int], tuple[Sequence[X], int]]) -> Iterator[X]:
    """Every item of a paged listing; `fetch(offset)` answers one page's items and the total.

    Lazy: a caller that finds what it wants early fetches no further pages. It stops at the total
    or at an empty page (a listing that shrank while it was being walked)."""
    offset = 0
    while True:
        items, total = fetch(offset)
        yield from items
        offset += len(items)
        if not items or offset >= total:
            return


def _holder(worker_id: str, attempt: int | None) -> dict[str, Any]:
    """Who makes a call on a trial: the worker, and the attempt it holds when it says."""
    return (
        {"worker_id": worker_id}
        if attempt is None
        else {"worker_id": worker_id, "attempt": attempt}
    )


_FRAME_HEAD = ["number", "value", "state", "datetime_start", "datetime_complete", "duration"]
_FRAME_TAIL = [
    "id",
    "attempt",
    "worker_id",
    "is_seed",
    "datetime_created",
    "infeasible_reason",
    "failure_reason",
]


def _trial_row(t: m.Trial) -> dict[str, Any]:
    row: dict[str, Any] = {
        "number": t.number,
        "value": t.value,
        "state": t.state,
        "datetime_start": t.started_at,
        "datetime_complete": t.completed_at,
        "duration": None,
        "id": t.id,
        "attempt": t.attempt,
        "worker_id": t.worker_id,
        "is_seed": t.is_seed,
        "datetime_created": t.created_at,
        "infeasible_reason": t.infeasible_reason,
        "failure_reason": t.failure_reason,
    }
    row.update({f"params_{k}": v for k, v in t.parameters.items()})
    row.update({f"metrics_{k}": v for k, v in (t.metrics or {}).items()})
    return row


def _frame_columns(rows: list[dict[str, Any]]) -> list[str]:
    names = sorted({k for row in rows for k in row} - {*_FRAME_HEAD, *_FRAME_TAIL})
    params = [n for n in names if n.startswith("params_")]
    return [*_FRAME_HEAD, *params, *(n for n in names if n not in params), *_FRAME_TAIL]


# The end line of a study file is short: this much of the stream's tail holds it whole.
_END_LINE_MAX = 4096


def _end_line(tail: bytes, study_id: int) -> sf.EndRecord:
    last = tail.rstrip(b"\n").rsplit(b"\n", 1)[-1]
    try:
        return sf.EndRecord.model_validate_json(last)
    except ValidationError as exc:
        reason = UnexpectedResponse.describe(exc)
        message = f"the export of study {study_id} ended without its end line: it was cut off"
        raise UnexpectedResponse(message, reason, None) from None


class _FileChunks:
    """A file's bytes a MiB at a time, from its start on each iteration (so that httpx can send
    it again when a connection failed before the server saw it)."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __iter__(self) -> Iterator[bytes]:
        with self.path.open("rb") as f:
            while chunk := f.read(1 << 20):
                yield chunk


def _body(spec: BaseModel | Mapping[str, Any]) -> Any:
    return spec.model_dump(mode="json") if isinstance(spec, BaseModel) else dict(spec)


def _parse(model: type[T], resp: httpx.Response) -> T:
    """The body as `model`; UnexpectedResponse (never a pydantic error) if it does not fit."""
    try:
        return model.model_validate_json(resp.content)
    except ValidationError as exc:
        reason = UnexpectedResponse.describe(exc)
        try:
            payload = resp.json()
        except ValueError:
            payload = None
        request = f"{resp.request.method} {resp.request.url.path}"
        message = f"{request}: the answer does not fit {model.__name__}: {reason}"
        raise UnexpectedResponse(message, reason, payload) from None


def _api_error(resp: httpx.Response) -> APIError:
    try:
        payload = resp.json()
        message, code = str(payload.get("detail", resp.text)), payload.get("code")
    except ValueError:
        message, code = resp.text or resp.reason_phrase, None
    return error_for(resp.status_code, message, code)
