"""A database that is frozen or locked costs a request seconds and a 503, never a hang or a 500
(issue 18, item 8): connect, statement and pool timeouts, /healthz that answers without the
database and /readyz that asks it. Real server processes; PostgreSQL really stopped (SIGSTOP),
SQLite really locked by another connection. The limits are set small through settings."""

from __future__ import annotations

import os
import signal
import sqlite3
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
from sqlalchemy import create_engine, text

from helpers import PostgresCluster, server_process

LIMITS = {
    "AUTORL_DB_STATEMENT_TIMEOUT_S": "1",
    "AUTORL_DB_POOL_TIMEOUT_S": "1",
    "AUTORL_DB_CONNECT_TIMEOUT_S": "2",
    "AUTORL_DB_POOL_SIZE": "2",  # 2 + 4 overflow: ten requests at once exhaust it
}
STUDY = {"name": "s", "algorithm": "random", "parameters": [], "max_trials": 1}


def _timed(method: str, url: str, **kw: object) -> tuple[int, str, float]:
    start = time.monotonic()
    r = httpx.request(method, url, timeout=20, **kw)  # type: ignore[arg-type]
    code = r.json().get("code", "") if r.headers.get("content-type") == "application/json" else ""
    return r.status_code, code, time.monotonic() - start


def _burst(method: str, url: str, n: int, **kw: object) -> list[tuple[int, str, float]]:
    with ThreadPoolExecutor(n) as pool:
        return list(pool.map(lambda _: _timed(method, url, **kw), range(n)))


def _wait_ready(base: str) -> None:
    deadline = time.monotonic() + 30
    while httpx.get(f"{base}/readyz", timeout=5).status_code != 200:
        assert time.monotonic() < deadline, "the server did not become ready again"
        time.sleep(0.2)


def test_a_frozen_postgresql_is_a_quick_503(postgres: PostgresCluster) -> None:
    url = postgres.new_database()
    dbname = url.rsplit("/", 1)[1]
    with server_process(url, env=LIMITS) as base:
        assert httpx.post(f"{base}/api/v1/studies", json=STUDY).status_code == 201
        admin = create_engine(postgres.admin_url)
        with admin.connect() as conn:
            backends = list(
                conn.execute(
                    text("SELECT pid FROM pg_stat_activity WHERE datname = :d"), {"d": dbname}
                ).scalars()
            )
        admin.dispose()
        postmaster = int((postgres.data / "postmaster.pid").read_text().split()[0])
        frozen = [postmaster, *backends]
        assert backends, "the server holds no connection to stop"
        for pid in frozen:
            os.kill(pid, signal.SIGSTOP)
        try:
            live = _timed("GET", f"{base}/healthz")
            assert live[0] == 200 and live[2] < 5, live
            ready = _timed("GET", f"{base}/readyz")
            assert ready[:2] == (503, "unavailable") and ready[2] < 10, ready
            # More requests than connections: some wait for a connection of the pool, the
            # others for a frozen one; each answers 503 within seconds, none 500.
            answers = _burst("GET", f"{base}/api/v1/studies", 10)
            assert all(a[:2] == (503, "unavailable") for a in answers), answers
            assert max(a[2] for a in answers) < 15, answers
            assert _timed("GET", f"{base}/healthz")[0] == 200
        finally:
            for pid in frozen:
                os.kill(pid, signal.SIGCONT)
        _wait_ready(base)
        assert httpx.get(f"{base}/api/v1/studies").json()["total"] == 1


def test_a_locked_sqlite_file_is_a_quick_503(tmp_path: Path) -> None:
    db = tmp_path / "autorl.db"
    with server_process(f"sqlite:///{db}", env=LIMITS) as base:
        assert httpx.post(f"{base}/api/v1/studies", json=STUDY).status_code == 201
        holder = sqlite3.connect(db, isolation_level=None)
        holder.execute("BEGIN EXCLUSIVE")  # another process's writer that does not let go
        try:
            answers = _burst("POST", f"{base}/api/v1/studies", 6, json={**STUDY, "name": "t"})
            assert all(a[:2] == (503, "unavailable") for a in answers), answers
            assert max(a[2] for a in answers) < 15, answers
            assert _timed("GET", f"{base}/healthz")[0] == 200
        finally:
            holder.execute("ROLLBACK")
            holder.close()
        _wait_ready(base)
        assert httpx.post(f"{base}/api/v1/studies", json={**STUDY, "name": "t"}).status_code == 201
