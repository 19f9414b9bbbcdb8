from __future__ import annotations

from typing import Annotated

from autorl.client import models as wire
from fastapi import APIRouter, Query, Request, Response
from fastapi.concurrency import run_in_threadpool

from ..deps import StoreDep, SuggesterDep

router = APIRouter(prefix="/trials", tags=["trials"])


@router.get("/{trial_id}", response_model=wire.Trial)
def get_trial(trial_id: int, store: StoreDep) -> wire.Trial:
    return store.get_trial(trial_id)


@router.post("/{trial_id}/heartbeat", response_model=wire.Lease)
def heartbeat(trial_id: int, body: wire.WorkerRequest, store: StoreDep) -> wire.Lease:
    """Extend the lease; 409 when it has passed to another worker."""
    return store.heartbeat(trial_id, body.worker_id)


@router.post("/{trial_id}/measurements", response_model=wire.Lease)
def add_measurement(trial_id: int, body: wire.MeasurementRequest, store: StoreDep) -> wire.Lease:
    """A point of the learning curve; extends the lease."""
    return store.add_measurement(trial_id, body.worker_id, body.step, body.metrics)


@router.post("/{trial_id}/complete", response_model=wire.Trial)
def complete(
    trial_id: int, body: wire.CompleteRequest, store: StoreDep, suggester: SuggesterDep
) -> wire.Trial:
    """Finish with metrics (the objective among them) or with an infeasible_reason."""
    trial = store.complete(
        trial_id, body.worker_id, metrics=body.metrics, infeasible_reason=body.infeasible_reason
    )
    suggester.refresh_later(store, trial.study_id)  # a result arrived: the next batch uses it
    return trial


@router.post("/{trial_id}/release", response_model=wire.Trial)
def release(trial_id: int, body: wire.WorkerRequest, store: StoreDep) -> wire.Trial:
    """Give the trial back to the queue now, for another worker (a worker shutting down)."""
    return store.release(trial_id, body.worker_id)


@router.put(
    "/{trial_id}/artifact",
    response_model=wire.ArtifactInfo,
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
    trial_id: int,
    request: Request,
    store: StoreDep,
    worker_id: Annotated[str, Query(min_length=1, max_length=200)],
) -> wire.ArtifactInfo:
    """Upload the trained policy (the raw bytes as the body; size-limited)."""
    content = await request.body()
    return await run_in_threadpool(store.put_artifact, trial_id, worker_id, content)


@router.get(
    "/{trial_id}/artifact",
    response_class=Response,
    responses={200: {"content": {"application/octet-stream": {}}}},
)
def get_artifact(trial_id: int, store: StoreDep) -> Response:
    content, sha256 = store.get_artifact(trial_id)
    return Response(
        content,
        media_type="application/octet-stream",
        headers={
            "ETag": f'"{sha256}"',
            "Content-Disposition": f'attachment; filename="trial-{trial_id}.zip"',
        },
    )
