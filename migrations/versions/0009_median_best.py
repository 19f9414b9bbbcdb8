"""studies made with early stopping "median" keep the rule they ran under, now "median_best"

`median` is now Google Vizier's median stopping rule as published (the median of the running
averages of completed trials); the rule autorl ran under that name before (the median of every
trial's best so far, running ones included, which stops more) is `median_best`
(server/designers/stopping.py). A study's rule must not change under it mid-run, and a finished
study's record must say what stopped its trials, so the stored ones are renamed.

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-17
"""

from __future__ import annotations

import json

import sqlalchemy as sa
from alembic import op

revision = "0009"
down_revision = "0008"
branch_labels = None
depends_on = None

_studies = sa.table("studies", sa.column("id", sa.Integer), sa.column("early_stopping", sa.JSON))


def _rename(old: str, new: str) -> None:
    conn = op.get_bind()
    rows = conn.execute(sa.select(_studies.c.id, _studies.c.early_stopping)).all()
    for study_id, stopping in rows:
        if isinstance(stopping, str):  # a driver that hands JSON back as text
            stopping = json.loads(stopping)
        if isinstance(stopping, dict) and stopping.get("rule") == old:
            conn.execute(
                _studies.update()
                .where(_studies.c.id == study_id)
                .values(early_stopping={**stopping, "rule": new})
            )


def upgrade() -> None:
    _rename("median", "median_best")


def downgrade() -> None:
    _rename("median_best", "median")
