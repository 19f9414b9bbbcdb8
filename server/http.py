"""uvicorn's HTTP protocol with the limits it lacks: a deadline for each request's head, a cap
on the head's size, and a cap on open connections.

uvicorn closes a connection that stays idle between requests (timeout_keep_alive), but one
that sends a byte now and then, or a head that never ends, it keeps for good: 3000 unfinished
heads were all still open after 45 s, and 1100 of them used up the open-files limit so that
/healthz failed (issue 18). Here a request's head must be whole within `header_timeout_s` of
the connection opening (or of the previous answer), and within `max_header_bytes`; past
`max_connections` a new connection gets a 503 and is closed. The body's own deadline is an
ASGI matter (api/limits.py).

`autorl server` uses it; with uvicorn itself: `--http autorl.server.http:GuardedHTTP`. The
limits come from the settings the app was made with (`configure`, called by create_app).
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Any

from uvicorn.protocols.http.auto import AutoHTTPProtocol


@dataclass(frozen=True)
class Limits:
    header_timeout_s: float = 10.0
    max_header_bytes: int = 64 * 1024
    max_connections: int = 1000


_limits = Limits()


def configure(limits: Limits) -> None:
    """The limits every connection of this process gets from now on."""
    global _limits
    _limits = limits


def _answer(status: int, reason: str, text: str) -> bytes:
    body = text.encode()
    return (
        f"HTTP/1.1 {status} {reason}\r\ncontent-type: text/plain; charset=utf-8\r\n"
        f"content-length: {len(body)}\r\nconnection: close\r\n\r\n"
    ).encode() + body


class GuardedHTTP(AutoHTTPProtocol):  # type: ignore[misc,valid-type]
    """uvicorn's protocol (httptools, or h11 without it) with the limits above. It watches
    only what both keep: the request in progress (`cycle`) and the calls that start and end
    one; a new cycle appearing after data arrived means the head was whole."""

    def __init__(self, *args: Any, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self._limits = _limits
        self._head_timer: asyncio.TimerHandle | None = None
        self._head_bytes = 0

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        if len(self.connections) > self._limits.max_connections:
            transport.write(_answer(503, "Service Unavailable", "too many connections"))
            transport.close()
            return
        self._await_head()

    def data_received(self, data: bytes) -> None:
        before = self.cycle
        waiting = self._head_timer is not None
        super().data_received(data)
        if not waiting:
            return
        if self.cycle is not before:  # a head arrived whole: its request is on its way
            self._stop_waiting()
            return
        self._head_bytes += len(data)
        if self._head_bytes > self._limits.max_header_bytes:
            self._refuse(431, "Request Header Fields Too Large", "the request head is too large")

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing() and (self.cycle is None or self.cycle.response_complete):
            self._await_head()  # kept alive: the next head has its own deadline

    def connection_lost(self, exc: Exception | None) -> None:
        self._stop_waiting()
        super().connection_lost(exc)

    def _await_head(self) -> None:
        self._stop_waiting()
        self._head_bytes = 0
        self._head_timer = self.loop.call_later(self._limits.header_timeout_s, self._head_late)

    def _stop_waiting(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _head_late(self) -> None:
        self._head_timer = None
        in_progress = self.cycle is not None and not self.cycle.response_complete
        if not in_progress:
            self._refuse(408, "Request Timeout", "the request head did not arrive in time")

    def _refuse(self, status: int, reason: str, text: str) -> None:
        self._stop_waiting()
        if not self.transport.is_closing():
            self.transport.write(_answer(status, reason, text))
            self.transport.close()
