"""Throughput of the study service under 32 concurrent simulated workers.

Each worker loops lease -> measurement -> complete against a live `autorl server` over HTTP,
until a 500-trial study is done; once on a SQLite file and once on PostgreSQL (a throw-away
cluster started here). Prints operations per second, lease latency (p50/p99) and the number of
trials leased twice (must be 0).

    .venv/bin/python bench/throughput.py [--workers 32] [--trials 500] [--backends ...]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from autorl.client import Client
from autorl.server.process import server_process
from autorl.server.testing import PostgresCluster, run_threads


def measure(db_url: str, workers: int, trials: int, algorithm: str) -> dict[str, float]:
    with server_process(db_url) as url:
        with Client(url) as c:
            study = c.create_study(
                {
                    "name": "throughput",
                    "algorithm": algorithm,
                    "parameters": [
                        {"name": f"x{i}", "type": "float", "min": 0, "max": 1} for i in range(4)
                    ],
                    "max_trials": trials,
                    "parallel_trials": workers,
                }
            )
        t0 = time.perf_counter()
        tally = run_threads([url], study.id, workers, "bench")
        wall = time.perf_counter() - t0
    leased = Counter(trial_id for trial_id, _, _ in tally.leases)
    lat = np.asarray(tally.lease_seconds) * 1000
    return {
        "ops_per_s": tally.operations / wall,
        "trials_per_s": len(leased) / wall,
        "lease_p50_ms": float(np.percentile(lat, 50)),
        "lease_p99_ms": float(np.percentile(lat, 99)),
        "duplicates": sum(n - 1 for n in leased.values() if n > 1),
        "errors": len(tally.errors),
        "wall_s": wall,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--workers", type=int, default=32)
    ap.add_argument("--trials", type=int, default=500)
    ap.add_argument("--algorithm", default="random", choices=["random", "gp_bandit"])
    ap.add_argument("--backends", nargs="+", default=["sqlite", "postgresql"])
    args = ap.parse_args()
    print(f"{args.workers} simulated workers, {args.trials} trials, algorithm={args.algorithm}")
    print(
        f"{'backend':<11} {'ops/s':>8} {'trials/s':>9} {'lease p50':>10} {'lease p99':>10} "
        f"{'dupes':>6} {'errors':>6}"
    )
    for backend in args.backends:
        cluster = None
        if backend == "sqlite":
            url = f"sqlite:///{Path(tempfile.mkdtemp()) / 'bench.db'}"
        else:
            cluster = PostgresCluster()
            cluster.start()
            url = cluster.new_database()
        try:
            r = measure(url, args.workers, args.trials, args.algorithm)
        finally:
            if cluster is not None:
                cluster.stop()
        print(
            f"{backend:<11} {r['ops_per_s']:8.1f} {r['trials_per_s']:9.1f} "
            f"{r['lease_p50_ms']:8.1f}ms {r['lease_p99_ms']:8.1f}ms "
            f"{r['duplicates']:6d} {r['errors']:6d}"
        )


if __name__ == "__main__":
    main()
