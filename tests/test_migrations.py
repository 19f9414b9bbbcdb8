"""The schema comes only from migrations: they must agree with the models, on every backend."""

from __future__ import annotations

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect, text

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


def test_ids_are_never_reused_and_the_upgrade_keeps_every_row(db_url: str) -> None:
    """Migration 0006 (AUTOINCREMENT on SQLite) rebuilds tables that others refer to: every row
    written at 0005 (plain SQL, in that revision's columns) survives it, and from then on a
    deleted study's id (and its trials') is not given again."""
    from autorl.client import models as wire
    from autorl.server.store import Store
    from autorl.server.suggestions import Suggester

    db = Database(db_url)
    upgrade(db, "0005")
    now = "2026-12-17 00:00:00"
    with db.engine.begin() as conn:  # no ids given: PostgreSQL's sequences hand them out

        def insert(sql: str, **values: object) -> int:
            return int(conn.execute(text(sql + " RETURNING id"), values).scalar_one())

        study = insert(
            "INSERT INTO studies (name, state, goal, metric, algorithm, parameters, max_trials, "
            "parallel_trials, seed, config, created_at, updated_at) VALUES ('kept', 'running', "
            "'maximize', 'fitness', 'random', '[]', 3, 2, 0, '{}', :now, :now)",
            now=now,
        )
        trial_sql = (
            "INSERT INTO trials (study_id, number, state, parameters, is_seed, attempt, "
            "expirations, value, created_at) VALUES (:study, :number, :state, '{}', false, "
            ":number, 0, :value, :now)"
        )
        done = insert(trial_sql, study=study, number=1, state="completed", value=1.0, now=now)
        queued = insert(trial_sql, study=study, number=0, state="queued", value=None, now=now)
        insert(
            "INSERT INTO measurements (trial_id, step, metrics, created_at) VALUES "
            "(:trial, 10, '{\"fitness\": 0.5}', :now)",
            trial=done,
            now=now,
        )
        conn.execute(
            text(
                "INSERT INTO artifacts (trial_id, content, size, sha256, worker_id, created_at) "
                "VALUES (:trial, :blob, 6, :digest, 'w', :now)"
            ),
            {"trial": done, "blob": b"policy", "digest": "0" * 64, "now": now},
        )
    rows = ("studies", "trials", "measurements", "artifacts")

    def counts() -> dict[str, int]:
        with db.engine.connect() as conn:
            return {t: conn.execute(text(f"SELECT count(*) FROM {t}")).scalar_one() for t in rows}

    upgrade(db)
    assert counts() == {"studies": 1, "trials": 2, "measurements": 1, "artifacts": 1}
    store, source = Store(db), Suggester(background=False)
    assert store.get_trial(done).has_artifact and store.get_trial(queued).state == "queued"

    spec = wire.StudySpec.model_validate(
        {
            "name": "newest",
            "algorithm": "random",
            "max_trials": 1,
            "parameters": [{"name": "x", "type": "float", "min": 0, "max": 1}],
        }
    )
    newest = store.create_study(spec)
    (trial,) = store.lease(newest.id, worker_id="w", count=1, source=source)
    store.complete(trial.id, worker_id="w", metrics={"fitness": 1.0})
    store.delete_study(newest.id)
    again = store.create_study(spec)
    (second,) = store.lease(again.id, worker_id="w", count=1, source=source)
    assert again.id > newest.id and second.id > trial.id
    if db.backend == "sqlite":  # the foreign keys are on again, as before the upgrade
        with db.engine.connect() as conn:
            assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
    db.dispose()
