"""Flights: the row stored on every flight event stays in its page, untoasted (PostgreSQL).

Revision ID: 0006_pgstore_flights_hot
Revises: 0005_store_flight_rows
Create Date: 2026-12-25

A live flight's ``flights`` row (its small view and snapshot, about 2.1 kB) is updated on
every event.  At PostgreSQL's default TOAST threshold (about 2 kB) each update compressed
the snapshot and wrote it out of line: one new TOAST tuple and TOAST index entry per event,
the old one dead, so the flight's TOAST relation grew with its events (autovacuum, when it
runs at all, is far slower than 20 updates a second), and the row's page, filled to 100 %,
had no room for a HOT update now and then (an entry in each of the table's six indexes).
``toast_tuple_target = 8160`` keeps the row inline and uncompressed (an update writes one
heap tuple), and ``fillfactor = 50`` leaves room in its page for the next version (HOT:
no index entry).  SQLite has no such storage parameters: nothing to do there.

The downgrade resets both parameters (what the previous release has).
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = "0006_pgstore_flights_hot"
down_revision: str | None = "0005_store_flight_rows"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    if op.get_bind().dialect.name == "postgresql":
        op.execute("ALTER TABLE flights SET (fillfactor = 50, toast_tuple_target = 8160)")


def downgrade() -> None:
    if op.get_bind().dialect.name == "postgresql":
        op.execute("ALTER TABLE flights RESET (fillfactor, toast_tuple_target)")
