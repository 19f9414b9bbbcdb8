"""Suggest latency as a client sees it: POST /suggest on a live server, GP designer.

Two figures, on a SQLite file and on PostgreSQL:
- first: the first suggestion a fresh server makes (a new gp_bandit study with no history,
  asked right after the server answers /healthz): its warm-up included;
- loaded: a gp_bandit study with `--completed` completed and `--pending` active trials (written
  straight into the database before the server starts), asked `--leases` times at `--rate`
  leases per second (100 workers finishing 4 s trials ask 25 times a second), each lease's trial
  completed right after, as the paper's regime does; p50 and p99 of the request.

The designer's own cost (bench/suggest.py) is paid ahead of these requests, outside any
transaction, in the server's designer process; this measures what a worker waits for.

    .venv/bin/python bench/lease_latency.py [--completed 1000] [--pending 100] [--leases 100]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from autorl.client import Client
from autorl.server.db import Database, ensure_schema
from autorl.server.models import Study, Trial, utcnow
from autorl.server.process import server_process
from autorl.server.testing import throwaway_database

PARAMS = [{"name": f"w{i}", "type": "float", "min": 0.0, "max": 2.0} for i in range(4)]


def _fitness(x: np.ndarray) -> float:
    return float(-np.sum((x - np.array([0.3, 1.2, 0.7, 1.6])) ** 2))


def prefill(db_url: str, completed: int, pending: int) -> None:
    """A gp_bandit study of `completed` completed and `pending` active trials, as rows."""
    db = Database(db_url)
    ensure_schema(db)
    rng = np.random.default_rng(0)
    now = utcnow()
    with db.transaction(write=True) as s:
        study = Study(
            name="loaded",
            state="running",
            goal="maximize",
            metric="fitness",
            algorithm="gp_bandit",
            parameters=PARAMS,
            max_trials=completed + pending + 10_000,
            parallel_trials=pending + 100,
            seed=0,
            config={},
            executor=None,
        )
        s.add(study)
        s.flush()
        for n in range(completed + pending):
            x = rng.uniform(0, 2, 4)
            done = n < completed
            s.add(
                Trial(
                    study_id=study.id,
                    number=n,
                    state="completed" if done else "active",
                    parameters={f"w{i}": float(v) for i, v in enumerate(x)},
                    worker_id="prefill",
                    attempt=1,
                    lease_expires_at=None if done else now.replace(year=now.year + 1),
                    metrics={"fitness": _fitness(x)} if done else None,
                    value=_fitness(x) if done else None,
                    started_at=now,
                    completed_at=now if done else None,
                )
            )
    db.dispose()


def measure(db_url: str, args: argparse.Namespace) -> dict[str, float]:
    prefill(db_url, args.completed, args.pending)
    with server_process(db_url) as url, Client(url) as c:
        fresh = c.create_study(
            {"name": "fresh", "algorithm": "gp_bandit", "parameters": PARAMS, "max_trials": 10}
        )
        t0 = time.perf_counter()
        assert len(c.suggest(fresh.id, "first", 1)) == 1
        first_ms = (time.perf_counter() - t0) * 1000
        loaded = c.lookup_study("loaded")
        times = []
        start = time.perf_counter()
        for i in range(args.leases):
            time.sleep(max(0.0, start + i / args.rate - time.perf_counter()))
            t0 = time.perf_counter()
            (t,) = c.suggest(loaded.id, f"w{i}", 1)
            times.append((time.perf_counter() - t0) * 1000)
            x = np.array([float(t.parameters[f"w{j}"]) for j in range(4)])
            c.complete(t.id, f"w{i}", {"fitness": _fitness(x)})
        status = c.status()
    lat = np.asarray(times)
    return {
        "first_ms": first_ms,
        "p50": float(np.percentile(lat, 50)),
        "p99": float(np.percentile(lat, 99)),
        "batch_p50": status.suggestion_latency_ms.get("p50") or float("nan"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--completed", type=int, default=1000)
    ap.add_argument("--pending", type=int, default=100)
    ap.add_argument("--leases", type=int, default=100)
    ap.add_argument("--rate", type=float, default=25.0)
    ap.add_argument("--backends", nargs="+", default=["sqlite", "postgresql"])
    args = ap.parse_args()
    print(
        f"POST /suggest, gp_bandit, 4-D: a fresh server's first suggestion; then {args.leases} "
        f"leases at {args.rate:g}/s on a study of {args.completed} completed and "
        f"{args.pending} active trials"
    )
    print(f"{'backend':<11} {'first':>9} {'lease p50':>10} {'lease p99':>10} {'batch p50':>10}")
    for backend in args.backends:
        with throwaway_database(backend, "latency") as url:
            r = measure(url, args)
        print(
            f"{backend:<11} {r['first_ms']:7.1f}ms {r['p50']:8.1f}ms {r['p99']:8.1f}ms "
            f"{r['batch_p50']:8.1f}ms"
        )


if __name__ == "__main__":
    main()
