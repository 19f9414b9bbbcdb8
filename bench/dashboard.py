"""What one dashboard tab costs the server on a big study: its first load, then each refresh.

Builds a study of `--trials` trials (`--active` of them running) with `--points` learning-curve
points each straight into a fresh SQLite file, starts `autorl server` on it, and times, over
HTTP, what the study page reads: once everything (the first load), then the incremental
refresh (the study, `trials?updated_since=`, `measurements?after_id=`) from `--tabs` threads at
once. The full re-read that a page without those filters would need is timed for comparison.
Prints figures; asserts nothing.

    .venv/bin/python bench/dashboard.py [--trials 1000] [--points 50] [--tabs 10]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx

from autorl.server.db import Database, ensure_schema
from autorl.server.models import Measurement, Study, Trial
from autorl.server.process import server_process


def build(db_url: str, trials: int, active: int, points: int) -> int:
    db = Database(db_url)
    ensure_schema(db, auto_upgrade=True)
    now = datetime.now(UTC)
    start = now - timedelta(hours=10)
    with db.transaction(write=True) as s:
        study = Study(
            name="big",
            goal="maximize",
            metric="fitness",
            algorithm="random",
            parameters=[{"name": f"w{i}", "type": "float", "min": 0, "max": 1} for i in range(4)],
            max_trials=trials + 100,
            parallel_trials=active,
            seed=0,
            config={"task": "Hopper-v5", "objective": "task"},
            state="running",
        )
        s.add(study)
        s.flush()
        for n in range(trials):
            running = n >= trials - active
            t = Trial(
                study_id=study.id,
                number=n,
                parameters={f"w{i}": (n * (i + 1) % 97) / 97 for i in range(4)},
                state="active" if running else "completed",
                worker_id=f"w{n % 100}",
                attempt=1,
                value=None if running else n % 37 / 3,
                metrics=None if running else {"fitness": n % 37 / 3},
                created_at=start,
                started_at=start,
                completed_at=None if running else start + timedelta(minutes=1),
                lease_expires_at=now + timedelta(hours=1) if running else None,
            )
            s.add(t)
            s.flush()
            s.add_all(
                Measurement(trial_id=t.id, step=1000 * k, metrics={"fitness": k / 10})
                for k in range(points)
            )
        study_id = study.id
    db.dispose()
    return study_id


def timed(http: httpx.Client, calls: list[tuple[str, dict]]) -> tuple[float, int]:
    t0, size = time.perf_counter(), 0
    for path, params in calls:
        r = http.get(path, params=params)
        r.raise_for_status()
        size += len(r.content)
    return (time.perf_counter() - t0) * 1000, size


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--active", type=int, default=20)
    ap.add_argument("--points", type=int, default=50)
    ap.add_argument("--tabs", type=int, default=10)
    ap.add_argument("--refreshes", type=int, default=10, help="per tab")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        db_url = f"sqlite:///{Path(tmp) / 'bench.db'}"
        sid = build(db_url, args.trials, args.active, args.points)
        with server_process(db_url) as url, httpx.Client(base_url=url, timeout=60) as http:
            api = f"/api/v1/studies/{sid}"
            full: list[tuple[str, dict]] = [(api, {})]
            full += [
                (f"{api}/trials", {"offset": o, "limit": 1000}) for o in range(0, args.trials, 1000)
            ]
            total = args.trials * args.points
            full += [
                (f"{api}/measurements", {"after_id": a, "limit": 10_000})
                for a in range(0, total, 10_000)
            ]
            last_id = http.get(f"{api}/measurements", params={"after_id": total - 1}).json()
            since = (datetime.now(UTC) - timedelta(minutes=1)).isoformat()
            refresh = [
                (api, {}),
                (f"{api}/trials", {"updated_since": since, "limit": 1000}),
                (f"{api}/measurements", {"after_id": last_id["last_id"], "limit": 5000}),
            ]
            timed(http, refresh)  # warm up

            def tab(calls: list[tuple[str, dict]]) -> list[tuple[float, int]]:
                with httpx.Client(base_url=url, timeout=60) as own:
                    return [timed(own, calls) for _ in range(args.refreshes)]

            for name, calls in (("incremental refresh", refresh), ("full re-read", full)):
                with ThreadPoolExecutor(args.tabs) as pool:
                    runs = [r for rs in pool.map(tab, [calls] * args.tabs) for r in rs]
                ms = sorted(r[0] for r in runs)
                p50, p90 = statistics.median(ms), ms[int(0.9 * len(ms))]
                print(
                    f"{name:>20}: {args.tabs} tabs x {args.refreshes}: p50 {p50:7.1f} ms"
                    f"  p90 {p90:7.1f} ms  {runs[0][1] / 1024:8.1f} KiB each"
                )
            first_ms, size = timed(http, full)
            print(
                f"{'first load':>20}: {args.trials} trials, {total} points: "
                f"{first_ms:.0f} ms, {size / 1024:.0f} KiB (one tab alone)"
            )


if __name__ == "__main__":
    main()
