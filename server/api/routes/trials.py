from __future__ import annotations

from functools import partial
from typing import Annotated

from fastapi import APIRouter, Header, Query, Request, Response
from fastapi.concurrency import run_in_threadpool

from autorl.client import models as wire
from autorl.client.models import INT32_MAX

from ...checkpoints import read_header
from ...errors import InvalidArgumentError
from ..deps import StoreDep, SuggesterDep
from ..errors import responses
from ..params import Limit, TrialId
from ..strict_json import StrictJSONRoute

router = APIRouter(prefix="/trials", tags=["trials"], route_class=StrictJSONRoute)
# What a worker's call on a trial can meet besides success.
HELD = responses(404, 409, 422)


@router.get("/{trial_id}", response_model=wire.Trial, responses=responses(404, 422))
def get_trial(trial_id: TrialId, store: StoreDep) -> wire.Trial:
    return store.get_trial(trial_id)


@router.get(
    "/{trial_id}/measurements", response_model=wire.CurvePage, responses=responses(404, 422)
)
def trial_curve(
    trial_id: TrialId,
    store: StoreDep,
    after_step: Annotated[int, Query(ge=-1, le=INT32_MAX)] = -1,
    limit: Limit = 1000,
) -> wire.CurvePage:
    """The trial's learning curve a page at a time, in step order: the points after
    `after_step` (the last step of the page before; -1 to start). GET /trials/{id} carries
    only the first 500."""
    return store.trial_curve(trial_id, after_step=after_step, limit=limit)


@router.post("/{trial_id}/heartbeat", response_model=wire.Lease, responses=HELD)
def heartbeat(trial_id: TrialId, body: wire.WorkerRequest, store: StoreDep) -> wire.Lease:
    """Extend the lease; 409 when it has passed to another worker."""
    return store.heartbeat(trial_id, worker_id=body.worker_id, attempt=body.attempt)


@router.post("/{trial_id}/measurements", response_model=wire.Lease, responses=HELD)
def add_measurement(
    trial_id: TrialId, body: wire.MeasurementRequest, store: StoreDep
) -> wire.Lease:
    """A point of the learning curve; extends the lease. In a population study the answer's
    `decision` says what the member does next, when one is due at this step."""
    return store.add_measurement(
        trial_id,
        worker_id=body.worker_id,
        step=body.step,
        metrics=body.metrics,
        attempt=body.attempt,
        diverged=body.diverged,
    )


@router.post("/{trial_id}/complete", response_model=wire.Trial, responses=HELD)
def complete(
    trial_id: TrialId, body: wire.CompleteRequest, store: StoreDep, suggester: SuggesterDep
) -> wire.Trial:
    """Finish with metrics (the objective among them) or with an infeasible_reason."""
    trial = store.complete(
        trial_id,
        worker_id=body.worker_id,
        metrics=body.metrics,
        infeasible_reason=body.infeasible_reason,
        attempt=body.attempt,
        fingerprint=body.fingerprint,
    )
    suggester.refresh_later(store, trial.study_id)  # a result arrived: the next batch uses it
    return trial


@router.post("/{trial_id}/claim", response_model=wire.Claim, responses=HELD)
def claim(trial_id: TrialId, body: wire.ClaimRequest, store: StoreDep) -> wire.Claim:
    """Before training a trial it holds, the worker names the training (its fingerprint). An
    identical training finished in this database is reused (`reused`: the trial is completed
    now as its copy; train nothing), one in progress is waited for (`deferred`: the trial goes
    back to the queue and is completed as its copy when the other ends), else `train`."""
    return store.claim(
        trial_id, worker_id=body.worker_id, attempt=body.attempt, fingerprint=body.fingerprint
    )


@router.post("/{trial_id}/release", response_model=wire.Trial, responses=HELD)
def release(trial_id: TrialId, body: wire.WorkerRequest, store: StoreDep) -> wire.Trial:
    """Give the trial back to the queue now, for another worker (a worker shutting down)."""
    return store.release(trial_id, worker_id=body.worker_id, attempt=body.attempt)


@router.put(
    "/{trial_id}/artifact",
    response_model=wire.ArtifactInfo,
    responses=HELD,
    openapi_extra={
        "requestBody": {
            "content": {
                "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}
            },
            "required": True,
        }
    },
)
async def put_artifact(
    trial_id: TrialId,
    request: Request,
    store: StoreDep,
    worker_id: Annotated[str, Query(min_length=1, max_length=200, pattern=wire.WORKER_ID_PATTERN)],
    attempt: Annotated[int | None, Query(ge=1, le=INT32_MAX)] = None,
    repr_digest: Annotated[str | None, Header(max_length=200)] = None,
) -> wire.ArtifactInfo:
    """Upload the trained policy of the trial's current attempt (the raw bytes as the body;
    size-limited), before completing it: a finished trial's policy never changes (409). A
    `Repr-Digest: sha-256=:<base64>:` header is checked against the body (422 if it differs)."""
    sha256 = None
    if repr_digest is not None:
        sha256 = wire.digest_from_header(repr_digest)
        if sha256 is None:
            raise InvalidArgumentError("Repr-Digest: expected sha-256=:<base64 of 32 bytes>:")
    content = await request.body()
    put = partial(
        store.put_artifact,
        trial_id,
        worker_id=worker_id,
        content=content,
        attempt=attempt,
        sha256=sha256,
    )
    return await run_in_threadpool(put)


@router.get(
    "/{trial_id}/artifact",
    response_class=Response,
    responses={
        200: {
            "description": "the artifact's bytes",
            "content": {
                "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}
            },
        },
        **responses(404, 422),
    },
)
def get_artifact(trial_id: TrialId, store: StoreDep) -> Response:
    content, sha256 = store.get_artifact(trial_id)
    return _download(content, sha256, f"trial-{trial_id}.zip")


def _download(content: bytes, sha256: str, filename: str, **headers: str) -> Response:
    """Stored bytes with their SHA-256 (ETag, and Repr-Digest: the SDK checks them against it)."""
    return Response(
        content,
        media_type="application/octet-stream",
        headers={
            "ETag": f'"{sha256}"',
            "Repr-Digest": wire.digest_header(sha256),
            "Content-Disposition": f'attachment; filename="{filename}"',
            **headers,
        },
    )


_BINARY = {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}}


@router.put(
    "/{trial_id}/checkpoint",
    response_model=wire.CheckpointInfo,
    responses=HELD,
    openapi_extra={"requestBody": {"content": _BINARY, "required": True}},
)
async def put_checkpoint(
    trial_id: TrialId,
    request: Request,
    store: StoreDep,
    worker_id: Annotated[str, Query(min_length=1, max_length=200, pattern=wire.WORKER_ID_PATTERN)],
    step: Annotated[int, Query(ge=0, le=INT32_MAX)],
    attempt: Annotated[int | None, Query(ge=1, le=INT32_MAX)] = None,
) -> wire.CheckpointInfo:
    """Upload the trial's latest checkpoint (the raw bytes; size-limited by
    AUTORL_MAX_CHECKPOINT_BYTES): it replaces the one before. 422 for a checkpoint of another
    study or trial, of another step, or of another policy layout than the trial's current one."""
    content = await request.body()
    header = await run_in_threadpool(read_header, content)
    return await run_in_threadpool(
        partial(
            store.put_checkpoint,
            trial_id,
            worker_id=worker_id,
            step=step,
            content=content,
            header=header,
            attempt=attempt,
        )
    )


@router.get(
    "/{trial_id}/checkpoint",
    response_class=Response,
    responses={
        200: {"description": "the checkpoint's bytes", "content": _BINARY},
        **responses(404, 422),
    },
)
def get_checkpoint(trial_id: TrialId, store: StoreDep) -> Response:
    """The trial's latest checkpoint (its step in the X-Autorl-Step header); 404 when none."""
    content, info = store.get_checkpoint(trial_id)
    name = f"trial-{trial_id}-checkpoint.zip"
    return _download(content, info.sha256, name, **{"X-Autorl-Step": str(info.step)})


@router.delete("/{trial_id}/checkpoint", status_code=204, responses=HELD)
def delete_checkpoint(
    trial_id: TrialId,
    store: StoreDep,
    worker_id: Annotated[str, Query(min_length=1, max_length=200, pattern=wire.WORKER_ID_PATTERN)],
    attempt: Annotated[int | None, Query(ge=1, le=INT32_MAX)] = None,
) -> Response:
    """Drop the trial's checkpoint (its worker could not resume from it and started over)."""
    store.delete_checkpoint(trial_id, worker_id=worker_id, attempt=attempt)
    return Response(status_code=204)
