"""The SDK's exception tree.

AutorlClientError
├── WrongServer            the URL is no autorl server's base (no http(s)://, or it answers 404
│                          where an autorl server answers): fix the URL; never retried
├── ServerUnavailable      the server could not be reached (after retries)
├── UnexpectedResponse     the server said yes, in a body that does not fit the wire models
├── DigestMismatch         an artifact's bytes are not those whose SHA-256 was stored
└── APIError               the server answered with an error status
    ├── Invalid            400/403/413/415/422: the request is wrong; fix it
    │   ├── PayloadTooLarge 413
    │   └── Forbidden      403: the server does not answer to this name, or to this page
    ├── Unauthorized       401
    ├── NotFound           404 (also a KeyError)
    ├── Conflict           409: contradicts the stored state (e.g. a lost lease)
    └── ServerError        5xx
"""

from __future__ import annotations

from pydantic import ValidationError


class AutorlClientError(Exception):
    pass


class ServerUnavailable(AutorlClientError):
    pass


class WrongServer(AutorlClientError, ValueError):
    """The client's URL cannot be an autorl server's base: it has no http:// or https://, or
    what answers there is not autorl (a 404 for the API's routes and for /healthz, as when the
    URL ends in /api/v1). Unlike ServerUnavailable, waiting does not help."""


class UnexpectedResponse(AutorlClientError):
    """A success status whose body does not parse into the wire models (bad data stored by an
    older server, a newer or broken server). The call itself was accepted: do not repeat it
    blindly. `payload` is the decoded JSON (None if the body is not JSON), for callers that can
    use part of it; `reason` says which field did not fit."""

    def __init__(self, message: str, reason: str, payload: object) -> None:
        super().__init__(message)
        self.reason = reason
        self.payload = payload

    @staticmethod
    def describe(exc: ValidationError) -> str:
        """The first problem of a pydantic error, in one line: where, what, and what came."""
        errors = exc.errors()
        first = errors[0]
        loc, msg = first["loc"], first["msg"]
        # A value that fits no member of a union gets one error per member, each at its
        # location plus the member's name: say it once, at the value's own location.
        members = [e for e in errors if e["loc"][:-1] == loc[:-1] and e["input"] == first["input"]]
        if len(members) > 1 and len(loc) > 1:
            loc, msg = loc[:-1], "fits none of the types it may have"
        where = ".".join(map(str, loc)) or "body"
        return f"{where}: {msg} (got {first.get('input')!r:.80})"


class DigestMismatch(AutorlClientError):
    """A downloaded (or stored) artifact whose SHA-256 is not the one recorded at upload: it
    was changed or cut short on the way or at rest. Never load it."""


class APIError(AutorlClientError):
    def __init__(self, status_code: int, message: str, code: str | None = None) -> None:
        super().__init__(f"{status_code}: {message}")
        self.status_code = status_code
        self.message = message
        self.code = code


class Invalid(APIError, ValueError):
    pass


class PayloadTooLarge(Invalid):
    pass


class Forbidden(Invalid):
    """The server refused the request for where it came from: a Host name it does not answer
    to (add it with `autorl server --allowed-host`), or a page of another origin."""


class Unauthorized(APIError):
    pass


class NotFound(APIError, KeyError):
    def __str__(self) -> str:
        return Exception.__str__(self)


class Conflict(APIError):
    pass


class ServerError(APIError):
    pass


def error_for(status_code: int, message: str, code: str | None) -> APIError:
    cls: type[APIError]
    if status_code == 401:
        cls = Unauthorized
    elif status_code == 404:
        cls = NotFound
    elif status_code == 409:
        cls = Conflict
    elif status_code == 413:
        cls = PayloadTooLarge
    elif status_code == 403:
        cls = Forbidden
    elif 400 <= status_code < 500:
        cls = Invalid
    else:
        cls = ServerError
    return cls(status_code, message, code)
