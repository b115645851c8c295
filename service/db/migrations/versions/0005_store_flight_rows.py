"""Linear flight records: a flight's targets, decisions and events as rows.

Revision ID: 0005_store_flight_rows
Revises: 0004_planfly_plan_flights
Create Date: 2026-12-24

Until now each flight event stored the whole view and snapshot again (targets, decisions
and events included), so a long flight cost the square of its length.  This revision adds
``flight_slots`` (one row per flight and slot: the view's target row, the snapshot's
target record and decision) and ``flight_events`` (the view's events, appended once), and
converts every stored flight: its blobs keep every other key, with markers where the rows
now stand (:mod:`service.db.flight_layout`).  Each flight reads back exactly as before.

The downgrade is safe: it writes each flight's whole view and snapshot back into its
blobs from the rows (what the previous release reads) and drops the two tables.  Events
older than a view's window (kept by the rows, never by the blobs) are not carried down.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import sqlalchemy as sa
from alembic import op

from service.db import flight_layout

revision: str = "0005_store_flight_rows"
down_revision: str | None = "0004_planfly_plan_flights"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_flights = sa.table(
    "flights", sa.column("pk", sa.Integer), sa.column("view", sa.JSON),
    sa.column("snapshot", sa.JSON),
)  # fmt: skip
_slots = sa.table(
    "flight_slots", sa.column("flight_pk", sa.Integer), sa.column("slot", sa.Integer),
    sa.column("target", sa.JSON), sa.column("record", sa.JSON), sa.column("decision", sa.JSON),
)  # fmt: skip
_events = sa.table(
    "flight_events", sa.column("flight_pk", sa.Integer), sa.column("seq", sa.Integer),
    sa.column("event", sa.JSON),
)  # fmt: skip


def _key(event: dict[str, Any]) -> str:
    import json

    return json.dumps(event, sort_keys=True, separators=(",", ":"), default=str)


def upgrade() -> None:
    op.create_table(
        "flight_slots",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("flight_pk", sa.Integer(), nullable=False),
        sa.Column("slot", sa.Integer(), nullable=False),
        sa.Column("target", sa.JSON(), nullable=True),
        sa.Column("record", sa.JSON(), nullable=True),
        sa.Column("decision", sa.JSON(), nullable=True),
        sa.ForeignKeyConstraint(["flight_pk"], ["flights.pk"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("pk"),
        sa.UniqueConstraint("flight_pk", "slot", name="uq_flight_slot"),
    )
    op.create_table(
        "flight_events",
        sa.Column("pk", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("flight_pk", sa.Integer(), nullable=False),
        sa.Column("seq", sa.Integer(), nullable=False),
        sa.Column("event", sa.JSON(), nullable=False),
        sa.ForeignKeyConstraint(["flight_pk"], ["flights.pk"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("pk"),
        sa.UniqueConstraint("flight_pk", "seq", name="uq_flight_event"),
    )
    conn = op.get_bind()
    for pk, view, snapshot in conn.execute(sa.select(_flights)).all():
        parts = flight_layout.split(view, snapshot)
        events = flight_layout.split_events(parts, [], _key)
        slots = [
            {"flight_pk": pk, "slot": n, **{c: docs.get(c) for c in flight_layout.SLOT_COLUMNS}}
            for n, docs in sorted(parts.slots.items())
        ]
        if slots:
            conn.execute(_slots.insert(), slots)
        if events:
            conn.execute(
                _events.insert(),
                [{"flight_pk": pk, "seq": i, "event": e} for i, e in enumerate(events, 1)],
            )
        conn.execute(
            _flights.update()
            .where(_flights.c.pk == pk)
            .values(view=parts.view, snapshot=parts.snapshot)
        )


def downgrade() -> None:
    conn = op.get_bind()
    for pk, view, snapshot in conn.execute(sa.select(_flights)).all():
        slots: dict[int, dict[str, Any]] = {}
        for row in conn.execute(sa.select(_slots).where(_slots.c.flight_pk == pk)):
            slots[row.slot] = {
                c: getattr(row, c)
                for c in flight_layout.SLOT_COLUMNS
                if getattr(row, c) is not None
            }
        events = [
            r.event
            for r in conn.execute(
                sa.select(_events.c.event).where(_events.c.flight_pk == pk).order_by(_events.c.seq)
            )
        ]
        whole_view, whole_snapshot = flight_layout.join(view, snapshot, slots, events)
        conn.execute(
            _flights.update()
            .where(_flights.c.pk == pk)
            .values(view=whole_view, snapshot=whole_snapshot)
        )
    op.drop_table("flight_events")
    op.drop_table("flight_slots")
