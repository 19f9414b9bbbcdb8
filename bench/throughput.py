"""Throughput of the study service against Optuna's RDB storage, same run, same process count.

N client processes (default 8) loop as fast as they can for `--seconds` each:
- autorl, two round trips: POST /studies/{id}/suggest (one trial), POST /trials/{id}/complete;
- autorl, one round trip: POST /work with the finished trial, which completes it and leases the
  next (the protocol a worker can use);
- Optuna: `study.ask()` then `study.tell(trial, value)` on an `RDBStorage` of the same backend
  (RandomSampler, so neither side pays for a model).
Once on a SQLite file and once on PostgreSQL (a throw-away cluster). Prints cycles per second,
the ratio to Optuna, trials handed out twice (must be 0) and errors.

    .venv/bin/python bench/throughput.py [--processes 8] [--seconds 20] [--backends ...]
        [--server-workers 1 2]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

from autorl.client import Client, Conflict
from autorl.server.process import server_process
from autorl.server.testing import PostgresCluster

EXECUTOR = "bench-throughput"
PARAMS = [{"name": f"x{i}", "type": "float", "min": 0, "max": 1} for i in range(4)]


def _value(params: dict[str, Any]) -> float:
    return float(sum(v for v in params.values() if isinstance(v, (int, float))))


def autorl_client(url: str, study: int, wid: str, seconds: float, single: bool, out: Any) -> None:
    leased: list[int] = []
    errors = 0
    with Client(url, retries=20, backoff=0.05, max_backoff=1.0) as c:
        deadline = time.perf_counter() + seconds
        finished: dict[str, Any] | None = None
        while time.perf_counter() < deadline:
            try:
                if single:
                    work = c.work(wid, [EXECUTOR], finished=finished)
                    got = [] if work is None else [work.trial]
                else:
                    got = c.suggest(study, wid, 1)
            except Conflict:
                errors += 1
                finished = None
                continue
            if not got:
                break
            trial = got[0]
            leased.append(trial.id)
            metrics = {"fitness": _value(trial.parameters)}
            if single:
                finished = {"trial_id": trial.id, "metrics": metrics}
            else:
                c.complete(trial.id, wid, metrics)
        if single and finished is not None:
            c.complete(finished["trial_id"], wid, finished["metrics"])
    out.put((len(leased), leased, errors))


def optuna_client(url: str, name: str, seconds: float, out: Any) -> None:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    study = optuna.load_study(study_name=name, storage=url, sampler=optuna.samplers.RandomSampler())
    space: dict[str, optuna.distributions.BaseDistribution] = {
        f"x{i}": optuna.distributions.FloatDistribution(0, 1) for i in range(4)
    }
    cycles = errors = 0
    deadline = time.perf_counter() + seconds
    while time.perf_counter() < deadline:
        try:
            trial = study.ask(space)
            study.tell(trial, _value(trial.params))
            cycles += 1
        except Exception:  # "database is locked" and the like: counted, as a user would see it
            errors += 1
    out.put((cycles, [], errors))


def _run(target: Any, args_for: Any, processes: int, seconds: float) -> dict[str, float]:
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    procs = [ctx.Process(target=target, args=(*args_for(i), out)) for i in range(processes)]
    t0 = time.perf_counter()
    for p in procs:
        p.start()
    results = [out.get(timeout=seconds + 300) for _ in procs]
    for p in procs:
        p.join(timeout=60)
    wall = time.perf_counter() - t0
    cycles = sum(r[0] for r in results)
    seen = Counter(t for r in results for t in r[1])
    return {
        "cycles_per_s": cycles / seconds,
        "cycles": cycles,
        "duplicates": sum(n - 1 for n in seen.values() if n > 1),
        "errors": sum(r[2] for r in results),
        "wall": wall,
    }


def measure_autorl(
    db_url: str, processes: int, seconds: float, single: bool, server_workers: int = 1
) -> dict[str, float]:
    extra = ["--workers", str(server_workers)] if server_workers > 1 else []
    with server_process(db_url, extra=extra) as url:
        with Client(url) as c:
            study = c.create_study(
                {
                    "name": f"throughput-{'work' if single else 'suggest'}",
                    "algorithm": "random",
                    "parameters": PARAMS,
                    "max_trials": 1_000_000,
                    "parallel_trials": processes,
                    "executor": EXECUTOR,
                }
            ).id
        return _run(
            autorl_client,
            lambda i: (url, study, f"p{i}", seconds, single),
            processes,
            seconds,
        )


def measure_optuna(db_url: str, processes: int, seconds: float) -> dict[str, float]:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    url = db_url  # the same SQLAlchemy URL (psycopg 3 on PostgreSQL)
    optuna.create_study(study_name="throughput", storage=url, direction="maximize")
    return _run(optuna_client, lambda i: (url, "throughput", seconds), processes, seconds)


def _database(backend: str, cluster: PostgresCluster | None) -> str:
    if cluster is None:
        return f"sqlite:///{Path(tempfile.mkdtemp()) / 'throughput.db'}"
    return cluster.new_database()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--processes", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--backends", nargs="+", default=["sqlite", "postgresql"])
    ap.add_argument(
        "--server-workers",
        type=int,
        nargs="+",
        default=[1],
        help="uvicorn worker processes of the server (`autorl server --workers N`); one set of "
        "autorl rows per value",
    )
    args = ap.parse_args()
    print(
        f"{args.processes} client processes, {args.seconds:g} s each; cycles/s "
        "(a trial handed out and its result stored)"
    )
    print(
        f"{'backend':<11} {'client':<36} {'cycles/s':>9} {'vs optuna':>10} "
        f"{'dupes':>6} {'errors':>7}"
    )
    for backend in args.backends:
        cluster = None
        if backend == "postgresql":
            cluster = PostgresCluster()
            cluster.start()
        try:
            rows = {
                "optuna RDB ask -> tell": measure_optuna(
                    _database(backend, cluster), args.processes, args.seconds
                )
            }
            for n in args.server_workers:
                tag = "" if n == 1 else f", {n} procs"
                for single, name in ((False, "suggest -> complete"), (True, "work(finished=)")):
                    rows[f"autorl {name}{tag}"] = measure_autorl(
                        _database(backend, cluster), args.processes, args.seconds, single, n
                    )
        finally:
            if cluster is not None:
                cluster.stop()
        base = rows["optuna RDB ask -> tell"]["cycles_per_s"]
        for name, r in rows.items():
            ratio = r["cycles_per_s"] / base if base else float("nan")
            print(
                f"{backend:<11} {name:<36} {r['cycles_per_s']:9.1f} {ratio:9.2f}x "
                f"{r['duplicates']:6d} {r['errors']:7d}"
            )


if __name__ == "__main__":
    main()
