"""The paper's regime on one service: n_mc workers training at once, n_g trials, one GP study.

100 simulated workers (threads, each with its own HTTP client, as `autorl-worker` processes
would be) pull trials of one 1000-trial gp_bandit study with parallel_trials = 100 through
POST /work, "train" each for a drawn time while heartbeating every second (the first beat at
a random point of the first second, as autorl-worker's) and posting a learning-curve point
every other second, then complete it and lease the next in one round trip
(`finished`), polling as autorl-worker does when there is no work; once on a SQLite file and
once on PostgreSQL (a throw-away cluster), each against its own `autorl server`.

Prints, per backend: lease (POST /work that got a trial) p50/p99, write (heartbeat, curve
point) p50/p99, the workers' idle fraction (time spent waiting for a trial while the study still
had trials to hand out, over all worker time), the wall time against the ideal (the same trials
list-scheduled on the same workers with no service time at all), the number of trials leased
twice at once (duplicates) and of trials lost (not completed); then the batches of suggestions
made, the leases that had to wait for one (misses), the lease attempts and the transactions
they took (attempts waiting for the study's lock share one), and the CPU seconds of the
server process, of its designer process and of the simulated workers (this process) over the
run.

    .venv/bin/python bench/scale.py [--workers 100] [--trials 1000] [--train 2 6] [--backends ...]
"""

from __future__ import annotations

import argparse
import heapq
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import httpx
import numpy as np
from cpu import own_cpu_s, server_pid, session_cpu_s

from autorl.client import Client
from autorl.server.process import server_process
from autorl.server.testing import throwaway_database
from autorl.worker.loop import first_beat

EXECUTOR = "bench-scale"
DIM = 4


@dataclass
class Tally:
    lease_s: list[float] = field(default_factory=list)  # POST /work calls that got a trial
    write_s: list[float] = field(default_factory=list)
    # (start, end) of each wait for a trial: the /work calls, and the sleeps after "no work"
    waits: list[tuple[float, float]] = field(default_factory=list)
    busy_s: float = 0.0
    leases: list[tuple[int, str, float]] = field(default_factory=list)  # trial, worker, when
    completed: list[int] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def idle_fraction(self) -> float:
        """Waiting for a trial while the study still had trials to hand out, over all worker
        time: the waits that end after the last lease do not count (the ideal schedule idles
        there too, and wall time against the ideal covers the end of the study)."""
        last = max(t for _, _, t in self.leases)
        idle = sum(max(0.0, min(end, last) - start) for start, end in self.waits)
        return idle / (idle + self.busy_s)


# How long a simulated worker sleeps after "no work": as autorl-worker polls (1 s, doubling).
POLL_MIN_S, POLL_MAX_S = 1.0, 30.0
# Between heartbeats (the real worker's is a quarter of the lease, up to 30 s: this is harsher);
# the first comes at a random point of the first interval, as autorl-worker's does.
HEARTBEAT_S = 1.0


def fitness(params: dict) -> float:
    """A smooth objective of four reward weights, so the GP has real work to do."""
    x = np.array([float(params[f"w{i}"]) for i in range(DIM)])
    return float(-np.sum((x - np.array([0.3, 1.2, 0.7, 1.6])) ** 2))


def durations(trials: int, low: float, high: float, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(low, high, size=trials)


def ideal_wall(train: np.ndarray, workers: int) -> float:
    """Trials in number order, each to the first free worker, no service time."""
    free = [0.0] * workers
    for d in train:
        t = heapq.heappop(free)
        heapq.heappush(free, t + float(d))
    return max(free)


def worker(url: str, wid: str, train: np.ndarray, tally: Tally, stop: threading.Event) -> None:
    """Lease, train (heartbeats and curve points), then complete that trial and lease the next
    in one round trip (`POST /work` with `finished`), as `autorl-worker` does."""
    finished: dict | None = None
    idle = 0
    with Client(url, retries=20, backoff=0.05, max_backoff=1.0) as c:
        while not stop.is_set():
            t0 = time.perf_counter()
            try:
                work = c.work(wid, executors=[EXECUTOR], finished=finished)
            except Exception as exc:
                with tally.lock:
                    tally.errors.append(f"{wid} after trial {finished}: {exc!r}")
                finished, work = None, None
            t1 = time.perf_counter()
            with tally.lock:
                tally.waits.append((t0, t1))
                if finished is not None:
                    tally.completed.append(finished["trial_id"])
            finished = None
            if work is None:
                idle += 1
                stop.wait(min(POLL_MAX_S, POLL_MIN_S * 2 ** (idle - 1)))
                with tally.lock:
                    tally.waits.append((t1, time.perf_counter()))
                continue
            idle = 0
            trial = work.trial
            with tally.lock:
                tally.lease_s.append(t1 - t0)
                tally.leases.append((trial.id, wid, t1))
            end = t1 + float(train[trial.number])
            due = t1 + first_beat(HEARTBEAT_S)  # a random phase, as autorl-worker's
            beat = 0
            while due < end:
                time.sleep(max(0.0, due - time.perf_counter()))
                due += HEARTBEAT_S
                beat += 1
                w0 = time.perf_counter()
                if beat % 2:
                    c.heartbeat(trial.id, wid)
                else:
                    c.add_measurement(trial.id, wid, beat, {"fitness": fitness(trial.parameters)})
                with tally.lock:
                    tally.write_s.append(time.perf_counter() - w0)
            time.sleep(max(0.0, end - time.perf_counter()))
            with tally.lock:
                tally.busy_s += time.perf_counter() - t1
            finished = {"trial_id": trial.id, "metrics": {"fitness": fitness(trial.parameters)}}


def _percentile(values: np.ndarray, q: float) -> float:
    """NaN for no values (trials shorter than a heartbeat post no writes)."""
    return float(np.percentile(values, q)) if values.size else float("nan")


def _metric(url: str, name: str) -> float:
    """One unlabelled sample of the server's /metrics."""
    for line in httpx.get(url + "/metrics").text.splitlines():
        if line.startswith(name + " ") or line.startswith(name + "_total "):
            return float(line.split()[-1])
    return float("nan")


def measure(
    db_url: str, workers: int, trials: int, train: np.ndarray, algorithm: str = "gp_bandit"
) -> dict[str, float]:
    with server_process(db_url) as url:
        sid = server_pid(int(url.rsplit(":", 1)[1]))
        cpu0, own0 = session_cpu_s(sid), own_cpu_s()
        with Client(url) as c:
            study = c.create_study(
                {
                    "name": "scale",
                    "algorithm": algorithm,
                    "parameters": [
                        {"name": f"w{i}", "type": "float", "min": 0, "max": 2} for i in range(DIM)
                    ],
                    "max_trials": trials,
                    "parallel_trials": workers,
                    "executor": EXECUTOR,
                }
            )
        tally, stop = Tally(), threading.Event()
        threads = [
            threading.Thread(target=worker, args=(url, f"w{i}", train, tally, stop), daemon=True)
            for i in range(workers)
        ]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        with Client(url) as c:
            while c.get_study(study.id).state == "running":
                time.sleep(0.25)
            wall = time.perf_counter() - t0
            cpu1, bench_cpu = session_cpu_s(sid), own_cpu_s() - own0
            server_cpu, designer_cpu = cpu1[0] - cpu0[0], cpu1[1] - cpu0[1]
            stop.set()
            for t in threads:
                t.join(timeout=30)
            final = c.all_trials(study.id)
            figures = c.status()
            misses = _metric(url, "autorl_suggestion_misses")
            attempts = _metric(url, "autorl_lease_attempts")
            transactions = _metric(url, "autorl_lease_transactions")
    held = Counter(trial_id for trial_id, _, _ in tally.leases)
    lease = np.asarray(tally.lease_s) * 1000
    write = np.asarray(tally.write_s) * 1000
    return {
        "lease_p50": _percentile(lease, 50),
        "lease_p99": _percentile(lease, 99),
        "write_p50": _percentile(write, 50),
        "write_p99": _percentile(write, 99),
        "idle": tally.idle_fraction(),
        "wall": wall,
        "duplicates": sum(n - 1 for n in held.values() if n > 1),
        "lost": sum(1 for t in final if t.state != "completed"),
        "completed": len(tally.completed),
        "errors": len(tally.errors),
        "batches": figures.suggestions,
        "misses": misses,
        "attempts": attempts,
        "transactions": transactions,
        "server_cpu": server_cpu,
        "designer_cpu": designer_cpu,
        "bench_cpu": bench_cpu,
        "suggest_p50": figures.suggestion_latency_ms.get("p50") or float("nan"),
        "suggest_p99": figures.suggestion_latency_ms.get("p99") or float("nan"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--workers", type=int, default=100)
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--train", type=float, nargs=2, default=[2.0, 6.0], metavar=("MIN", "MAX"))
    ap.add_argument(
        "--algorithm",
        default="gp_bandit",
        help="random: the service's own cost, without the GP's (a control)",
    )
    ap.add_argument("--backends", nargs="+", default=["sqlite", "postgresql"])
    args = ap.parse_args()
    train = durations(args.trials, *args.train)
    ideal = ideal_wall(train, args.workers)
    print(
        f"{args.workers} workers, {args.trials}-trial gp_bandit study (parallel_trials="
        f"{args.workers}), training {args.train[0]:g}-{args.train[1]:g} s, heartbeat 1 s; "
        f"ideal wall time {ideal:.1f} s"
    )
    print(
        f"{'backend':<11} {'lease p50':>10} {'lease p99':>10} {'write p50':>10} {'write p99':>10}"
        f" {'idle':>7} {'wall':>7} {'vs ideal':>9} {'dupes':>6} {'lost':>5} {'errors':>6}"
        f" {'suggest p50/p99':>16}"
    )
    for backend in args.backends:
        with throwaway_database(backend, "scale") as url:
            r = measure(url, args.workers, args.trials, train, args.algorithm)
        print(
            f"{backend:<11} {r['lease_p50']:8.1f}ms {r['lease_p99']:8.1f}ms "
            f"{r['write_p50']:8.1f}ms {r['write_p99']:8.1f}ms {r['idle']:7.2%} "
            f"{r['wall']:6.1f}s {r['wall'] / ideal - 1:+8.1%} {r['duplicates']:6d} "
            f"{r['lost']:5d} {r['errors']:6d} {r['suggest_p50']:7.1f}/{r['suggest_p99']:.1f}ms"
        )
        print(
            f"{'':<11} {r['batches']} batches of suggestions, {r['misses']:.0f} leases waited for"
            f" one; {r['attempts']:.0f} lease attempts in {r['transactions']:.0f} transactions;"
            f" CPU s: server {r['server_cpu']:.1f}, designer {r['designer_cpu']:.1f},"
            f" workers {r['bench_cpu']:.1f}"
        )


if __name__ == "__main__":
    main()
