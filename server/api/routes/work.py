from __future__ import annotations

from autorl.client import models as wire
from fastapi import APIRouter, Response

from ..deps import StoreDep, SuggesterDep, run_lease
from ..errors import responses
from ..strict_json import StrictJSONRoute

router = APIRouter(tags=["work"], route_class=StrictJSONRoute)


@router.post(
    "/work",
    response_model=wire.Work,
    responses={204: {"description": "no work"}, **responses(422)},
)
async def work(
    body: wire.WorkRequest, store: StoreDep, suggester: SuggesterDep
) -> wire.Work | Response:
    """Lease one trial of any running study meant for the worker, with its study."""
    found = await run_lease(
        store.lease_any, worker_id=body.worker_id, executors=body.executors, source=suggester
    )
    return Response(status_code=204) if found is None else found
