"""The schema comes only from migrations: they must agree with the models, on every backend."""

from __future__ import annotations

from datetime import datetime, timezone

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect, select, text

from autorl.server.db import Database, current_revision, ensure_schema, head_revision, upgrade
from autorl.server.errors import SchemaOutdatedError
from autorl.server.models import Base


def test_migrations_match_models(db_url: str) -> None:
    db = Database(db_url)
    upgrade(db)
    with db.engine.connect() as conn:
        ctx = MigrationContext.configure(conn, opts={"compare_type": True})
        diff = compare_metadata(ctx, Base.metadata)
    db.dispose()
    assert diff == []


def test_empty_database_is_upgraded_on_start(db_url: str) -> None:
    db = Database(db_url)
    ensure_schema(db)
    assert current_revision(db) == head_revision(db)
    assert {"studies", "trials", "measurements", "artifacts", "workers"} <= set(
        inspect(db.engine).get_table_names()
    )
    ensure_schema(db)  # a second start changes nothing
    db.dispose()


def test_outdated_database_is_refused_with_the_fix(db_url: str) -> None:
    db = Database(db_url)
    upgrade(db)
    with db.engine.begin() as conn:
        conn.execute(text("UPDATE alembic_version SET version_num = 'old0'"))
    with pytest.raises(SchemaOutdatedError, match="autorl db upgrade"):
        ensure_schema(db)
    db.dispose()


def test_foreign_database_is_refused(sqlite_url: str) -> None:
    db = Database(sqlite_url)
    with db.engine.begin() as conn:
        conn.execute(text("CREATE TABLE payroll (id INTEGER)"))
    with pytest.raises(SchemaOutdatedError, match="no autorl schema"):
        ensure_schema(db)
    db.dispose()


def test_studies_stopped_by_the_old_median_rule_keep_it_as_median_best(db_url: str) -> None:
    """Migration 0007: `median` now names Vizier's rule; a stored study keeps the rule it ran."""
    db = Database(db_url)
    upgrade(db, "0006")
    studies = Base.metadata.tables["studies"]  # unchanged since 0006: 0007 moves data only
    with db.engine.begin() as conn:
        for name, rule in (("old", "median"), ("other", "asha"), ("plain", None)):
            conn.execute(
                studies.insert().values(
                    name=name,
                    goal="maximize",
                    metric="fitness",
                    algorithm="random",
                    parameters=[],
                    max_trials=1,
                    parallel_trials=1,
                    seed=0,
                    config={},
                    state="running",
                    created_at=datetime.now(timezone.utc),
                    early_stopping=None if rule is None else {"rule": rule, "grace_steps": 5},
                )
            )
    upgrade(db)
    with db.engine.begin() as conn:
        rows = conn.execute(select(studies.c.name, studies.c.early_stopping)).all()
    assert dict(rows) == {
        "old": {"rule": "median_best", "grace_steps": 5},
        "other": {"rule": "asha", "grace_steps": 5},
        "plain": None,
    }
    db.dispose()
