from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from autorl.server.db import Database, ensure_schema
from autorl.server.store import Store
from helpers import PostgresCluster, server_process

BACKENDS = ["sqlite", "postgresql"]


@pytest.fixture(scope="session")
def postgres() -> Iterator[PostgresCluster]:
    """One PostgreSQL cluster for the whole run; each test gets its own database in it."""
    try:
        cluster = PostgresCluster()
        cluster.start()
    except (FileNotFoundError, OSError) as exc:
        if os.environ.get("CI"):
            raise
        pytest.skip(f"PostgreSQL is not available here: {exc}")
    yield cluster
    cluster.stop()


@pytest.fixture(params=BACKENDS)
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """A fresh, empty database on each backend."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'autorl.db'}"
    return request.getfixturevalue("postgres").new_database()


@pytest.fixture
def sqlite_url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'autorl.db'}"


@pytest.fixture
def store(db_url: str) -> Iterator[Store]:
    """A store on a fresh database of each backend (test_store.py has its own, with a clock)."""
    db = Database(db_url)
    ensure_schema(db)
    yield Store(db, lease_seconds=60)
    db.dispose()


@pytest.fixture
def server(db_url: str) -> Iterator[str]:
    """A real `autorl server` process on a free port, on each backend."""
    with server_process(db_url) as url:
        yield url
