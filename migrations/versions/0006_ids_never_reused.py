"""studies, trials, measurements: ids are never reused (SQLite AUTOINCREMENT)

SQLite gives a new row the largest id in the table plus one, so after a delete of the newest
study the next one got its id, and the caches that a running server keeps per study id (its
suggestion batches, designers, histories) and a client's idea of "study 7" took the new study
for the deleted one: a study created after a delete was never handed out. AUTOINCREMENT makes
SQLite remember the largest id ever given (in sqlite_sequence). The tables are rebuilt (batch
mode; autorl.server.db.upgrade turns foreign keys off around it, so the copy keeps every row).
(Ids deleted before this upgrade above the largest one left may be given once more.)
PostgreSQL's sequences never reuse an id: nothing to do there.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-17
"""

from __future__ import annotations

from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None

# Parents before children, so each copy finds its parents' rows in place.
TABLES = ("studies", "trials", "measurements")


def _rebuild(autoincrement: bool) -> None:
    if op.get_bind().dialect.name != "sqlite":
        return
    for table in TABLES:
        with op.batch_alter_table(
            table, recreate="always", table_kwargs={"sqlite_autoincrement": autoincrement}
        ):
            pass


def upgrade() -> None:
    _rebuild(True)


def downgrade() -> None:
    _rebuild(False)
