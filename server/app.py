"""The ASGI application. `create_app()` is the factory for `uvicorn --factory`:

    uvicorn --factory autorl.server.app:create_app --workers 4

Settings come from AUTORL_* variables (or are passed in by `autorl server`).
"""

from __future__ import annotations

import gc
import logging
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import APIRouter, Depends, FastAPI

from . import __version__, http
from .api import errors
from .api.deps import require_token
from .api.limits import BodyLimitMiddleware
from .api.routes import activity, status, studies, study_files, trials, work
from .api.site import SiteGuardMiddleware
from .config import Settings
from .db import Database, DatabaseClock, ensure_schema
from .metrics import Metrics, MetricsMiddleware
from .store import Store
from .suggestions import Suggester, one_blas_thread
from .ui import install as install_ui

log = logging.getLogger(__name__)
API_PREFIX = "/api/v1"


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    one_blas_thread()
    # For the connections of this process (when served with server/http.py's protocol).
    http.configure(
        http.Limits(
            header_timeout_s=settings.header_timeout_s,
            max_header_bytes=settings.max_header_bytes,
            max_connections=settings.max_connections,
        )
    )
    db = Database(
        settings.database_url,
        pool_size=settings.db_pool_size,
        connect_timeout=settings.db_connect_timeout_s,
        statement_timeout=settings.db_statement_timeout_s,
        pool_timeout=settings.db_pool_timeout_s,
    )
    # Fail at start, not on the first request, when the schema is outdated.
    ensure_schema(db, auto_upgrade=settings.auto_upgrade)

    suggester = Suggester(
        processes=settings.suggestion_processes, timeout_s=settings.designer_timeout_s
    )

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        suggester.warm_up()
        # What start-up made (modules, the app, the designers' imports) lives as long as the
        # server: out of the collector's sight, a full collection has a tenth of the heap to
        # walk. Those pauses stop every request: the longest went from 139 ms to 59 ms under
        # 100 workers (bench/scale.py), the write p99 with it.
        if gc.get_freeze_count() == 0:  # once per process (tests start many apps in one)
            gc.collect()
            gc.freeze()
        yield
        suggester.close()
        db.dispose()

    app = FastAPI(
        title="autorl",
        version=__version__,
        summary="Evolving rewards for reinforcement learning: a GP-bandit study service",
        lifespan=lifespan,
        # The docs pages come from server/ui with local assets (a CDN is not there offline).
        docs_url=None,
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.store = Store(
        db,
        lease_seconds=settings.lease_seconds,
        max_attempts=settings.max_attempts,
        clock=DatabaseClock(db),  # every server on the database judges leases by one clock
    )
    app.state.suggester = suggester
    store = app.state.store
    # Trials completed as copies of another's training (server/reuse.py) are results too.
    store.outcome_listeners.append(lambda study_id: suggester.refresh_later(store, study_id))
    app.state.started = time.monotonic()
    app.state.metrics = metrics = Metrics()
    metrics.attach(app.state.store, suggester, worker_seen_seconds=settings.worker_seen_seconds)

    def limit_for(method: str, path: str) -> int:
        if method == "PUT" and path.endswith("/artifact"):
            return settings.max_artifact_bytes
        if method == "PUT" and path.endswith("/checkpoint"):
            return settings.max_checkpoint_bytes
        if method == "POST" and path == f"{API_PREFIX}/studies/import":
            return settings.max_import_bytes
        return settings.max_body_bytes

    app.add_middleware(BodyLimitMiddleware, limit_for=limit_for, timeout_s=settings.body_timeout_s)
    errors.install(app)
    # Before anything else reads the request: a page of another site gets nothing from it.
    app.add_middleware(SiteGuardMiddleware, names=settings.host_names())
    app.add_middleware(MetricsMiddleware, metrics=metrics)  # outermost: sees every answer
    # Every API call can meet these, whatever the route (see api/errors.py).
    api = APIRouter(
        prefix=API_PREFIX,
        dependencies=[Depends(require_token)],
        responses=errors.responses(401, 403, 413, 415, 503),
    )
    # The workers' routes first: a request is matched against the routes in order.
    for module in (work, trials, studies, study_files, status, activity):
        api.include_router(module.router)
    app.include_router(status.health_router)
    app.include_router(status.metrics_router)
    app.include_router(api)
    install_ui(app)
    return app
