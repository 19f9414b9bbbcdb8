"""The service's own errors. Each maps to one HTTP status in exactly one place (api/errors.py).

They subclass built-ins where one fits (as OSS Vizier does: NotFoundError is a KeyError), so a
caller of the store can catch either.
"""

from __future__ import annotations


class AutorlError(Exception):
    """Base of every error the service raises on purpose."""

    code = "error"

    @property
    def message(self) -> str:
        return str(self.args[0]) if self.args else self.code


class NotFoundError(AutorlError, KeyError):
    code = "not_found"

    def __str__(self) -> str:  # KeyError would quote the message
        return self.message


class ConflictError(AutorlError):
    """The request is valid but contradicts the stored state (a taken name, a lost lease)."""

    code = "conflict"


class InvalidArgumentError(AutorlError, ValueError):
    """A request that does not fit the study. `loc` names the field (as a 422's `errors` do,
    e.g. ("body", "metrics")); empty when no one field is to blame."""

    code = "invalid"

    def __init__(
        self, message: str, *, loc: tuple[str | int, ...] = (), kind: str = "value_error"
    ) -> None:
        super().__init__(message)
        self.loc = loc
        self.kind = kind


class PayloadTooLargeError(AutorlError):
    code = "too_large"


class UnsupportedMediaTypeError(AutorlError):
    """A body in a format the operation does not take (JSON operations take JSON only)."""

    code = "unsupported_media_type"


class UnauthorizedError(AutorlError):
    code = "unauthorized"


class UnavailableError(AutorlError):
    """The database is unreachable or busy past its timeout; safe for the client to retry."""

    code = "unavailable"


class SchemaOutdatedError(AutorlError):
    code = "schema_outdated"


class DatabaseURLError(AutorlError, ValueError):
    """A database URL this service cannot use: not SQLite or PostgreSQL, an in-memory SQLite,
    or (for a command that only reads) a SQLite file that does not exist. Raised at start-up,
    never by a request."""

    code = "invalid"
