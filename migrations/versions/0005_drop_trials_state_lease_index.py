"""trials: drop the (state, lease_expires_at) index, so that heartbeats are HOT updates

A heartbeat changes only `lease_expires_at`. With that column in an index, PostgreSQL could not
update the row in place (a heap-only tuple): every heartbeat added an entry to each of the
table's six indexes. Measured on 100 active trials, 2000 heartbeats: 0 HOT updates with the
index, 1998 without it (pg_stat_user_tables). No query needs it:
the expired trials of a study are found through (study_id, state), and the sweep of stopped
studies' trials goes through the same index.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-15
"""

from __future__ import annotations

from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.drop_index("ix_trials_state_lease", table_name="trials")


def downgrade() -> None:
    op.create_index("ix_trials_state_lease", "trials", ["state", "lease_expires_at"])
