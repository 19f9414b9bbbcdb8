"""Real services for the tests: a PostgreSQL cluster and `autorl server` processes on free ports.

The helpers themselves live in the package (autorl.server.process, autorl.server.testing), where
`autorl run` and the benches use the same ones; this module names them for the tests.
"""

from __future__ import annotations

from contextlib import ExitStack
from functools import partial
from pathlib import Path
from typing import Any

import httpx
from anyio.from_thread import start_blocking_portal

from autorl.server.process import free_port, server_process, stop_process, wait_http
from autorl.server.testing import PostgresCluster

__all__ = [
    "ROOT",
    "InProcess",
    "PostgresCluster",
    "free_port",
    "server_process",
    "stop_process",
    "wait_http",
]

ROOT = Path(__file__).resolve().parents[1]


class InProcess:
    """The app in this process through httpx.ASGITransport (no socket, no server process), with
    a sync face like httpx.Client's: for the many request-validation cases, which need the
    real app and database but not a real server. The live-process tests keep what does."""

    def __init__(self, app: object, *, token: str | None = None, host: str = "127.0.0.1") -> None:
        self._stack = ExitStack()
        self._portal = self._stack.enter_context(start_blocking_portal())
        transport = httpx.ASGITransport(app=app)  # type: ignore[arg-type]
        self._client = httpx.AsyncClient(
            transport=transport,
            base_url=f"http://{host}/api/v1",
            headers={"Authorization": f"Bearer {token}"} if token else {},
        )

    def request(self, method: str, url: str, **kw: Any) -> httpx.Response:
        return self._portal.call(partial(self._client.request, method, url, **kw))

    def get(self, url: str, **kw: Any) -> httpx.Response:
        return self.request("GET", url, **kw)

    def post(self, url: str, **kw: Any) -> httpx.Response:
        return self.request("POST", url, **kw)

    def close(self) -> None:
        self._portal.call(self._client.aclose)
        self._stack.close()
