"""Server settings: one pydantic-settings class, read from `AUTORL_*` variables and CLI flags."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any

import annotated_types
from pydantic import Field, SecretStr, ValidationError, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from .process import is_loopback

DEFAULT_PORT = 8765
DEFAULT_DB_FILE = "autorl.db"
# The names a server bound to loopback answers to (the Host header), whatever else is allowed.
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")
WILDCARD_HOSTS = ("0.0.0.0", "::", "")


def sqlite_url(path: str | Path) -> str:
    return f"sqlite:///{Path(path).resolve()}"


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="AUTORL_", extra="ignore")

    database_url: str = Field(default_factory=lambda: sqlite_url(DEFAULT_DB_FILE))
    host: str = "127.0.0.1"
    port: int = Field(default=DEFAULT_PORT, ge=1, le=65535)
    token: SecretStr | None = None
    # A file holding the token (its trailing newline is dropped): keeps it out of the process
    # list, where `--token` puts it for every local user to read.
    token_file: Path | None = None
    insecure: bool = False
    # Host names (the Host header) the server answers to besides the loopback names and the
    # address it listens on; "*": any. AUTORL_ALLOWED_HOSTS is a comma-separated list.
    allowed_hosts: Annotated[list[str], NoDecode] = Field(default_factory=list)
    lease_seconds: float = Field(default=300.0, gt=0)
    max_attempts: int = Field(default=3, ge=1)
    max_body_bytes: int = Field(default=1 << 20, gt=0)
    max_artifact_bytes: int = Field(default=256 << 20, gt=0)
    # A checkpoint upload (worker/checkpoints.py); one with a large replay buffer may need more.
    max_checkpoint_bytes: int = Field(default=256 << 20, gt=0)
    # A study file given to POST /studies/import (its policies inline, base64: 4/3 their size).
    max_import_bytes: int = Field(default=1 << 30, gt=0)
    worker_seen_seconds: float = Field(default=600.0, gt=0)
    # What one client may cost (server/http.py, api/limits.py): a request's head must arrive
    # whole within header_timeout_s and max_header_bytes, its body within body_timeout_s (plus
    # 1 s per MiB of the route's size limit); past max_connections open, a new one gets a 503.
    header_timeout_s: float = Field(default=10.0, gt=0)
    max_header_bytes: int = Field(default=64 << 10, ge=1024)
    body_timeout_s: float = Field(default=30.0, gt=0)
    max_connections: int = Field(default=1000, ge=1)
    auto_upgrade: bool = True
    # Every wait on the database is bounded, so a database that is gone or frozen is a quick
    # 503, never a hung request (server/db.py).
    db_connect_timeout_s: float = Field(default=5.0, gt=0)
    db_statement_timeout_s: float = Field(default=30.0, gt=0)  # SQLite: its busy timeout
    db_pool_timeout_s: float = Field(default=5.0, gt=0)  # waiting for a free connection
    db_pool_size: int = Field(default=10, ge=1, le=1000)  # per process; twice as many overflow
    # Child processes that run the GP designers (0: in the server's own threads).
    suggestion_processes: int = Field(default=1, ge=0, le=1)
    # The longest one batch of suggestions may take there: past it the process is replaced and
    # the study's suggestions are random from then on (no study keeps the others waiting).
    designer_timeout_s: float = Field(default=60.0, gt=0)

    @field_validator("token")
    @classmethod
    def _token_strength(cls, v: SecretStr | None) -> SecretStr | None:
        if v is None or v.get_secret_value() == "":
            return None
        return SecretStr(check_token(v.get_secret_value()))

    @field_validator("allowed_hosts", mode="before")
    @classmethod
    def _split_hosts(cls, v: Any) -> Any:
        if isinstance(v, str):
            return [h.strip() for h in v.split(",") if h.strip()]
        return v

    @model_validator(mode="after")
    def _token_from_file(self) -> Settings:
        if self.token_file is None:
            return self
        if self.token is not None:
            raise ValueError("give the token once: in AUTORL_TOKEN / --token or in a file")
        try:
            text = self.token_file.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"cannot read the token file {self.token_file}: {exc}") from None
        # One trailing newline is what `echo TOKEN > FILE` leaves; anything else is the token's.
        self.token = SecretStr(check_token(text.removesuffix("\n").removesuffix("\r")))
        return self

    def host_names(self) -> frozenset[str] | None:
        """The names (Host header, without the port) this server answers to; None: any.

        A server on a wildcard address (0.0.0.0) is meant for the network, under names it
        cannot know: it answers to any unless told which (it needs a token there anyway)."""
        names = [h.lower().strip("[]").rstrip(".") for h in self.allowed_hosts]
        if "*" in names or (self.host in WILDCARD_HOSTS and not names):
            return None
        extra = [] if self.host in WILDCARD_HOSTS else [self.host.lower().strip("[]")]
        return frozenset([*LOOPBACK_NAMES, *extra, *names])

    @property
    def backend(self) -> str:
        return self.database_url.split(":", 1)[0].split("+", 1)[0]

    def check_exposure(self) -> None:
        """Refuse to serve a non-loopback address without a token, unless told `insecure`."""
        if self.token is not None or self.insecure or is_loopback(self.host):
            return
        raise ValueError(
            f"refusing to listen on {self.host} without a token: set AUTORL_TOKEN_FILE / "
            "--token-file (or AUTORL_TOKEN), "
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
        name = flags.get(field) or (f"AUTORL_{field.upper()}" if field else "")
        if err["type"] == "value_error":  # a validator's own words
            text = str(err["msg"]).removeprefix("Value error, ")
        else:
            text = _must_be(field)
        if field not in _SECRET and err["type"] != "value_error":
            text += f" (got {err['input']!r})"
        parts.append(f"{name}: {text}" if name else text)  # no name: the settings as a whole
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


def check_token(token: str) -> str:
    """The token as given, or ValueError: one no client could send in a header (surrounding
    whitespace, control or non-ASCII characters) would make every client fail later, and one
    under 16 characters is guessable."""
    if token != token.strip():
        raise ValueError(
            "the token starts or ends with whitespace (a space or a newline); no client can send "
            "that in a header: remove it"
        )
    if not all(" " <= c <= "~" for c in token):
        raise ValueError("the token may hold only printable ASCII characters (no control codes)")
    if len(token) < 16:
        raise ValueError("the token must be at least 16 characters long")
    return token
