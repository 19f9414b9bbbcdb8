"""`autorl db upgrade|current`: schema migrations."""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any


def add_parser(sub: Any) -> None:
    p = sub.add_parser("db", help="database schema migrations")
    dsub = p.add_subparsers(dest="db_command", required=True)
    for name, helptext in (("upgrade", "apply all migrations"), ("current", "show the revision")):
        q = dsub.add_parser(name, help=helptext)
        q.add_argument("--db", default=None, help="database URL (AUTORL_DATABASE_URL)")
        q.set_defaults(func=run, action=name)


def run(args: argparse.Namespace) -> int:
    from autorl.server.config import DEFAULT_DB_FILE
    from autorl.server.db import Database, current_revision, head_revision, upgrade
    from autorl.server.errors import DatabaseURLError, SchemaOutdatedError, UnavailableError

    url = args.db or os.environ.get("AUTORL_DATABASE_URL") or DEFAULT_DB_FILE
    try:
        # `current` only reads: it creates no database file (nor its folder).
        db = Database(url, create=args.action == "upgrade")
        try:
            if args.action == "upgrade":
                upgrade(db)
            print(f"database revision: {current_revision(db)} (code head: {head_revision(db)})")
        finally:
            db.dispose()
    except (DatabaseURLError, UnavailableError, SchemaOutdatedError) as exc:
        print(f"autorl db {args.action}: {exc}", file=sys.stderr)
        return 2
    return 0
