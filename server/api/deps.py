"""Typed dependencies: the store, the settings, and the bearer-token check."""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from ..config import Settings
from ..errors import UnauthorizedError
from ..store import Store
from ..suggestions import Suggester


def get_store(request: Request) -> Store:
    return request.app.state.store


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_suggester(request: Request) -> Suggester:
    return request.app.state.suggester


StoreDep = Annotated[Store, Depends(get_store)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
SuggesterDep = Annotated[Suggester, Depends(get_suggester)]

_bearer = HTTPBearer(auto_error=False, description="AUTORL_TOKEN, when the server has one")


def require_token(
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
