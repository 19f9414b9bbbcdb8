"""The schema comes only from migrations: they must agree with the models, on every backend."""

from __future__ import annotations

from datetime import datetime, timezone

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import MetaData, inspect, select, text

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
    survives it, and from then on a deleted study's id (and its trials') is not given again."""
    from autorl.client import models as wire
    from autorl.server.store import Store
    from autorl.server.suggestions import Suggester

    db = Database(db_url)
    upgrade(db, "0005")
    store, source = Store(db), Suggester(background=False)

    def spec(name: str) -> wire.StudySpec:
        return wire.StudySpec.model_validate(
            {
                "name": name,
                "algorithm": "random",
                "max_trials": 3,
                "parameters": [{"name": "x", "type": "float", "min": 0, "max": 1}],
            }
        )

    # Rows written as the code of 0005 wrote them, through its tables as they are (today's
    # models have columns that later migrations add): a study, a completed trial with its
    # learning curve and policy, and an active one.
    done, active = _rows_at_0005(db)
    rows = ("studies", "trials", "measurements", "artifacts")

    def counts() -> dict[str, int]:
        with db.engine.connect() as conn:
            return {t: conn.execute(text(f"SELECT count(*) FROM {t}")).scalar_one() for t in rows}

    before = counts()
    upgrade(db)
    assert counts() == before == {"studies": 1, "trials": 2, "measurements": 1, "artifacts": 1}
    assert store.get_trial(done).has_artifact and store.get_trial(active).state == "active"

    newest = store.create_study(spec("newest"))
    (trial,) = store.lease(newest.id, worker_id="w", count=1, source=source)
    store.complete(trial.id, worker_id="w", metrics={"fitness": 1.0})
    store.delete_study(newest.id)
    again = store.create_study(spec("again"))
    (second,) = store.lease(again.id, worker_id="w", count=1, source=source)
    assert again.id > newest.id and second.id > trial.id
    with db.engine.connect() as conn:  # and the foreign keys are on again where they were
        fk = conn.exec_driver_sql("PRAGMA foreign_keys").scalar() if db.backend == "sqlite" else 1
    assert fk == 1
    db.dispose()


def _rows_at_0005(db: Database) -> tuple[int, int]:
    """The rows of one study at revision 0005, written through the reflected tables; the ids
    of its completed and its active trial."""
    from datetime import datetime, timezone

    from sqlalchemy import MetaData, insert

    now = datetime.now(timezone.utc).replace(tzinfo=None)
    tables = MetaData()
    tables.reflect(db.engine, only=["studies", "trials", "measurements", "artifacts"])
    space = [{"name": "x", "type": "float", "min": 0.0, "max": 1.0, "scale": "linear"}]
    with db.engine.begin() as conn:

        def insert_row(table: str, **values: object) -> int:
            key = conn.execute(insert(tables.tables[table]).values(**values)).inserted_primary_key
            assert key is not None
            return int(key[0])

        study = insert_row(
            "studies",
            name="kept",
            state="running",
            goal="maximize",
            metric="fitness",
            algorithm="random",
            parameters=space,
            max_trials=3,
            parallel_trials=10,
            seed=0,
            config={},
            created_at=now,
            updated_at=now,
        )
        trial_ids = [
            insert_row(
                "trials",
                study_id=study,
                number=number,
                state=state,
                parameters={"x": 0.5},
                is_seed=False,
                worker_id="w",
                attempt=1,
                expirations=0,
                lease_expires_at=now,
                created_at=now,
                started_at=now,
                completed_at=now if state == "completed" else None,
                metrics={"fitness": 1.0} if state == "completed" else None,
                value=1.0 if state == "completed" else None,
            )
            for number, state in enumerate(("completed", "active"))
        ]
        done, active = trial_ids
        conn.execute(
            insert(tables.tables["measurements"]).values(
                trial_id=done, step=1, metrics={"fitness": 0.5}, created_at=now
            )
        )
        conn.execute(
            insert(tables.tables["artifacts"]).values(
                trial_id=done,
                content=b"policy",
                size=6,
                sha256="0" * 64,
                worker_id="w",
                created_at=now,
            )
        )
    return done, active


def test_studies_stopped_by_the_old_median_rule_keep_it_as_median_best(db_url: str) -> None:
    """Migration 0009: `median` now names Vizier's rule; a stored study keeps the rule it ran."""
    db = Database(db_url)
    upgrade(db, "0008")
    old = MetaData()  # the tables as they are at 0008 (0009 moves data only)
    old.reflect(db.engine)
    studies = old.tables["studies"]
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
                    updated_at=datetime.now(timezone.utc),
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
