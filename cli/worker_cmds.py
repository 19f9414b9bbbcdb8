"""`autorl workers launch`: N workers for studies already on a server, through a launcher
(local processes, or a Slurm array job), watched until those studies are done, then stopped."""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

from autorl.experiments.launchers import add_launcher_arguments, launcher_from_args

from .options import server_url

EXECUTOR = "autorl-worker"


def add_parsers(sub: Any, client_options: Callable[[argparse.ArgumentParser], None]) -> None:
    workers = sub.add_parser("workers", help="launch workers for the studies on a server")
    wsub = workers.add_subparsers(dest="workers_command", required=True, metavar="COMMAND")
    launch = wsub.add_parser(
        "launch",
        help="start N workers (local or a Slurm array job) until the studies are done",
        description="Start N autorl-worker processes for the running studies of a server, "
        "keep them going, and stop them (each gives its trial back) once the studies are done "
        "or on Ctrl-C. With --launcher slurm they are one Slurm array job, cancelled at the end.",
    )
    launch.add_argument("-n", "--workers", type=int, required=True, help="how many workers")
    launch.add_argument(
        "--study",
        action="append",
        default=[],
        metavar="REF",
        help="a study (id or name) to wait for (repeatable; default: every running study for "
        "autorl-worker when it starts)",
    )
    launch.add_argument(
        "--out",
        type=Path,
        default=Path("autorl-workers"),
        help="the workers' folder: logs/, outbox/ (and slurm/); default ./autorl-workers",
    )
    launch.add_argument(
        "--poll", type=float, default=5.0, help="seconds between looks at the studies"
    )
    client_options(launch)
    add_launcher_arguments(launch)
    launch.set_defaults(func=launch_cmd)


def _interrupt(_signum: int, _frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def launch_cmd(args: argparse.Namespace) -> int:
    from autorl.client import Client, ServerUnavailable
    from autorl.experiments.launchers import WorkerSpec
    from autorl.experiments.processes import ProcessError

    if args.workers < 1:
        print("autorl workers launch: -n must be at least 1", file=sys.stderr)
        return 2
    kind, options = launcher_from_args(args)
    server = server_url(args)  # --server, else AUTORL_SERVER, else the default
    with Client(server, token=args.token) as client:
        if args.study:
            ids = [client.lookup_study(ref).id for ref in args.study]
        else:
            ids = [s.id for s in client.iter_studies(state="running", executor=EXECUTOR)]
        if not ids:
            print("autorl workers launch: no running study to work on", file=sys.stderr)
            return 1
        spec = WorkerSpec(server, args.workers, args.out, token=args.token)
        launcher = kind(spec, options)
        previous = signal.signal(signal.SIGTERM, _interrupt)
        try:
            launcher.start()
            print(f"started {launcher.describe()} for studies {', '.join(map(str, ids))}")
            while True:
                launcher.check()
                try:
                    if all(client.get_study(i).state != "running" for i in ids):
                        break
                except ServerUnavailable:
                    pass  # the server may be restarting: look again
                time.sleep(args.poll)
            print("the studies are done: stopping the workers")
        except ProcessError as exc:
            print(f"autorl workers launch: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print("stopping the workers (they give their trials back)")
            return 130
        finally:
            launcher.stop()
            signal.signal(signal.SIGTERM, previous)
    return 0
