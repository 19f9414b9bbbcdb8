"""studies.population, population_events: population-based training (PBT, PB2) of a study's
trials

`studies.population` keeps the study's rule (the wire Population; NULL: none, as every study
before it). `population_events` keeps each decision for a member's report: continue or exploit,
the parameters before and after, the donor and its checkpoint's step, the member's generation:
its lineage. One per member and step (unique), so two servers never decide twice.
`checkpoints.source_trial_id` names the member an exploit copied a checkpoint from.

Revision ID: 0011
Revises: 0010
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0011"
down_revision = "0010"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("studies", schema=None) as batch_op:
        batch_op.add_column(sa.Column("population", sa.JSON(), nullable=True))
    with op.batch_alter_table("checkpoints", schema=None) as batch_op:
        batch_op.add_column(sa.Column("source_trial_id", sa.Integer(), nullable=True))
    op.create_table(
        "population_events",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("study_id", sa.Integer(), nullable=False),
        sa.Column("trial_id", sa.Integer(), nullable=False),
        sa.Column("step", sa.Integer(), nullable=False),
        sa.Column("bucket", sa.Integer(), nullable=False),
        sa.Column("action", sa.String(length=16), nullable=False),
        sa.Column("generation", sa.Integer(), nullable=False),
        sa.Column("parameters_before", sa.JSON(), nullable=False),
        sa.Column("parameters", sa.JSON(), nullable=False),
        sa.Column("reason", sa.Text(), nullable=False),
        sa.Column("fitness", sa.Float(), nullable=True),
        sa.Column("source_trial_id", sa.Integer(), nullable=True),
        sa.Column("source_step", sa.Integer(), nullable=True),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.ForeignKeyConstraint(["study_id"], ["studies.id"], ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["trial_id"], ["trials.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("trial_id", "step", name="uq_population_events_trial_step"),
        sqlite_autoincrement=True,
    )
    op.create_index(
        "ix_population_events_study", "population_events", ["study_id", "id"], unique=False
    )


def downgrade() -> None:
    op.drop_index("ix_population_events_study", table_name="population_events")
    op.drop_table("population_events")
    with op.batch_alter_table("checkpoints", schema=None) as batch_op:
        batch_op.drop_column("source_trial_id")
    with op.batch_alter_table("studies", schema=None) as batch_op:
        batch_op.drop_column("population")
