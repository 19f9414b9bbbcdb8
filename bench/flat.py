"""Is the service's cost flat in the size of a study? Cycles/s at the 100th and the 5000th trial.

One client loops over one study of `--trials` trials against a live `autorl server`, on a SQLite
file and on PostgreSQL: lease (POST /work), heartbeat, one learning-curve point, complete. The
cycles/s of the window of trials starting at the 100th is set against the window starting at
`--late` (default the 5000th), in the same run. The study uses the random designer, so what is
measured is the service's own path (the lease, heartbeat and completion transactions); a GP's
cost grows with the study by nature and is made outside those transactions (bench/scale.py,
bench/suggest.py).

    .venv/bin/python bench/flat.py [--trials 5200] [--late 5000] [--window 200] [--backends ...]
"""

from __future__ import annotations

import argparse
import time

from autorl.client import Client
from autorl.server.process import server_process
from autorl.server.testing import throwaway_database

EXECUTOR = "bench-flat"


def measure(db_url: str, trials: int) -> list[float]:
    """The time at which each trial's cycle ended, from the first lease."""
    ends: list[float] = []
    with server_process(db_url) as url, Client(url) as c:
        c.create_study(
            {
                "name": "flat",
                "algorithm": "random",
                "parameters": [
                    {"name": f"w{i}", "type": "float", "min": 0, "max": 2} for i in range(4)
                ],
                "max_trials": trials,
                "parallel_trials": 1,
                "executor": EXECUTOR,
            }
        )
        t0 = time.perf_counter()
        while (work := c.work("flat", [EXECUTOR])) is not None:
            trial = work.trial
            c.heartbeat(trial.id, "flat")
            c.add_measurement(trial.id, "flat", 1, {"fitness": 0.0})
            c.complete(trial.id, "flat", {"fitness": float(trial.parameters["w0"])})
            ends.append(time.perf_counter() - t0)
    return ends


def rate(ends: list[float], start: int, window: int) -> float:
    return window / (ends[start + window - 1] - ends[start - 1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--trials", type=int, default=5200)
    ap.add_argument("--early", type=int, default=100)
    ap.add_argument("--late", type=int, default=5000)
    ap.add_argument("--window", type=int, default=200)
    ap.add_argument("--backends", nargs="+", default=["sqlite", "postgresql"])
    args = ap.parse_args()
    assert args.late + args.window <= args.trials, "--trials must cover the late window"
    print(
        f"one client, lease + heartbeat + curve point + complete per trial; cycles/s over "
        f"{args.window} trials from the {args.early}th and from the {args.late}th"
    )
    print(f"{'backend':<11} {'early':>9} {'late':>9} {'late/early':>11}")
    for backend in args.backends:
        with throwaway_database(backend, "flat") as url:
            ends = measure(url, args.trials)
        early, late = rate(ends, args.early, args.window), rate(ends, args.late, args.window)
        print(f"{backend:<11} {early:7.1f}/s {late:7.1f}/s {late / early:10.2f}x")


if __name__ == "__main__":
    main()
