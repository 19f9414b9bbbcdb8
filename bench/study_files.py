"""What moving a study costs: a study file of `--trials` completed trials with `--points` curve
points each (and a `--policy-kib` policy on every tenth trial) imported into a SQLite file and
into PostgreSQL, then exported again, through the store the server runs (in this process).

Printed per backend: the file's size and lines; the import's first read (every line checked,
outside any transaction) and its second read with the inserts (the one write transaction:
how long the database is locked); the export's time; and the most memory the export held at
once (tracemalloc's peak, Python allocations) against the file's size, which a streamed
export keeps far below.

    .venv/bin/python bench/study_files.py [--trials 1000] [--points 100] [--policy-kib 64]
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import io
import json
import time
import tracemalloc
from typing import Any

from autorl.server.api import study_file
from autorl.server.db import Database, ensure_schema
from autorl.server.store import Store
from autorl.server.testing import throwaway_database

AT = "2026-02-01T00:00:00.000001Z"


def make_file(trials: int, points: int, policy_kib: int) -> bytes:
    lines: list[dict[str, Any]] = [
        {"format": "autorl-study", "version": 1, "kind": "header", "artifacts": True},
        {
            "kind": "study",
            "name": "bench",
            "algorithm": "random",
            "max_trials": trials,
            "parameters": [{"name": "w", "type": "float", "min": 0.0, "max": 2.0}],
            "created_at": AT,
        },
    ]
    policy = bytes(range(256)) * (policy_kib * 4)
    digest = hashlib.sha256(policy).hexdigest()
    policies = 0
    for n in range(trials):
        with_policy = policy_kib > 0 and n % 10 == 0
        lines.append(
            {
                "kind": "trial",
                "number": n,
                "state": "completed",
                "parameters": {"w": n / trials},
                "worker_id": "w",
                "attempt": 1,
                "metrics": {"fitness": n / 7, "train_steps": 1e5},
                "value": n / 7,
                "has_artifact": with_policy,
                "artifact_sha256": digest if with_policy else None,
                "created_at": AT,
                "started_at": AT,
                "completed_at": AT,
            }
        )
        lines += [
            {"kind": "measurement", "trial": n, "step": s * 1000, "metrics": {"fitness": s / 3}}
            for s in range(points)
        ]
        if with_policy:
            policies += 1
            content = base64.b64encode(policy).decode()
            lines.append(
                {
                    "kind": "artifact",
                    "trial": n,
                    "size": len(policy),
                    "sha256": digest,
                    "content": content,
                }
            )
    lines.append(
        {"kind": "end", "trials": trials, "measurements": trials * points, "artifacts": policies}
    )
    return "".join(json.dumps(x) + "\n" for x in lines).encode()


def measure(db_url: str, data: bytes) -> dict[str, float]:
    db = Database(db_url)
    ensure_schema(db)
    store = Store(db)
    limits = study_file.Limits(line_bytes=1 << 20, artifact_bytes=256 << 20)
    t0 = time.perf_counter()
    for _ in study_file.read(io.BytesIO(data), limits):
        pass
    t1 = time.perf_counter()
    study = store.import_study(study_file.read(io.BytesIO(data), limits, again=True))
    t2 = time.perf_counter()
    size = export(store, study.id)
    t3 = time.perf_counter()
    tracemalloc.start()  # a second export, measured apart: tracing slows every allocation
    export(store, study.id)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    db.dispose()
    return {"check_s": t1 - t0, "locked_s": t2 - t1, "export_s": t3 - t2, "peak": peak, "out": size}


def export(store: Store, study_id: int) -> int:
    size = 0
    for piece in study_file.write(store.export_study(study_id, artifacts=True), artifacts=True):
        size += len(piece)
    return size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--points", type=int, default=100)
    ap.add_argument("--policy-kib", type=int, default=64)
    ap.add_argument("--backends", nargs="+", default=["sqlite", "postgresql"])
    args = ap.parse_args()
    data = make_file(args.trials, args.points, args.policy_kib)
    mib = len(data) / 2**20
    shape = f"{args.trials} trials x {args.points} points"
    lines = data.count(b"\n")
    print(f"study file: {shape}, {lines} lines, {mib:.1f} MiB")
    for backend in args.backends:
        with throwaway_database(backend) as url:
            f = measure(url, data)
        print(
            f"{backend:>10}: check {f['check_s']:.2f} s, import transaction {f['locked_s']:.2f} s, "
            f"export {f['export_s']:.2f} s ({f['out'] / 2**20:.1f} MiB, "
            f"peak {f['peak'] / 2**20:.1f} MiB of Python memory)"
        )


if __name__ == "__main__":
    main()
