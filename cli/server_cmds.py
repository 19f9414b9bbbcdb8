"""`autorl server`: run the study service."""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "server",
        help="run the study service (REST API)",
        description="The study service: the REST API under /api/v1, the dashboard at /, the API "
        "docs at /docs, /healthz and /metrics. Each option can also be set by the environment "
        "variable in parentheses. An empty database gets the schema on start; one made by an older "
        "version is refused until `autorl db upgrade`.",
    )
    p.add_argument(
        "--db",
        help="database URL, sqlite:///PATH or postgresql://USER:PASSWORD@HOST/DB "
        "(AUTORL_DATABASE_URL; default ./autorl.db)",
    )
    p.add_argument("--host", help="address to listen on (AUTORL_HOST; default 127.0.0.1)")
    p.add_argument("--port", type=int, help="port (AUTORL_PORT; default 8765)")
    p.add_argument(
        "--token", help="a secret every /api/v1 call must carry as a bearer token (AUTORL_TOKEN)"
    )
    p.add_argument(
        "--lease-seconds",
        type=float,
        help="how long a worker holds a trial without a heartbeat before it goes back to the "
        "queue (AUTORL_LEASE_SECONDS; default 300)",
    )
    p.add_argument(
        "--insecure",
        action="store_true",
        help="listen on a non-loopback address without a token (refused otherwise)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="server processes sharing the port (uvicorn --workers; default 1)",
    )
    p.add_argument(
        "--log-level",
        default="info",
        choices=["critical", "error", "warning", "info", "debug", "trace"],
        help="uvicorn's log level (default info)",
    )
    p.set_defaults(func=run)


# The settings that flags give, by field: an error names the flag when the value came from one.
FLAGS = {
    "database_url": "--db",
    "host": "--host",
    "port": "--port",
    "token": "--token",
    "lease_seconds": "--lease-seconds",
    "insecure": "--insecure",
}


def settings_from(args: argparse.Namespace) -> Any:
    """Settings from the flags over the AUTORL_* variables; ValueError in one line naming each
    bad setting by its flag or variable (`--port: must be 1..65535 (got 99999)`)."""
    from pydantic import ValidationError

    from autorl.server.config import Settings, settings_error

    given = {
        "database_url": args.db,
        "host": args.host,
        "port": args.port,
        "token": args.token,
        "lease_seconds": args.lease_seconds,
        "insecure": args.insecure or None,
    }
    given = {k: v for k, v in given.items() if v is not None}
    try:
        return Settings(**given)
    except ValidationError as exc:
        raise ValueError(settings_error(exc, {k: FLAGS[k] for k in given})) from None


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from autorl.server.app import create_app
    from autorl.server.errors import DatabaseURLError, SchemaOutdatedError, UnavailableError

    try:
        settings = settings_from(args)
        settings.check_exposure()
    except ValueError as exc:
        print(f"autorl server: {exc}", file=sys.stderr)
        return 2
    common: dict[str, Any] = {
        "host": settings.host,
        "port": settings.port,
        "log_level": args.log_level,
        "timeout_graceful_shutdown": 10,
    }
    try:
        if args.workers > 1:
            # Child processes build their own app from the environment.
            os.environ.update(_as_environment(settings))
            create_app(settings)  # upgrade or refuse once, before forking
            uvicorn.run(
                "autorl.server.app:create_app", factory=True, workers=args.workers, **common
            )
        else:
            uvicorn.run(create_app(settings), **common)
    except (SchemaOutdatedError, DatabaseURLError, UnavailableError) as exc:  # at start-up
        print(f"autorl server: {exc}", file=sys.stderr)
        return 2
    return 0


def _as_environment(settings: Any) -> dict[str, str]:
    env = {
        "AUTORL_DATABASE_URL": settings.database_url,
        "AUTORL_LEASE_SECONDS": str(settings.lease_seconds),
        "AUTORL_MAX_ATTEMPTS": str(settings.max_attempts),
    }
    if settings.token is not None:
        env["AUTORL_TOKEN"] = settings.token.get_secret_value()
    return env
