"""trials (study_id, completed_at) index: a snapshot reads the trials finished since its last

Without it SQLite answered "this study's trials finished since t" from (study_id, state), a scan
of every finished trial of the study on each snapshot: the one cost of the lease path that grew
with the study (bench/flat.py).

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-15
"""

from __future__ import annotations

from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_index("ix_trials_study_completed", "trials", ["study_id", "completed_at"])


def downgrade() -> None:
    op.drop_index("ix_trials_study_completed", table_name="trials")
