"""Issue 21: ``session_slots.kinematics``, a decided slot's velocity and trajectory samples.

Revision ID: 0002_kinplan_slot_kinematics
Revises: 0001_baseline
Create Date: 2026-12-24

Nullable JSON: sessions without kinematics (every session before issue 21) store
null and answer exactly as before.  Downgrade drops the column (the kinematic
sessions' trajectories are lost; their breaking points and powers stay).
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002_kinplan_slot_kinematics"
down_revision: str | None = "0001_baseline"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("session_slots") as batch:
        batch.add_column(sa.Column("kinematics", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("session_slots") as batch:
        batch.drop_column("kinematics")
