"""Offline plans flown live (issue 21): which session each plan's flight is.

Revision ID: 0004_planfly_plan_flights
Revises: 0003_feeds_positions
Create Date: 2026-12-25

A new table only: every existing row reads back unchanged.  Its rows are written with
their session, so every replica (and a restarted one) answers ``GET /v1/plans/{id}/flight``
and ``/abort``, and the instance holding the vehicle's claim after a take-over keeps
feeding the plan's slots.  The downgrade drops it (the sessions and their flights stay,
as plain sessions: their plan flights are no longer found from the plan).
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004_planfly_plan_flights"
down_revision: str | None = "0003_feeds_positions"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "plan_flights",
        sa.Column("session_pk", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.String(length=32), nullable=False),
        sa.Column("plan_id", sa.String(length=32), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["session_pk"], ["sessions.pk"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("session_pk"),
        sa.UniqueConstraint("session_id"),
    )
    op.create_index("ix_plan_flights_plan_id", "plan_flights", ["plan_id"])


def downgrade() -> None:
    op.drop_index("ix_plan_flights_plan_id", table_name="plan_flights")
    op.drop_table("plan_flights")
