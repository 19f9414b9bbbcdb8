"""`autorl-worker --server URL`: a stateless worker; start as many as you like, anywhere.

It leases trials of the running studies meant for it (executor `autorl-worker`), trains and
evaluates each, and posts the result; with no work it polls with backoff. SIGTERM or Ctrl-C
stops it within seconds and gives the current trial back to the queue (a second one: at once).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from autorl.client import Client, WrongServer

from .loop import Worker, WorkerOptions, default_worker_id
from .outbox import OutboxInUse
from .trackers import parse_tracker

# The worker's own loops wait and try again (polling backoff, heartbeats every few seconds, the
# outbox on every poll), so each call retries only briefly and a shutdown is never kept waiting.
CLIENT_RETRIES = 2


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not a positive integer")
    return value


def _first_error(exc: ValueError) -> str:
    errors = getattr(exc, "errors", None)
    if callable(errors):
        err = errors()[0]
        return f"{'.'.join(map(str, err['loc']))}: {err['msg']}; use tensorboard, mlflow or wandb"
    return str(exc)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="autorl-worker",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--server",
        default=os.environ.get("AUTORL_SERVER", "http://127.0.0.1:8765"),
        help="the study service's URL (AUTORL_SERVER; default http://127.0.0.1:8765)",
    )
    p.add_argument(
        "--token",
        default=os.environ.get("AUTORL_TOKEN"),
        help="the server's bearer token, if it has one (AUTORL_TOKEN)",
    )
    p.add_argument(
        "--token-file",
        type=Path,
        default=os.environ.get("AUTORL_TOKEN_FILE"),
        metavar="FILE",
        help="read the token from FILE instead (AUTORL_TOKEN_FILE): it then shows on no "
        "command line and in no environment, e.g. in a Slurm job",
    )
    p.add_argument(
        "--worker-id",
        default=os.environ.get("AUTORL_WORKER_ID"),
        help="this worker's name on the server and in its outbox (AUTORL_WORKER_ID; default: "
        "the host name and a random suffix)",
    )
    p.add_argument(
        "--device",
        choices=["auto", "cpu", "cuda"],
        default="auto",
        help="auto: the GPU for SAC when there is one, the CPU for PPO",
    )
    p.add_argument("--max-trials", type=_positive, default=None, help="exit after this many trials")
    p.add_argument(
        "--exit-when-idle",
        action="store_true",
        help="exit (0) once nothing can come to this worker: no running study meant for it has "
        "a queued trial or room for another, and every trial other workers hold has had its "
        "lease renewed since it began to wait (a dead worker's trial comes back to it when the "
        "lease expires)",
    )
    p.add_argument(
        "--outbox",
        type=Path,
        default=None,
        metavar="DIR",
        help="where unsent results and curve points wait: DIR/<worker-id> (the id %%-escaped), "
        "locked while this worker runs; what stopped workers left in DIR is delivered too; "
        "other files in DIR are never touched (default DIR: $XDG_STATE_HOME/autorl/outbox)",
    )
    p.add_argument(
        "--torch-threads",
        type=int,
        default=1,
        help="torch threads (default 1: N workers on N cores do not fight); 0: torch's default",
    )
    p.add_argument(
        "--poll-max",
        type=float,
        default=30.0,
        help="longest wait in seconds between asks for work while there is none (default 30)",
    )
    p.add_argument(
        "--gym-package",
        action="append",
        default=[],
        metavar="PKG",
        help="a package this worker can import (imported at start: it exits with status 2 if "
        "it cannot), advertised so that it takes the trials of studies whose env needs it; "
        "repeatable",
    )
    p.add_argument(
        "--no-probe",
        action="store_true",
        help="advertise only the --gym-package packages: do not look for the packages that "
        "the running studies require among those installed",
    )
    p.add_argument(
        "--tracker",
        action="append",
        default=[],
        metavar="KIND[:TARGET]",
        help="also write every trial to a tracker: tensorboard[:DIR] (default runs/), "
        "mlflow[:URI_OR_DIR] (default MLFLOW_TRACKING_URI, else mlruns/), wandb[:PROJECT] "
        "(WANDB_MODE=offline works with no network); repeatable (README: Trackers)",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    logging.getLogger("httpx").setLevel(logging.WARNING)
    if not args.verbose:
        # The client logs each retry; the worker says once per outage that the server is away.
        logging.getLogger("autorl.client").setLevel(logging.WARNING)
        logging.getLogger("OpenGL").setLevel(logging.WARNING)
    if args.device == "cuda":
        import torch

        if not torch.cuda.is_available():  # not the trials' fault: refuse to start
            parser.error("--device cuda, but torch sees no CUDA GPU here")
    try:
        trackers = tuple(parse_tracker(t) for t in args.tracker)
    except ValueError as exc:  # pydantic's ValidationError is a ValueError
        parser.error(f"--tracker: {_first_error(exc)}")
    token = args.token
    if args.token_file is not None:
        try:
            token = Path(args.token_file).read_text().strip()
        except OSError as exc:
            parser.error(f"cannot read the token file: {exc}")
    options = WorkerOptions(
        worker_id=args.worker_id or default_worker_id(),
        device=args.device,
        max_trials=args.max_trials,
        exit_when_idle=args.exit_when_idle,
        outbox_root=args.outbox,
        torch_threads=args.torch_threads or None,
        poll_max_s=args.poll_max,
        packages=tuple(args.gym_package),
        probe_packages=not args.no_probe,
        trackers=trackers,
    )
    try:
        client = Client(args.server, token=token, retries=CLIENT_RETRIES)
    except WrongServer as exc:  # no scheme: no waiting fixes it (a server that is down: retried)
        logging.getLogger("autorl.worker").error("--server: %s", exc)
        return 2
    with client:
        try:
            worker = Worker(client, options)
        except OutboxInUse as exc:
            logging.getLogger("autorl.worker").error("%s", exc)
            return 2
        except ImportError as exc:  # a --gym-package that does not import
            logging.getLogger("autorl.worker").error("--gym-package: %s", exc)
            return 2
        worker.install_signal_handlers()
        try:
            return worker.run()
        except KeyboardInterrupt:
            return 130


if __name__ == "__main__":
    sys.exit(main())
