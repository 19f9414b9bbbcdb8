from __future__ import annotations

import time

from fastapi import APIRouter, Depends, Request, Response

from autorl.client import models as wire

from ... import __version__
from ...metrics import CONTENT_TYPE
from ..deps import SettingsDep, StoreDep, SuggesterDep, require_token
from ..errors import responses

router = APIRouter(tags=["status"])
health_router = APIRouter(tags=["status"], responses=responses(413))
metrics_router = APIRouter(
    tags=["status"], dependencies=[Depends(require_token)], responses=responses(413)
)


@health_router.get("/healthz")
def healthz() -> dict[str, str]:
    """Liveness; no auth."""
    return {"status": "ok"}


@metrics_router.get(
    "/metrics",
    response_class=Response,
    responses={
        200: {"content": {CONTENT_TYPE: {"schema": {"type": "string"}}}},
        **responses(401),
    },
)
def metrics(request: Request) -> Response:
    """Prometheus metrics (text exposition format); the bearer token when the server has one."""
    return Response(request.app.state.metrics.render(), media_type=CONTENT_TYPE)


@router.get("/status", response_model=wire.Status)
def status(
    request: Request, store: StoreDep, settings: SettingsDep, suggester: SuggesterDep
) -> wire.Status:
    """Version, backend, uptime, studies, recent workers, throughput and suggestion figures."""
    return wire.Status(
        version=__version__,
        database=store.db.backend,
        uptime_seconds=time.monotonic() - request.app.state.started,
        **dict(store.status(worker_seen_seconds=settings.worker_seen_seconds)),
        **suggester.figures(),
    )
