"""Read-only views of what the service is doing, for the dashboard and for scripts that watch."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from autorl.client import models as wire

from ..deps import SettingsDep, StoreDep
from ..errors import responses
from ..strict_json import StrictJSONRoute

router = APIRouter(tags=["activity"], route_class=StrictJSONRoute)


@router.get("/workers", response_model=wire.WorkerList, responses=responses(422))
def list_workers(
    store: StoreDep,
    settings: SettingsDep,
    seen_seconds: Annotated[
        float | None,
        Query(gt=0, le=365 * 86400, description="seen within; default the server's setting"),
    ] = None,
) -> wire.WorkerList:
    """Workers seen recently: what each runs, its completions, its latest failed trial."""
    return store.workers_summary(seen_seconds=seen_seconds or settings.worker_seen_seconds)


@router.get("/throughput", response_model=wire.Throughput, responses=responses(422))
def throughput(
    store: StoreDep,
    window_seconds: Annotated[float, Query(gt=0, le=30 * 86400)] = 3600.0,
) -> wire.Throughput:
    """Trials finished per hour for every study, over the last `window_seconds`."""
    return store.throughput(window_seconds=window_seconds)
