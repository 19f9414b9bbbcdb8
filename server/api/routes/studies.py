from __future__ import annotations

from typing import Annotated

from autorl.client import models as wire
from fastapi import APIRouter, Query

from ..deps import StoreDep, SuggesterDep, run_lease

router = APIRouter(prefix="/studies", tags=["studies"])

Offset = Annotated[int, Query(ge=0)]
Limit = Annotated[int, Query(ge=1, le=1000)]


@router.post("", status_code=201, response_model=wire.Study)
def create_study(spec: wire.StudySpec, store: StoreDep, suggester: SuggesterDep) -> wire.Study:
    """Create a study. 409 if the name is taken, 422 if the definition is invalid."""
    study = store.create_study(spec)
    suggester.refresh_later(store, study.id)  # its first suggestions are ready before a lease
    return study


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
) -> wire.TrialPage:
    return store.list_trials(study_id, state=state, offset=offset, limit=limit)


@router.post("/{study_id}/suggest", response_model=wire.SuggestResponse)
async def suggest(
    study_id: int, body: wire.SuggestRequest, store: StoreDep, suggester: SuggesterDep
) -> wire.SuggestResponse:
    """Lease up to `count` trials to the worker; an empty list when there is nothing left."""
    trials = await run_lease(store.lease, study_id, body.worker_id, body.count, suggester)
    return wire.SuggestResponse(trials=trials)


@router.post("/{study_id}/stop", response_model=wire.Study)
def stop_study(study_id: int, store: StoreDep) -> wire.Study:
    return store.stop_study(study_id)
