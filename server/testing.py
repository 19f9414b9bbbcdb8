"""Tools for testing and benchmarking a live service: a throw-away PostgreSQL cluster and
simulated workers that hammer a server.

Used by the test suite and by bench/; they live in the package (not in tests/) so that the
benches import them without touching sys.path. Nothing in the service imports this module.
The simulated workers run as a script too, for the multi-process tests:

    python -m autorl.server.testing URL[,URL...] STUDY_ID THREADS PREFIX OUT.json
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from autorl.client import Client

from .process import free_port

__all__ = ["PostgresCluster", "Tally", "run_threads", "simulated_worker"]


def _pg_bin(name: str) -> str:
    found = shutil.which(name)
    if found:
        return found
    for candidate in sorted(Path("/usr/lib/postgresql").glob(f"*/bin/{name}"), reverse=True):
        return str(candidate)
    raise FileNotFoundError(f"PostgreSQL's {name} is not installed")


class PostgresCluster:
    """A throw-away PostgreSQL cluster. As root it runs as the `postgres` user, which PostgreSQL
    insists on. It listens on `host` (loopback by default), in the network namespace `netns` if
    one is given (tests/test_network.py); databases are created through its Unix socket, which
    every namespace reaches."""

    def __init__(self, *, host: str = "127.0.0.1", netns: str | None = None) -> None:
        self.dir = Path(tempfile.mkdtemp(prefix="autorl-pg-"))
        self.port = free_port()
        self.host = host
        self._netns = ["ip", "netns", "exec", netns] if netns else []
        self._as_postgres = os.geteuid() == 0
        if self._as_postgres:
            shutil.chown(self.dir, "postgres")
        self.data = self.dir / "data"
        self._n = 0

    def _run(self, *cmd: str) -> None:
        prefix = ["runuser", "-u", "postgres", "--"] if self._as_postgres else []
        subprocess.run([*self._netns, *prefix, *cmd], check=True, capture_output=True, cwd="/tmp")

    def start(self) -> None:
        self._run(
            _pg_bin("initdb"), "-D", str(self.data), "-U", "postgres", "--auth=trust", "-E", "UTF8"
        )
        if self.host != "127.0.0.1":  # initdb trusts loopback only: the namespaces' subnet too
            with (self.data / "pg_hba.conf").open("a") as f:
                f.write("host all all samenet trust\n")
        opts = (
            f"-p {self.port} -k {self.dir} -c listen_addresses={self.host} -c fsync=off "
            "-c synchronous_commit=off -c full_page_writes=off -c max_connections=400"
        )
        self._run(
            _pg_bin("pg_ctl"),
            "-D",
            str(self.data),
            "-o",
            opts,
            "-w",
            "-t",
            "60",
            "-l",
            str(self.dir / "log"),
            "start",
        )

    def stop(self) -> None:
        try:
            self._run(_pg_bin("pg_ctl"), "-D", str(self.data), "-m", "immediate", "stop")
        finally:
            shutil.rmtree(self.dir, ignore_errors=True)

    @property
    def admin_url(self) -> str:
        return f"postgresql+psycopg://postgres@{self.host}:{self.port}/postgres"

    def _admin(self, statement: str) -> None:
        """One statement through the cluster's Unix socket (reached from every namespace)."""
        import psycopg

        with psycopg.connect(
            f"host={self.dir} port={self.port} user=postgres", autocommit=True
        ) as conn:
            conn.execute(statement)

    def new_database(self) -> str:
        self._n += 1
        name = f"autorl_test_{os.getpid()}_{self._n}"
        self._admin(f'CREATE DATABASE "{name}"')
        return f"postgresql+psycopg://postgres@{self.host}:{self.port}/{name}"

    def drop_database(self, url: str) -> None:
        """Drop a database of new_database's, cutting its connections. Each is a copy of the
        template (about 8 MB): the suite's 170-odd, kept, were 1.5 GB or more written to disk and
        a cluster removal that waited 80 s at the end of the suite."""
        name = url.rsplit("/", 1)[1]
        self._admin(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@contextlib.contextmanager
def throwaway_database(backend: str, name: str = "autorl") -> Iterator[str]:
    """The URL of an empty database on `backend`: a SQLite file `name`.db in a new temporary
    folder, or a database in a throw-away PostgreSQL cluster, stopped when the block ends."""
    if backend == "sqlite":
        yield f"sqlite:///{Path(tempfile.mkdtemp()) / f'{name}.db'}"
        return
    cluster = PostgresCluster()
    cluster.start()
    try:
        yield cluster.new_database()
    finally:
        cluster.stop()


# --- simulated workers: lease -> measure -> complete, as fast as they can -----------------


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


def main(argv: list[str]) -> None:
    url, study, n, prefix, out = argv[:5]
    result = run_threads(url.split(","), int(study), int(n), prefix)
    Path(out).write_text(json.dumps({"leases": result.leases, "errors": result.errors}))


if __name__ == "__main__":
    main(sys.argv[1:])
