from __future__ import annotations

from datetime import datetime, timezone
from typing import Annotated

from autorl.client import models as wire
from fastapi import APIRouter, Query
from fastapi.concurrency import run_in_threadpool

from ...errors import InvalidArgumentError
from ..deps import StoreDep, SuggesterDep

router = APIRouter(prefix="/studies", tags=["studies"])

Offset = Annotated[int, Query(ge=0)]
Limit = Annotated[int, Query(ge=1, le=1000)]


@router.post("", status_code=201, response_model=wire.Study)
def create_study(spec: wire.StudySpec, store: StoreDep) -> wire.Study:
    """Create a study. 409 if the name is taken, 422 if the definition is invalid."""
    return store.create_study(spec)


@router.get("", response_model=wire.StudyPage)
def list_studies(store: StoreDep, offset: Offset = 0, limit: Limit = 100) -> wire.StudyPage:
    return store.list_studies(offset=offset, limit=limit)


@router.get("/{study_id}", response_model=wire.Study)
def get_study(study_id: int, store: StoreDep) -> wire.Study:
    return store.get_study(study_id)


@router.post("/{study_id}/trials", status_code=201, response_model=wire.Trial)
def add_trial(study_id: int, body: wire.TrialCreate, store: StoreDep) -> wire.Trial:
    """Add a trial with given parameters (a seed trial); it is handed out before suggestions."""
    return store.add_trial(study_id, body.parameters)


@router.get("/{study_id}/trials", response_model=wire.TrialPage)
def list_trials(
    study_id: int,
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
        raise InvalidArgumentError("give either state or updated_since, not both")
    since = updated_since if updated_since.tzinfo else updated_since.replace(tzinfo=timezone.utc)
    return store.trials_changed_since(study_id, since, offset=offset, limit=limit)


@router.get("/{study_id}/measurements", response_model=wire.MeasurementPage)
def list_measurements(
    study_id: int,
    store: StoreDep,
    after_id: Annotated[int, Query(ge=0, description="the previous page's last_id")] = 0,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
) -> wire.MeasurementPage:
    """The learning-curve points of every trial of the study, in id order, from `after_id` on.

    A trial that starts a new attempt loses its earlier points (its `attempt` goes up)."""
    return store.study_measurements(study_id, after_id=after_id, limit=limit)


@router.post("/{study_id}/suggest", response_model=wire.SuggestResponse)
async def suggest(
    study_id: int, body: wire.SuggestRequest, store: StoreDep, suggester: SuggesterDep
) -> wire.SuggestResponse:
    """Lease up to `count` trials to the worker; an empty list when there is nothing left."""
    trials = await run_in_threadpool(store.lease, study_id, body.worker_id, body.count, suggester)
    return wire.SuggestResponse(trials=trials)


@router.post("/{study_id}/stop", response_model=wire.Study)
def stop_study(study_id: int, store: StoreDep) -> wire.Study:
    return store.stop_study(study_id)
