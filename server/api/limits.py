"""Request-body limits, enforced while the body streams in (a lying or absent Content-Length
cannot get past them): a size, and a deadline for the whole body, so that a client that trickles
a body holds its connection and its task seconds, not for good."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import anyio
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .errors import send_error


class BodyTooLarge(Exception):
    pass


class BodyTooSlow(Exception):
    pass


# A body may take `timeout_s`, plus this long per byte of the route's size limit (a minimum
# rate that an honest uploader of a large policy over a slow link still reaches).
SECONDS_PER_MIB = 1.0


class BodyLimitMiddleware:
    def __init__(
        self,
        app: ASGIApp,
        *,
        limit_for: Callable[[str, str], int],
        timeout_s: float = math.inf,
    ) -> None:
        self.app = app
        self.limit_for = limit_for
        self.timeout_s = timeout_s

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.limit_for(scope["method"], scope["path"])
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > limit:
            await _reject(send, limit)
            return
        seen = 0
        started = False
        whole = False  # after the body, receive() waits for a disconnect: no deadline then
        start = time.monotonic()
        deadline = start + self.timeout_s + SECONDS_PER_MIB * limit / 2**20

        async def limited_receive() -> Message:
            nonlocal seen, whole
            if whole:
                return await receive()
            with anyio.move_on_after(deadline - time.monotonic()) as waited:
                message = await receive()
            if waited.cancelled_caught:
                raise BodyTooSlow
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                whole = not message.get("more_body", False)
                if seen > limit:
                    raise BodyTooLarge
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except BodyTooLarge:
            if not started:
                await _reject(send, limit)
        except BodyTooSlow:
            if not started:
                message = f"the request body did not arrive within {deadline - start:.0f} s"
                await send_error(send, 408, "timeout", message, close=True)


async def _reject(send: Send, limit: int) -> None:
    message = f"request body exceeds the limit of {limit} bytes"
    await send_error(send, 413, "too_large", message, close=True)
