from __future__ import annotations

from datetime import datetime, timezone
from typing import Annotated

from fastapi import APIRouter, Query, Response

from autorl.client import models as wire
from autorl.client.models import INT32_MAX

from ...errors import InvalidArgumentError
from ..deps import StoreDep, SuggesterDep, run_lease
from ..errors import responses
from ..params import Limit, Offset, StudyId
from ..strict_json import StrictJSONRoute

router = APIRouter(prefix="/studies", tags=["studies"], route_class=StrictJSONRoute)


@router.post("", status_code=201, response_model=wire.Study, responses=responses(409, 422))
def create_study(spec: wire.StudySpec, store: StoreDep, suggester: SuggesterDep) -> wire.Study:
    """Create a study. 409 if the name is taken, 422 if the definition is invalid."""
    study = store.create_study(spec)
    suggester.refresh_later(store, study.id)  # its first suggestions are ready before a lease
    return study


@router.get("", response_model=wire.StudyPage, responses=responses(422))
def list_studies(
    store: StoreDep,
    offset: Offset = 0,
    limit: Limit = 100,
    state: Annotated[
        wire.StudyStateName | None, Query(description="only the studies in this state")
    ] = None,
    executor: Annotated[
        str | None,
        Query(min_length=1, max_length=100, description="only the studies meant for it"),
    ] = None,
) -> wire.StudyPage:
    """Studies in id order; `total` counts those that pass the filters."""
    return store.list_studies(offset=offset, limit=limit, state=state, executor=executor)


@router.get("/{study_id}", response_model=wire.Study, responses=responses(404, 422))
def get_study(study_id: StudyId, store: StoreDep) -> wire.Study:
    return store.get_study(study_id)


@router.delete(
    "/{study_id}",
    status_code=204,
    response_class=Response,
    responses={204: {"description": "deleted"}, **responses(404, 409, 422)},
)
def delete_study(
    study_id: StudyId, store: StoreDep, suggester: SuggesterDep, force: bool = False
) -> Response:
    """Remove a study with its trials, measurements and artifacts. 409 while trials are
    active, unless `force` (their workers then get 404s and stop)."""
    store.delete_study(study_id, force=force)
    suggester.forget(store, study_id)  # what this process kept for it goes with it
    return Response(status_code=204)


@router.post(
    "/{study_id}/trials",
    status_code=201,
    response_model=wire.Trial,
    responses=responses(404, 409, 422),
)
def add_trial(study_id: StudyId, body: wire.TrialCreate, store: StoreDep) -> wire.Trial:
    """Add a trial with given parameters (a seed trial); it is handed out before suggestions."""
    return store.add_trial(study_id, parameters=body.parameters)


@router.get("/{study_id}/trials", response_model=wire.TrialPage, responses=responses(404, 422))
def list_trials(
    study_id: StudyId,
    store: StoreDep,
    state: wire.TrialStateName | None = None,
    offset: Offset = 0,
    limit: Limit = 100,
    updated_since: Annotated[
        datetime | None,
        Query(
            description="only the trials that may have changed at or after this time (ISO 8601; "
            "UTC when no offset is given): the open ones and those created, started or finished "
            "since. Poll with the latest time seen, less a margin, to follow a study cheaply."
        ),
    ] = None,
) -> wire.TrialPage:
    if updated_since is None:
        return store.list_trials(study_id, state=state, offset=offset, limit=limit)
    if state is not None:
        raise InvalidArgumentError(
            "give either state or updated_since, not both", loc=("query", "updated_since")
        )
    since = updated_since if updated_since.tzinfo else updated_since.replace(tzinfo=timezone.utc)
    return store.trials_changed_since(study_id, since=since, offset=offset, limit=limit)


@router.get(
    "/{study_id}/population",
    response_model=wire.PopulationHistory,
    responses=responses(404, 422),
)
def population_history(study_id: StudyId, store: StoreDep) -> wire.PopulationHistory:
    """A population study's decisions (continue, exploit) in the order they were made: each
    member's parameters over its steps and its lineage (the donor and step of each exploit)."""
    return store.population_history(study_id)


@router.get(
    "/{study_id}/measurements", response_model=wire.MeasurementPage, responses=responses(404, 422)
)
def list_measurements(
    study_id: StudyId,
    store: StoreDep,
    after_id: Annotated[
        int, Query(ge=0, le=INT32_MAX, description="the previous page's last_id")
    ] = 0,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
) -> wire.MeasurementPage:
    """The learning-curve points of every trial of the study, in id order, from `after_id` on.

    A trial that starts a new attempt loses its earlier points (its `attempt` goes up)."""
    return store.study_measurements(study_id, after_id=after_id, limit=limit)


@router.post(
    "/{study_id}/suggest", response_model=wire.SuggestResponse, responses=responses(404, 422)
)
async def suggest(
    study_id: StudyId, body: wire.SuggestRequest, store: StoreDep, suggester: SuggesterDep
) -> wire.SuggestResponse:
    """Lease up to `count` trials to the worker; an empty list when there is nothing left."""
    trials = await run_lease(
        store.lease, study_id, worker_id=body.worker_id, count=body.count, source=suggester
    )
    return wire.SuggestResponse(trials=trials)


@router.post("/{study_id}/stop", response_model=wire.Study, responses=responses(404, 422))
def stop_study(study_id: StudyId, store: StoreDep) -> wire.Study:
    return store.stop_study(study_id)
