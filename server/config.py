"""Server settings: one pydantic-settings class, read from `AUTORL_*` variables and CLI flags."""

from __future__ import annotations

import ipaddress
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import annotated_types
from pydantic import Field, SecretStr, ValidationError, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_PORT = 8765
DEFAULT_DB_FILE = "autorl.db"


def sqlite_url(path: str | Path) -> str:
    return f"sqlite:///{Path(path).resolve()}"


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="AUTORL_", extra="ignore")

    database_url: str = Field(default_factory=lambda: sqlite_url(DEFAULT_DB_FILE))
    host: str = "127.0.0.1"
    port: int = Field(default=DEFAULT_PORT, ge=1, le=65535)
    token: SecretStr | None = None
    insecure: bool = False
    lease_seconds: float = Field(default=300.0, gt=0)
    max_attempts: int = Field(default=3, ge=1)
    max_body_bytes: int = Field(default=1 << 20, gt=0)
    max_artifact_bytes: int = Field(default=256 << 20, gt=0)
    worker_seen_seconds: float = Field(default=600.0, gt=0)
    auto_upgrade: bool = True
    # Child processes that run the GP designers (0: in the server's own threads).
    suggestion_processes: int = Field(default=1, ge=0, le=1)

    @field_validator("token")
    @classmethod
    def _token_strength(cls, v: SecretStr | None) -> SecretStr | None:
        if v is None or v.get_secret_value() == "":
            return None
        if len(v.get_secret_value()) < 16:
            raise ValueError("the token must be at least 16 characters long")
        return v

    @property
    def backend(self) -> str:
        return self.database_url.split(":", 1)[0].split("+", 1)[0]

    def check_exposure(self) -> None:
        """Refuse to serve a non-loopback address without a token, unless told `insecure`."""
        if self.token is not None or self.insecure or is_loopback(self.host):
            return
        raise ValueError(
            f"refusing to listen on {self.host} without a token: set AUTORL_TOKEN / --token, "
            "or pass --insecure if the network is trusted"
        )


# What a setting must be, by the kind of value it holds, for the one-line errors below.
_KINDS = {int: "an integer", float: "a number", bool: "true or false", str: "text"}
_SECRET = frozenset({"token"})  # never echoed back


def settings_error(exc: ValidationError, flags: Mapping[str, str]) -> str:
    """One line for a Settings that did not validate: each bad setting by the name it was given
    under (its flag when it came from `flags`, a field -> flag map of those given, else its
    AUTORL_ variable), what it must be, and what it got, e.g.
    `--port: must be 1..65535 (got 99999)`, `AUTORL_LEASE_SECONDS: must be a number > 0 (got
    'abc')`."""
    parts = []
    for err in exc.errors(include_url=False):
        field = str(err["loc"][0]) if err["loc"] else ""
        name = flags.get(field) or f"AUTORL_{field.upper()}"
        if err["type"] == "value_error":  # a validator's own words
            text = str(err["msg"]).removeprefix("Value error, ")
        else:
            text = _must_be(field)
        if field not in _SECRET and err["type"] != "value_error":
            text += f" (got {err['input']!r})"
        parts.append(f"{name}: {text}")
    return "; ".join(parts)


def _must_be(field: str) -> str:
    info = Settings.model_fields.get(field)
    if info is None:
        return "is not a valid setting"
    kind = next((v for k, v in _KINDS.items() if info.annotation is k), "valid")
    bounds: dict[str, Any] = {}
    for meta in info.metadata:
        for attr in ("ge", "gt", "le", "lt"):
            if isinstance(meta, getattr(annotated_types, attr.capitalize())):
                bounds[attr] = getattr(meta, attr)
    if "ge" in bounds and "le" in bounds:
        return f"must be {bounds['ge']}..{bounds['le']}"
    limits = [
        f"{op} {bounds[a]}"
        for a, op in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))
        if a in bounds
    ]
    return " ".join([f"must be {kind}", *limits])


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
