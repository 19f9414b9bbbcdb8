"""`autorl`: the study service, its studies, and experiments that compare HT, HP and AutoRL.

Start a service with `autorl server`, or let `autorl run` start one with its own workers;
`autorl-worker --server URL` trains the trials of a service, on as many machines as you like.
Training, reports and videos need the worker and report extras (`autorl[all]`).
"""

# Each sub-command lives in the module named for what it does (server_cmds, db_cmds, study_cmds,
# task_cmds, experiment_cmds); this module only wires them into one parser.

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from . import db_cmds, experiment_cmds, server_cmds, study_cmds, task_cmds, worker_cmds
from .options import client_options

EXAMPLES = """examples:
  autorl server --db sqlite:///autorl.db         the service on 127.0.0.1:8765
  autorl run examples/quick.toml --workers 2     an experiment with a local service and workers
  autorl report autorl-runs/hopper-ppo-quick    its tables, report.json and plots
  autorl study list --server http://HOST:8765    the studies of a service
  autorl task check Pusher-v5                    an env's info keys, reward terms, objectives
  autorl workers launch -n 8 --launcher slurm --server http://HOST:8765
                                                 8 workers as a Slurm array job

`autorl COMMAND --help` describes each command."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="autorl",
        description=__doc__,
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    server_cmds.add_parser(sub)
    db_cmds.add_parser(sub)
    study_cmds.add_parsers(sub, client_options)
    task_cmds.add_parsers(sub)
    # No import guard: experiment_cmds imports the worker's and report's libraries only inside
    # the command that needs them, so the module itself always imports.
    experiment_cmds.add_parsers(sub, client_options)
    worker_cmds.add_parsers(sub, client_options)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    logging.getLogger("httpx").setLevel(logging.WARNING)
    # Alembic announces each of its plugins at INFO when it is imported: nothing to act on.
    logging.getLogger("alembic.runtime.plugins").setLevel(logging.WARNING)
    from autorl.client import AutorlClientError, ServerUnavailable, WrongServer
    from autorl.client.formatting import text

    try:
        return int(args.func(args) or 0)
    except WrongServer as exc:  # a URL that no waiting will fix: refused at once
        print(f"autorl: --server: {text(exc)}", file=sys.stderr)
        return 2
    except ServerUnavailable as exc:
        print(f"autorl: {text(exc)}{experiment_cmds.unreachable_hint(args)}", file=sys.stderr)
        return 1
    except AutorlClientError as exc:  # its message may quote the server: text, not control codes
        print(f"autorl: {text(exc)}", file=sys.stderr)
        return 1
    except ValueError as exc:  # invalid arguments found past argparse (e.g. an unknown task)
        print(f"autorl: {text(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
