"""`autorl`: run the service, manage studies, and (with the worker extra) run experiments.

Each sub-command lives in the module named for what it does; this file only wires the parser.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from . import db_cmds, server_cmds, study_cmds


def _client_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--server",
        default=os.environ.get("AUTORL_SERVER", "http://127.0.0.1:8765"),
        help="the service's URL (AUTORL_SERVER)",
    )
    p.add_argument("--token", default=os.environ.get("AUTORL_TOKEN"), help="(AUTORL_TOKEN)")
    p.add_argument("--json", action="store_true", help="print JSON instead of tables")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="autorl", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true")
    sub = parser.add_subparsers(dest="command", required=True)

    server_cmds.add_parser(sub)
    db_cmds.add_parser(sub)
    study_cmds.add_parsers(sub, _client_options)
    try:  # commands that train or render need the worker extra
        experiments = importlib.import_module("autorl.cli.experiment_cmds")
    except ImportError:
        experiments = None
    if experiments is not None:
        experiments.add_parsers(sub, _client_options)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    logging.getLogger("httpx").setLevel(logging.WARNING)
    from autorl.client import AutorlClientError

    try:
        return int(args.func(args) or 0)
    except AutorlClientError as exc:
        print(f"autorl: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:  # invalid arguments found past argparse (e.g. an unknown task)
        print(f"autorl: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
