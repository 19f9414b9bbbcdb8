"""Typed dependencies: the store, the settings, and the bearer-token check."""

from __future__ import annotations

import secrets
from collections.abc import Callable
from functools import partial
from typing import Annotated, Any, TypeVar

import anyio
import anyio.to_thread
from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from ..config import Settings
from ..errors import UnauthorizedError
from ..store import Store
from ..suggestions import Suggester

# The dependencies are `async def` although nothing in them waits: FastAPI runs a plain `def`
# dependency in the thread pool, a hop per dependency per request (four on most routes) that
# cost more than the heartbeat's own database work under a hundred workers.


async def get_store(request: Request) -> Store:
    return request.app.state.store


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_suggester(request: Request) -> Suggester:
    return request.app.state.suggester


T = TypeVar("T")
# Leases may wait for a suggestion (never under a lock, but for tens of milliseconds when none
# was ready): they get threads of their own, so that however many workers ask at once, the
# default pool keeps threads for heartbeats, measurements and completions.
LEASE_THREADS = 16
_lease_limiter: anyio.CapacityLimiter | None = None


async def run_lease(fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    global _lease_limiter
    if _lease_limiter is None:  # made on first use: it belongs to the running event loop
        _lease_limiter = anyio.CapacityLimiter(LEASE_THREADS)
    return await anyio.to_thread.run_sync(partial(fn, *args, **kwargs), limiter=_lease_limiter)


StoreDep = Annotated[Store, Depends(get_store)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
SuggesterDep = Annotated[Suggester, Depends(get_suggester)]

_bearer = HTTPBearer(auto_error=False, description="AUTORL_TOKEN, when the server has one")


async def require_token(
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    if settings.token is None:
        return
    expected = settings.token.get_secret_value().encode()
    given = (credentials.credentials if credentials else "").encode()
    # compare_digest takes the same time wherever the first differing byte is.
    if not secrets.compare_digest(given, expected):
        raise UnauthorizedError("missing or wrong bearer token (Authorization: Bearer <token>)")
