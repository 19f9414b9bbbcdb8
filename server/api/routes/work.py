from __future__ import annotations

from fastapi import APIRouter, Response

from autorl.client import models as wire

from ...store import Store
from ...suggestions import Suggester
from ..deps import StoreDep, SuggesterDep, run_lease
from ..errors import responses
from ..strict_json import StrictJSONRoute

router = APIRouter(tags=["work"], route_class=StrictJSONRoute)


@router.post(
    "/work",
    response_model=wire.Work,
    responses={204: {"description": "no work"}, **responses(404, 409, 422)},
)
async def work(
    body: wire.WorkRequest, store: StoreDep, suggester: SuggesterDep
) -> wire.Work | Response:
    """Lease one trial of any running study meant for the worker, with its study. With
    `finished`, complete that trial first (as POST /trials/{id}/complete would; its 404, 409 or
    422 answers the whole request, and nothing is leased)."""
    found = await run_lease(_work, store, suggester, body)
    return Response(status_code=204) if found is None else found


def _work(store: Store, suggester: Suggester, body: wire.WorkRequest) -> wire.Work | None:
    """Both steps on one thread: a hop to the thread pool and back costs about as much as one
    of the statements."""
    if body.finished is not None:
        done = body.finished
        study_id = store.finish(
            done.trial_id,
            worker_id=body.worker_id,
            metrics=done.metrics,
            infeasible_reason=done.infeasible_reason,
            attempt=done.attempt,
            fingerprint=done.fingerprint,
        )
        suggester.refresh_later(store, study_id)
    return store.lease_any(
        worker_id=body.worker_id,
        executors=body.executors,
        capabilities=body.capabilities,
        source=suggester,
    )
