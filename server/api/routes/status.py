from __future__ import annotations

import time

from autorl.client import models as wire
from fastapi import APIRouter, Request

from ... import __version__
from ..deps import SettingsDep, StoreDep, SuggesterDep
from ..errors import responses

router = APIRouter(tags=["status"])
health_router = APIRouter(tags=["status"], responses=responses(413))


@health_router.get("/healthz")
def healthz() -> dict[str, str]:
    """Liveness; no auth."""
    return {"status": "ok"}


@router.get("/status", response_model=wire.Status)
def status(
    request: Request, store: StoreDep, settings: SettingsDep, suggester: SuggesterDep
) -> wire.Status:
    """Version, backend, uptime, studies, recent workers, throughput and suggestion figures."""
    return wire.Status(
        version=__version__,
        database=store.db.backend,
        uptime_seconds=time.monotonic() - request.app.state.started,
        **store.status(worker_seen_seconds=settings.worker_seen_seconds),
        **suggester.figures(),
    )
