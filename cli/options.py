"""Options that several commands share: where the service is, and how to reach it."""

from __future__ import annotations

import argparse
import os

DEFAULT_SERVER = "http://127.0.0.1:8765"


def client_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--server",
        default=None,
        help=f"the service's URL (AUTORL_SERVER; default {DEFAULT_SERVER})",
    )
    p.add_argument(
        "--token",
        default=os.environ.get("AUTORL_TOKEN"),
        help="the server's bearer token, if it has one (AUTORL_TOKEN)",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of tables")


def server_url(args: argparse.Namespace) -> str:
    """--server, else AUTORL_SERVER, else the default (a local server on the default port)."""
    return str(args.server or os.environ.get("AUTORL_SERVER") or DEFAULT_SERVER)


def server_named(args: argparse.Namespace) -> bool:
    """Whether the user said which server (a flag or AUTORL_SERVER), not the default."""
    return bool(args.server or os.environ.get("AUTORL_SERVER"))
