"""Simulated workers that hammer a live server: lease -> measure -> complete, as fast as they can.

Used by the concurrency tests (which check that no trial is ever leased twice) and by
bench/throughput.py (which times them). Runs as a script too, for the multi-process tests:

    python tests/hammer.py URL STUDY_ID THREADS PREFIX OUT.json
"""

from __future__ import annotations

import json
import sys
import threading
import time
from dataclasses import dataclass, field

from autorl.client import Client


@dataclass
class Tally:
    leases: list[tuple[int, int, str]] = field(default_factory=list)  # trial id, attempt, worker
    lease_seconds: list[float] = field(default_factory=list)
    operations: int = 0
    errors: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)


def simulated_worker(
    url: str, study_id: int, worker_id: str, tally: Tally, token: str | None = None
) -> None:
    with Client(url, token=token, retries=20, backoff=0.05, max_backoff=1.0) as c:
        while True:
            t0 = time.perf_counter()
            got = c.suggest(study_id, worker_id, 1)
            dt = time.perf_counter() - t0
            with tally.lock:
                tally.lease_seconds.append(dt)
                tally.operations += 1
            if not got:
                if c.get_study(study_id).state != "running":
                    return
                time.sleep(0.005)
                continue
            trial = got[0]
            with tally.lock:
                tally.leases.append((trial.id, trial.attempt, worker_id))
            try:
                x = float(sum(v for v in trial.parameters.values() if isinstance(v, (int, float))))
                c.add_measurement(trial.id, worker_id, 1, {"fitness": x / 2})
                c.complete(trial.id, worker_id, {"fitness": x})
            except Exception as exc:  # recorded, and the test fails on it
                with tally.lock:
                    tally.errors.append(f"{worker_id} trial {trial.id}: {exc!r}")
                raise
            with tally.lock:
                tally.operations += 2


def run_threads(
    urls: list[str], study_id: int, threads: int, prefix: str, token: str | None = None
) -> Tally:
    tally = Tally()
    workers = [
        threading.Thread(
            target=simulated_worker,
            args=(urls[i % len(urls)], study_id, f"{prefix}-{i}", tally, token),
            daemon=True,
        )
        for i in range(threads)
    ]
    for w in workers:
        w.start()
    for w in workers:
        w.join(timeout=600)
    return tally


if __name__ == "__main__":
    url, study, n, prefix, out = sys.argv[1:6]
    result = run_threads(url.split(","), int(study), int(n), prefix)
    with open(out, "w") as f:
        json.dump({"leases": result.leases, "errors": result.errors}, f)
