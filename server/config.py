"""Server settings: one pydantic-settings class, read from `AUTORL_*` variables and CLI flags."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from .process import is_loopback

DEFAULT_PORT = 8765
DEFAULT_DB_FILE = "autorl.db"


def sqlite_url(path: str | Path) -> str:
    return f"sqlite:///{Path(path).resolve()}"


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="AUTORL_", extra="ignore")

    database_url: str = Field(default_factory=lambda: sqlite_url(DEFAULT_DB_FILE))
    host: str = "127.0.0.1"
    port: int = Field(default=DEFAULT_PORT, ge=0, le=65535)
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
