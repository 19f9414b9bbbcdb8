"""studies.requires, workers.capabilities: only workers that can run a study lease its trials

A study names what a worker must have (opaque strings, e.g. `package:my_envs`, `gpu`); a worker
says on POST /work what it has, and the server keeps the last it said so that `status` can tell
a study that no worker can serve.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-18
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # Nullable, no default: the studies that exist require nothing, the workers said nothing.
    with op.batch_alter_table("studies", schema=None) as batch_op:
        batch_op.add_column(sa.Column("requires", sa.JSON(), nullable=True))
    with op.batch_alter_table("workers", schema=None) as batch_op:
        batch_op.add_column(sa.Column("capabilities", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("workers", schema=None) as batch_op:
        batch_op.drop_column("capabilities")
    # (SQLite rebuilds the table to drop a column: it keeps 0006's AUTOINCREMENT.)
    with op.batch_alter_table(
        "studies", schema=None, table_kwargs={"sqlite_autoincrement": True}
    ) as batch_op:
        batch_op.drop_column("requires")
