from __future__ import annotations

from functools import partial
from typing import Annotated

from fastapi import APIRouter, Query, Request, Response
from fastapi.concurrency import run_in_threadpool

from autorl.client import models as wire

from ..deps import StoreDep, SuggesterDep
from ..errors import responses
from ..params import TrialId
from ..strict_json import StrictJSONRoute

router = APIRouter(prefix="/trials", tags=["trials"], route_class=StrictJSONRoute)
# What a worker's call on a trial can meet besides success.
HELD = responses(404, 409, 422)


@router.get("/{trial_id}", response_model=wire.Trial, responses=responses(404, 422))
def get_trial(trial_id: TrialId, store: StoreDep) -> wire.Trial:
    return store.get_trial(trial_id)


@router.post("/{trial_id}/heartbeat", response_model=wire.Lease, responses=HELD)
def heartbeat(trial_id: TrialId, body: wire.WorkerRequest, store: StoreDep) -> wire.Lease:
    """Extend the lease; 409 when it has passed to another worker."""
    return store.heartbeat(trial_id, worker_id=body.worker_id)


@router.post("/{trial_id}/measurements", response_model=wire.Lease, responses=HELD)
def add_measurement(
    trial_id: TrialId, body: wire.MeasurementRequest, store: StoreDep
) -> wire.Lease:
    """A point of the learning curve; extends the lease."""
    return store.add_measurement(
        trial_id, worker_id=body.worker_id, step=body.step, metrics=body.metrics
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
    return store.claim(trial_id, worker_id=body.worker_id, fingerprint=body.fingerprint)


@router.post("/{trial_id}/release", response_model=wire.Trial, responses=HELD)
def release(trial_id: TrialId, body: wire.WorkerRequest, store: StoreDep) -> wire.Trial:
    """Give the trial back to the queue now, for another worker (a worker shutting down)."""
    return store.release(trial_id, worker_id=body.worker_id)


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
) -> wire.ArtifactInfo:
    """Upload the trained policy (the raw bytes as the body; size-limited)."""
    content = await request.body()
    return await run_in_threadpool(
        partial(store.put_artifact, trial_id, worker_id=worker_id, content=content)
    )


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
    return Response(
        content,
        media_type="application/octet-stream",
        headers={
            "ETag": f'"{sha256}"',
            "Content-Disposition": f'attachment; filename="trial-{trial_id}.zip"',
        },
    )
