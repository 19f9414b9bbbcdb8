"""The one place where domain errors become HTTP responses: {"detail": message, "code": code}."""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from ..errors import (
    AutorlError,
    ConflictError,
    InvalidArgumentError,
    NotFoundError,
    PayloadTooLargeError,
    SchemaOutdatedError,
    UnauthorizedError,
    UnavailableError,
)

log = logging.getLogger(__name__)

STATUS = {
    NotFoundError: 404,
    ConflictError: 409,
    InvalidArgumentError: 422,
    PayloadTooLargeError: 413,
    UnauthorizedError: 401,
    UnavailableError: 503,
    SchemaOutdatedError: 503,
}


def _body(code: str, message: str, **extra: object) -> dict[str, object]:
    return {"detail": message, "code": code, **extra}


async def _domain_error(_req: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, AutorlError)
    status = next((v for k, v in STATUS.items() if isinstance(exc, k)), 400)
    headers = {"WWW-Authenticate": "Bearer"} if status == 401 else None
    if status == 503:
        headers = {"Retry-After": "1"}
    return JSONResponse(_body(exc.code, exc.message), status_code=status, headers=headers)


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


async def _unexpected(_req: Request, exc: Exception) -> JSONResponse:
    log.exception("unexpected error", exc_info=exc)
    return JSONResponse(_body("internal", "internal server error; see the server log"), 500)


def install(app: FastAPI) -> None:
    app.add_exception_handler(AutorlError, _domain_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(Exception, _unexpected)
