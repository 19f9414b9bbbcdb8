"""Strict JSON request bodies: what Python's json module accepts beyond the JSON standard never
gets in.

`json.loads` takes `NaN`, `Infinity` and `-Infinity`, turns `1e999` into infinity and keeps lone
UTF-16 surrogates in strings; any of them, once stored, breaks PostgreSQL, the SDK's models or
the workers. `StrictJSONRoute` parses every JSON body once more, strictly, before FastAPI does,
and answers a 422 naming each offending field, so nothing non-finite is ever stored.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Coroutine
from email.message import Message
from typing import Any

from fastapi import Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.routing import APIRoute

from ..errors import UnsupportedMediaTypeError

# Deeper bodies are refused: json and pydantic recurse, and no request of this API nests deep.
MAX_DEPTH = 64
# Bodies above this are parsed and checked on a worker thread, not on the event loop: a 1 MiB
# body took 151 ms to check, during which no other request of the process was read or
# answered (32 clients posting such bodies pushed /healthz to 3.5 s). Below it the hop to a
# thread costs more than the check.
OFFLOAD_BYTES = 32 * 1024
_MAX_REPORTED = 10


class _NonFinite:
    def __init__(self, text: str) -> None:
        self.text = text


def _constant(text: str) -> _NonFinite:
    return _NonFinite(text)


def _float(text: str) -> float | _NonFinite:
    value = float(text)
    return value if math.isfinite(value) else _NonFinite(text)


def _is_json(request: Request) -> bool:
    """FastAPI's own rule for parsing a body as JSON (strict content type)."""
    content_type = request.headers.get("content-type")
    if not content_type:
        return False
    message = Message()
    message["content-type"] = content_type
    subtype = message.get_content_subtype()
    return message.get_content_maintype() == "application" and (
        subtype == "json" or subtype.endswith("+json")
    )


def _error(loc: tuple[str | int, ...], kind: str, msg: str) -> dict[str, Any]:
    return {"type": kind, "loc": ("body", *loc), "msg": msg, "input": None}


def _bad_string(value: str) -> bool:
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:  # a lone surrogate, e.g. "\ud800"
        return True
    return False


def problems(document: Any) -> list[dict[str, Any]]:
    """The non-finite numbers, unencodable strings and too-deep nesting in a parsed document."""
    found: list[dict[str, Any]] = []
    stack: list[tuple[tuple[str | int, ...], Any]] = [((), document)]
    while stack and len(found) < _MAX_REPORTED:
        loc, value = stack.pop()
        if len(loc) > MAX_DEPTH:
            found.append(_error(loc, "too_deep", f"nested deeper than {MAX_DEPTH} levels"))
        elif isinstance(value, _NonFinite):
            hint = " (report a diverged run with infeasible_reason)" if "metrics" in loc else ""
            found.append(
                _error(
                    loc,
                    "finite_number",
                    f"{value.text} is not a finite number; JSON numbers must be finite{hint}",
                )
            )
        elif isinstance(value, str) and _bad_string(value):
            found.append(_error(loc, "string_unicode", "holds a lone UTF-16 surrogate"))
        elif isinstance(value, dict):
            for key, item in value.items():
                if _bad_string(key):
                    found.append(_error(loc, "string_unicode", "a key holds a lone surrogate"))
                stack.append(((*loc, key), item))
        elif isinstance(value, list):
            stack.extend(((*loc, i), item) for i, item in enumerate(value))
    return sorted(found, key=lambda e: [str(p) for p in e["loc"]])


def check_body(body: bytes) -> Any:
    """The parsed document; RequestValidationError unless `body` is standard JSON with finite
    numbers (then it equals what json.loads makes of it)."""
    try:
        document = json.loads(body, parse_constant=_constant, parse_float=_float)
    except json.JSONDecodeError as exc:
        raise RequestValidationError(
            [
                _error(
                    (),
                    "json_invalid",
                    f"invalid JSON at line {exc.lineno} col {exc.colno}: {exc.msg}",
                )
            ]
        ) from exc
    except (ValueError, RecursionError) as exc:  # e.g. an integer of more than 4300 digits
        raise RequestValidationError([_error((), "json_invalid", f"invalid JSON: {exc}")]) from exc
    found = problems(document)
    if found:
        raise RequestValidationError(found)
    return document


class StrictJSONRoute(APIRoute):
    """An APIRoute that refuses non-standard JSON bodies with a 422 before FastAPI parses them."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def strict_handler(request: Request) -> Response:
            if self.body_field is not None:
                body = await request.body()  # cached: the handler reads it again for free
                if body and not _is_json(request):
                    # A page of another site can send text/plain without asking first (CORS);
                    # JSON it must ask for, and this server never says yes.
                    raise UnsupportedMediaTypeError(
                        "send the body as JSON, with Content-Type: application/json"
                    )
                if len(body) > OFFLOAD_BYTES:
                    # FastAPI takes the parsed body from Starlette's cache of request.json(), so
                    # a large body is parsed once, here, off the event loop.
                    request._json = await run_in_threadpool(check_body, body)
                elif body:
                    check_body(body)
            return await handler(request)

        return strict_handler
