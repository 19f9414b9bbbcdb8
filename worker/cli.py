"""`autorl-worker --server URL`: a stateless worker; start as many as you like, anywhere."""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from autorl.client import Client

from .loop import Worker, WorkerOptions, default_worker_id


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="autorl-worker", description=__doc__)
    p.add_argument("--server", default=os.environ.get("AUTORL_SERVER", "http://127.0.0.1:8765"))
    p.add_argument("--token", default=os.environ.get("AUTORL_TOKEN"))
    p.add_argument("--worker-id", default=os.environ.get("AUTORL_WORKER_ID"))
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    p.add_argument("--max-trials", type=int, default=None, help="exit after this many trials")
    p.add_argument(
        "--exit-when-idle", action="store_true", help="exit when no running study is left for it"
    )
    p.add_argument("--outbox", type=Path, default=None, help="where unsent results wait")
    p.add_argument("--torch-threads", type=int, default=1, help="0: leave torch's default")
    p.add_argument("--poll-max", type=float, default=30.0, help="longest wait between polls (s)")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    logging.getLogger("httpx").setLevel(logging.WARNING)
    options = WorkerOptions(
        worker_id=args.worker_id or default_worker_id(),
        device=args.device,
        max_trials=args.max_trials,
        exit_when_idle=args.exit_when_idle,
        outbox=args.outbox,
        torch_threads=args.torch_threads or None,
        poll_max_s=args.poll_max,
    )
    with Client(args.server, token=args.token) as client:
        worker = Worker(client, options)
        worker.install_signal_handlers()
        try:
            return worker.run()
        except KeyboardInterrupt:
            return 130


if __name__ == "__main__":
    sys.exit(main())
