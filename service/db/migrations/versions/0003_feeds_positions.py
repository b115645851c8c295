"""Position feeds (issue 23): each user's latest fix, a bounded history, wall-clock leases.

Revision ID: 0003_feeds_positions
Revises: 0002_kinplan_slot_kinematics
Create Date: 2026-12-24

New tables only: every existing row reads back unchanged.  The downgrade drops them
(the positions are reports of the moment; the sessions and their decisions stay).
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003_feeds_positions"
down_revision: str | None = "0002_kinplan_slot_kinematics"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _fix_columns() -> list[sa.Column[float] | sa.Column[str]]:
    return [
        sa.Column("source", sa.String(length=16), nullable=False),
        sa.Column("time_s", sa.Float(), nullable=False),
        sa.Column("received_s", sa.Float(), nullable=False),
        sa.Column("lat_deg", sa.Float(), nullable=True),
        sa.Column("lon_deg", sa.Float(), nullable=True),
        sa.Column("alt_m", sa.Float(), nullable=True),
        sa.Column("east_m", sa.Float(), nullable=True),
        sa.Column("north_m", sa.Float(), nullable=True),
        sa.Column("accuracy_m", sa.Float(), nullable=True),
        sa.Column("speed_mps", sa.Float(), nullable=True),
    ]


def upgrade() -> None:
    op.create_table(
        "feed_fixes",
        sa.Column("user", sa.String(length=128), nullable=False),
        *_fix_columns(),
        sa.PrimaryKeyConstraint("user"),
    )
    op.create_table(
        "feed_fix_history",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("user", sa.String(length=128), nullable=False),
        *_fix_columns(),
        sa.PrimaryKeyConstraint("pk"),
    )
    op.create_index("ix_feed_fix_history_user_pk", "feed_fix_history", ["user", "pk"])
    op.create_table(
        "session_clocks",
        sa.Column("session_pk", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.String(length=32), nullable=False),
        sa.Column("owner", sa.String(length=64), nullable=True),
        sa.Column("epoch", sa.Integer(), nullable=False),
        sa.Column("renewed_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("finished", sa.Boolean(), nullable=False),
        sa.ForeignKeyConstraint(["session_pk"], ["sessions.pk"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("session_pk"),
        sa.UniqueConstraint("session_id"),
    )


def downgrade() -> None:
    op.drop_table("session_clocks")
    op.drop_index("ix_feed_fix_history_user_pk", table_name="feed_fix_history")
    op.drop_table("feed_fix_history")
    op.drop_table("feed_fixes")
