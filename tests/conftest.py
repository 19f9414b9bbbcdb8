from __future__ import annotations

import os
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest

import autorl.server
from autorl.server.db import Database, ensure_schema
from autorl.server.store import Store
from helpers import ROOT, PostgresCluster, server_process

BACKENDS = ["sqlite", "postgresql"]


def pytest_configure(config: pytest.Config) -> None:
    """Refuse to run on an install that predates a module: its tests would fail to import it."""
    missing = unlinked_modules()
    if missing:
        raise pytest.UsageError(
            f"the editable install has no link for {', '.join(missing[:3])}"
            f"{' ...' if len(missing) > 3 else ''}: run `bash scripts/setup.sh` again"
        )


def unlinked_modules() -> list[str]:
    """Modules of the source tree that the editable install cannot import yet.

    scripts/setup.sh installs autorl in setuptools' strict editable mode: a tree of links, one
    per file that existed at install time, under build/. A module added since is not there.
    """
    tree = Path(autorl.server.__file__).parents[1]  # .../autorl, in the link tree or not
    if not tree.parent.name.startswith("__editable__"):
        return []
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return [
        str(path.relative_to(ROOT))
        for package, folder in pyproject["tool"]["setuptools"]["package-dir"].items()
        for path in sorted((ROOT / folder).rglob("*.py"))
        if not (tree.parent / package.replace(".", "/") / path.relative_to(ROOT / folder)).exists()
    ]


@pytest.fixture(scope="session")
def postgres() -> Iterator[PostgresCluster]:
    """One PostgreSQL cluster per test process (scripts/test.sh runs 3); each test gets its own
    database in it."""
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
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """A fresh, empty database on each backend (a PostgreSQL one dropped after the test)."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'autorl.db'}"
        return
    cluster = request.getfixturevalue("postgres")
    url = cluster.new_database()
    yield url
    cluster.drop_database(url)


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
