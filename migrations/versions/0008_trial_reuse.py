"""trials.fingerprint, reused_from, waiting_for: a training done once is reused, never redone

`fingerprint` names what a trial trains (the worker's digest of task, algorithm, effective
hyperparameters, reward weights, budget, seeds, evaluation and software versions); a trial
whose training is already in the database reuses that result (`reused_from`), and one whose
twin is training right now waits for it (`waiting_for`) instead of training it twice. Plain
integers, no foreign keys: the twin may live in another study, whose deletion must not touch
this one's rows (a dangling id reads as "no twin").

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("trials", schema=None) as batch_op:
        batch_op.add_column(sa.Column("fingerprint", sa.String(length=64), nullable=True))
        batch_op.add_column(sa.Column("reused_from", sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column("waiting_for", sa.Integer(), nullable=True))
        batch_op.create_index("ix_trials_fingerprint", ["fingerprint"], unique=False)


def downgrade() -> None:
    with op.batch_alter_table("trials", schema=None) as batch_op:
        batch_op.drop_index("ix_trials_fingerprint")
        batch_op.drop_column("waiting_for")
        batch_op.drop_column("reused_from")
        batch_op.drop_column("fingerprint")
