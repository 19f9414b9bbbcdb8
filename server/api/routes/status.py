from __future__ import annotations

import time

import anyio
import anyio.to_thread
from fastapi import APIRouter, Depends, Request, Response

from autorl.client import models as wire

from ... import __version__
from ...errors import UnavailableError
from ...metrics import CONTENT_TYPE
from ..deps import SettingsDep, StoreDep, SuggesterDep, require_token
from ..errors import responses

router = APIRouter(tags=["status"])
health_router = APIRouter(tags=["status"], responses=responses(413))
metrics_router = APIRouter(
    tags=["status"], dependencies=[Depends(require_token)], responses=responses(413)
)


# How long /readyz waits for the database's answer, and the threads it may hold: its own, so
# that it answers (503) while every other thread waits on a database that does not.
READY_TIMEOUT_S = 2.0
_ready_threads: anyio.CapacityLimiter | None = None


@health_router.get("/healthz")
async def healthz() -> dict[str, str]:
    """Liveness; no auth. Never touches the database nor waits for a thread: it answers while
    the process runs, whatever the database does (readiness is /readyz)."""
    return {"status": "ok"}


@health_router.get("/readyz", responses=responses(503))
async def readyz(store: StoreDep) -> dict[str, str]:
    """Readiness; no auth: the database answers a query within 2 s (503 otherwise)."""
    global _ready_threads
    if _ready_threads is None:  # made on first use: it belongs to the running event loop
        _ready_threads = anyio.CapacityLimiter(2)
    with anyio.move_on_after(READY_TIMEOUT_S) as scope:
        await anyio.to_thread.run_sync(
            store.db.ping, limiter=_ready_threads, abandon_on_cancel=True
        )
    if scope.cancelled_caught:
        raise UnavailableError(f"the database did not answer within {READY_TIMEOUT_S:g} s")
    return {"status": "ready"}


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
