"""The one place where domain errors become HTTP responses: {"detail": message, "code": code}.

`responses(...)` publishes the same bodies in the OpenAPI schema, so the schema says what the
server really answers.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from autorl.client.models import ErrorBody, ValidationErrorBody

from ..errors import (
    AutorlError,
    ConflictError,
    InvalidArgumentError,
    NotFoundError,
    PayloadTooLargeError,
    SchemaOutdatedError,
    UnauthorizedError,
    UnavailableError,
    UnsupportedMediaTypeError,
)

log = logging.getLogger(__name__)

STATUS = {
    NotFoundError: 404,
    ConflictError: 409,
    InvalidArgumentError: 422,
    PayloadTooLargeError: 413,
    UnsupportedMediaTypeError: 415,
    UnauthorizedError: 401,
    UnavailableError: 503,
    SchemaOutdatedError: 503,
}


_WHEN = {
    401: "the bearer token is missing or wrong",
    403: "the Host names a site this server does not answer to, or a page of another origin "
    "asked for a change (see the README's security section)",
    404: "no such study or trial",
    409: "the request contradicts the stored state (a taken name, a lease held elsewhere, "
    "a stopped or full study, active trials)",
    413: "the request body is over the server's limit",
    415: "a JSON operation was sent a body that is not `Content-Type: application/json`",
    422: "the request is malformed; `detail` names each bad field",
    503: "the database is busy or unreachable, or its schema is outdated; nothing was done, "
    "retry (see Retry-After)",
}


def responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI entries for these error statuses, with the body each really has."""
    return {
        s: {"model": ValidationErrorBody if s == 422 else ErrorBody, "description": _WHEN[s]}
        for s in statuses
    }


def _body(code: str, message: str, **extra: object) -> dict[str, object]:
    return {"detail": message, "code": code, **extra}


async def send_error(
    send: Send,
    status: int,
    code: str,
    message: str,
    *,
    close: bool = False,
    headers: Sequence[tuple[bytes, bytes]] = (),
) -> None:
    """The same error body, sent by a middleware that answers before any route does (a body over
    the limit, a refused site, a body that never came). `close`: end the connection after it
    (the rest of the request body is not read)."""
    body = json.dumps(_body(code, message)).encode()
    raw = [(b"content-type", b"application/json"), *headers]
    if close:
        raw.append((b"connection", b"close"))
    await send({"type": "http.response.start", "status": status, "headers": raw})
    await send({"type": "http.response.body", "body": body})


async def _domain_error(_req: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, AutorlError)
    status = next((v for k, v in STATUS.items() if isinstance(exc, k)), 400)
    headers = {"WWW-Authenticate": "Bearer"} if status == 401 else None
    if status == 503:
        headers = {"Retry-After": "1"}
    extra = {}
    if isinstance(exc, InvalidArgumentError):  # every 422 lists its bad fields, as FastAPI's do
        extra["errors"] = [{"loc": list(exc.loc), "msg": exc.message, "type": exc.kind}]
    return JSONResponse(_body(exc.code, exc.message, **extra), status_code=status, headers=headers)


def _where(loc: tuple[object, ...]) -> str:
    parts = [str(p) for p in loc if p not in ("body", "query", "path")]
    return ".".join(parts) or "request"


async def _validation_error(_req: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = exc.errors()
    lines = [f"{_where(tuple(e.get('loc', ())))}: {e.get('msg', 'invalid')}" for e in errors]
    safe = [
        {"loc": list(e.get("loc", ())), "msg": e.get("msg"), "type": e.get("type")} for e in errors
    ]
    return JSONResponse(_body("invalid", "; ".join(lines), errors=safe), status_code=422)


async def _http_error(_req: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    code = {404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "http_error")
    return JSONResponse(
        _body(code, str(exc.detail)), status_code=exc.status_code, headers=exc.headers
    )


class UnexpectedErrorMiddleware:
    """Answers an unexpected exception with a JSON 500 and keeps the connection usable.

    Starlette's own handler for `Exception` re-raises after answering, and uvicorn then drops
    the keep-alive connection without `Connection: close`, so a client's next request on it
    fails with a reset. Here the exception ends with the answer. It must sit outside
    BodyLimitMiddleware, which turns its own exception into a 413.
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def tracking_send(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, receive, tracking_send)
        except Exception:
            if started:  # too late for an answer; uvicorn closes the connection
                raise
            log.exception("unexpected error in %s %s", scope["method"], scope["path"])
            body = _body("internal", "internal server error; see the server log")
            await JSONResponse(body, status_code=500)(scope, receive, send)


def install(app: FastAPI) -> None:
    """Map errors to answers; call after adding the other middleware (this one goes outside)."""
    app.add_exception_handler(AutorlError, _domain_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_middleware(UnexpectedErrorMiddleware)
