"""The autorl Python SDK: `Client(url, token=...)`, typed models, and the exception tree."""

from . import models
from ._client import Client, walk_pages
from ._errors import (
    APIError,
    AutorlClientError,
    Conflict,
    DigestMismatch,
    Forbidden,
    Invalid,
    NotFound,
    PayloadTooLarge,
    ServerError,
    ServerUnavailable,
    Unauthorized,
    UnexpectedResponse,
    WrongServer,
)

__all__ = [
    "APIError",
    "AutorlClientError",
    "Client",
    "Conflict",
    "DigestMismatch",
    "Forbidden",
    "Invalid",
    "NotFound",
    "PayloadTooLarge",
    "ServerError",
    "ServerUnavailable",
    "Unauthorized",
    "UnexpectedResponse",
    "WrongServer",
    "models",
    "walk_pages",
]
