"""Baseline: the schema of the releases before migrations (``create_all`` of 0.1.0).

Revision ID: 0001_baseline
Revises: (none)
Create Date: 2026-12-24

A database written before migrations has these tables and no ``alembic_version``;
``skycast db upgrade`` stamps it with this revision (service.db.schema).  Its downgrade
is refused: below the baseline there is no schema, only the loss of every table.
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from service.db.schema import IrreversibleMigrationError

revision: str = "0001_baseline"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "plans",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("id", sa.String(length=32), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("method", sa.String(length=16), nullable=False),
        sa.Column("request", sa.JSON(), nullable=False),
        sa.Column("result", sa.JSON(), nullable=False),
        sa.PrimaryKeyConstraint("pk"),
    )
    op.create_index(op.f("ix_plans_id"), "plans", ["id"], unique=True)
    op.create_table(
        "sessions",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("id", sa.String(length=32), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("config", sa.JSON(), nullable=False),
        sa.Column("slots", sa.Integer(), nullable=False),
        sa.Column("status", sa.String(length=16), nullable=False),
        sa.Column("ended_at", sa.DateTime(timezone=True), nullable=True),
        sa.PrimaryKeyConstraint("pk"),
    )
    op.create_index(op.f("ix_sessions_id"), "sessions", ["id"], unique=True)
    op.create_table(
        "uploads",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("id", sa.String(length=32), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("vehicle", sa.String(length=64), nullable=False),
        sa.Column("plan_id", sa.String(length=32), nullable=False),
        sa.Column("outcome", sa.String(length=32), nullable=False),
        sa.Column("origin", sa.JSON(), nullable=False),
        sa.Column("report", sa.JSON(), nullable=False),
        sa.PrimaryKeyConstraint("pk"),
    )
    op.create_index(op.f("ix_uploads_id"), "uploads", ["id"], unique=True)
    op.create_index(op.f("ix_uploads_vehicle"), "uploads", ["vehicle"], unique=False)
    op.create_table(
        "vehicle_claims",
        sa.Column("vehicle", sa.String(length=64), nullable=False),
        sa.Column("session_id", sa.String(length=32), nullable=False),
        sa.Column("flight_id", sa.String(length=32), nullable=False),
        sa.Column("owner", sa.String(length=64), nullable=False),
        sa.Column("epoch", sa.Integer(), nullable=False),
        sa.Column("claimed_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("renewed_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("vehicle"),
        sa.UniqueConstraint("flight_id"),
    )
    op.create_table(
        "flights",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("id", sa.String(length=32), nullable=False),
        sa.Column("session_pk", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.String(length=32), nullable=False),
        sa.Column("vehicle", sa.String(length=64), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("ended_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("state", sa.String(length=16), nullable=False),
        sa.Column("request", sa.JSON(), nullable=False),
        sa.Column("snapshot", sa.JSON(), nullable=True),
        sa.Column("view", sa.JSON(), nullable=False),
        sa.Column("abort_action", sa.String(length=8), nullable=True),
        sa.ForeignKeyConstraint(["session_pk"], ["sessions.pk"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("pk"),
    )
    op.create_index(op.f("ix_flights_id"), "flights", ["id"], unique=True)
    op.create_index(op.f("ix_flights_session_id"), "flights", ["session_id"], unique=False)
    op.create_index(op.f("ix_flights_session_pk"), "flights", ["session_pk"], unique=False)
    op.create_index(op.f("ix_flights_state"), "flights", ["state"], unique=False)
    op.create_index(op.f("ix_flights_vehicle"), "flights", ["vehicle"], unique=False)
    op.create_table(
        "session_slots",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("session_pk", sa.Integer(), nullable=False),
        sa.Column("slot", sa.Integer(), nullable=False),
        sa.Column("body_sha256", sa.String(length=64), nullable=False),
        sa.Column("body", sa.JSON(), nullable=False),
        sa.Column("breaking_point_m", sa.JSON(), nullable=False),
        sa.Column("power_w", sa.JSON(), nullable=False),
        sa.Column("rates_bps_hz", sa.JSON(), nullable=False),
        sa.Column("slot_rate_bps_hz", sa.Float(), nullable=False),
        sa.Column("total_rate_bps_hz", sa.Float(), nullable=False),
        sa.Column("end_miss_m", sa.Float(), nullable=False),
        sa.Column("decided_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["session_pk"], ["sessions.pk"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("pk"),
        sa.UniqueConstraint("session_pk", "slot", name="uq_session_slot"),
    )
    op.create_index(
        op.f("ix_session_slots_session_pk"), "session_slots", ["session_pk"], unique=False
    )


def downgrade() -> None:
    raise IrreversibleMigrationError(
        "0001_baseline is the first schema: downgrading it would drop every table and "
        "every plan, session and flight in them; restore a backup taken before the "
        "upgrade instead"
    )
