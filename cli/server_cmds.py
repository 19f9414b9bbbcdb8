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
        "--token-file",
        help="a file holding the secret every /api/v1 call must carry as a bearer token "
        "(AUTORL_TOKEN_FILE; or the token itself in AUTORL_TOKEN)",
    )
    p.add_argument(
        "--token",
        help="the token itself: visible to every local user in the process list; prefer "
        "--token-file or AUTORL_TOKEN",
    )
    p.add_argument(
        "--allowed-host",
        action="append",
        help="a host name (the Host header) to answer to besides 127.0.0.1, localhost, ::1 and "
        "--host; repeatable; '*' for any (AUTORL_ALLOWED_HOSTS, comma-separated)",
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
    "token_file": "--token-file",
    "allowed_hosts": "--allowed-host",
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
        "token_file": args.token_file,
        "allowed_hosts": args.allowed_host,
        "lease_seconds": args.lease_seconds,
        "insecure": args.insecure or None,
    }
    given = {k: v for k, v in given.items() if v is not None}
    try:
        return Settings(**given)
    except ValidationError as exc:
        raise ValueError(settings_error(exc, {k: FLAGS[k] for k in given})) from None


def run(args: argparse.Namespace) -> int:
    if args.token:
        print(
            "autorl server: warning: --token shows the token to every local user (ps, "
            "/proc/PID/cmdline); use --token-file FILE or AUTORL_TOKEN",
            file=sys.stderr,
        )
    try:
        settings = settings_from(args)
        settings.check_exposure()
    except ValueError as exc:
        print(f"autorl server: {exc}", file=sys.stderr)
        return 2
    # Only now: a refusal above then costs no import of the server (nor its log lines).
    import uvicorn

    from autorl.server.app import create_app
    from autorl.server.errors import DatabaseURLError, SchemaOutdatedError, UnavailableError

    _raise_open_files(settings.max_connections)
    common: dict[str, Any] = {
        "host": settings.host,
        "port": settings.port,
        "log_level": args.log_level,
        "timeout_graceful_shutdown": 10,
        # Head deadlines and size, a connection cap (the limits come from the settings).
        "http": "autorl.server.http:GuardedHTTP",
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


def _raise_open_files(connections: int) -> None:
    """Room in the open-files limit for `connections` and the rest (database, files): the soft
    limit up to the hard one if need be, so that connections meet the 503 of the connection cap,
    not a failed accept() that takes /healthz down with them."""
    try:
        import resource
    except ImportError:  # not on this platform
        return
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = connections + 256
    if soft != resource.RLIM_INFINITY and soft < want:
        new = want if hard == resource.RLIM_INFINITY else min(want, hard)
        resource.setrlimit(resource.RLIMIT_NOFILE, (new, hard))
        if new < want:
            print(
                f"autorl server: warning: the open-files limit ({hard}) is below "
                f"AUTORL_MAX_CONNECTIONS + 256 ({want}); lower it, or raise the limit",
                file=sys.stderr,
            )


def _as_environment(settings: Any) -> dict[str, str]:
    env = {
        "AUTORL_DATABASE_URL": settings.database_url,
        "AUTORL_LEASE_SECONDS": str(settings.lease_seconds),
        "AUTORL_MAX_ATTEMPTS": str(settings.max_attempts),
        # The names the parent knew from --host and --allowed-host (the children see no flags).
        "AUTORL_HOST": settings.host,
        "AUTORL_ALLOWED_HOSTS": ",".join(settings.allowed_hosts),
    }
    if settings.token is not None:
        env["AUTORL_TOKEN"] = settings.token.get_secret_value()
    return env
