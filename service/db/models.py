"""Tables: plans, online sessions with every decided slot, mission uploads, live flights
and vehicle claims.

Rows are append-only except ``sessions.status`` / ``ended_at``, a flight's
state columns (rewritten on every state change), its slot rows (rewritten when
that slot's target changes) and the claims (one row per vehicle while a flight
controls it).  Every other table
has an integer surrogate key ``pk`` (insertion order: "newest first" without
relying on clock resolution) and a public string ``id``.  JSON columns hold
the planner's own request/result documents unchanged.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import JSON, DateTime, Float, ForeignKey, Integer, String, UniqueConstraint
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column


def utcnow() -> datetime:
    """Timezone-aware current time (UTC)."""
    return datetime.now(UTC)


class Base(DeclarativeBase):
    """Declarative base of the service's tables."""


class PlanRow(Base):
    """One offline plan: the request as sent and the planner's result."""

    __tablename__ = "plans"

    pk: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    id: Mapped[str] = mapped_column(String(32), unique=True, index=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    method: Mapped[str] = mapped_column(String(16))
    request: Mapped[dict[str, Any]] = mapped_column(JSON)
    result: Mapped[dict[str, Any]] = mapped_column(JSON)


class SessionRow(Base):
    """One online session: its configuration request (users ignored) and lifecycle."""

    __tablename__ = "sessions"

    pk: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    id: Mapped[str] = mapped_column(String(32), unique=True, index=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    config: Mapped[dict[str, Any]] = mapped_column(JSON)
    slots: Mapped[int] = mapped_column(Integer)
    status: Mapped[str] = mapped_column(String(16), default="active")
    ended_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)


class DecisionRow(Base):
    """One decided slot of a session; ``(session_pk, slot)`` is unique.

    The unique constraint is what makes concurrent replicas safe: two
    processes deciding the same slot race on the insert, one wins, the other
    reads the winner's row back.
    """

    __tablename__ = "session_slots"
    __table_args__ = (UniqueConstraint("session_pk", "slot", name="uq_session_slot"),)

    pk: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    session_pk: Mapped[int] = mapped_column(
        ForeignKey("sessions.pk", ondelete="CASCADE"), index=True
    )
    slot: Mapped[int] = mapped_column(Integer)
    body_sha256: Mapped[str] = mapped_column(String(64))
    body: Mapped[dict[str, Any]] = mapped_column(JSON)
    breaking_point_m: Mapped[list[float]] = mapped_column(JSON)
    power_w: Mapped[list[float]] = mapped_column(JSON)
    rates_bps_hz: Mapped[list[float]] = mapped_column(JSON)
    slot_rate_bps_hz: Mapped[float] = mapped_column(Float)
    total_rate_bps_hz: Mapped[float] = mapped_column(Float)
    end_miss_m: Mapped[float] = mapped_column(Float, default=0.0)
    decided_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    #: Issue 21: the slot's velocity and trajectory samples (sessions with kinematics only).
    kinematics: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)


class UploadRow(Base):
    """One mission upload attempt to a configured vehicle, successful or not."""

    __tablename__ = "uploads"

    pk: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    id: Mapped[str] = mapped_column(String(32), unique=True, index=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    vehicle: Mapped[str] = mapped_column(String(64), index=True)
    plan_id: Mapped[str] = mapped_column(String(32))
    outcome: Mapped[str] = mapped_column(String(32))
    origin: Mapped[dict[str, Any]] = mapped_column(JSON)
    report: Mapped[dict[str, Any]] = mapped_column(JSON)


class FlightRow(Base):
    """One live flight of an online session on a configured vehicle.

    ``snapshot`` is the flight controller's own resumable state and ``view``
    the last ``GET .../flight`` body, both without what grows with the flight:
    the targets, decisions and events are rows of ``flight_slots`` and
    ``flight_events`` (:mod:`service.db.flight_layout`).  They are stored on
    every state change, target sent and target reached, so that another
    process can show the flight or resume it after a restart.
    ``abort_action`` is an operator's abort asked on a replica that does not
    drive the flight; the driving instance carries it out.
    """

    __tablename__ = "flights"
    # Updated on every flight event: kept inline and untoasted, with room in its page for
    # a HOT update (revision 0006_pgstore_flights_hot; PostgreSQL only).
    __table_args__ = {  # noqa: RUF012 (SQLAlchemy reads it once, at class creation)
        "postgresql_with": {"fillfactor": 50, "toast_tuple_target": 8160}
    }

    pk: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    id: Mapped[str] = mapped_column(String(32), unique=True, index=True)
    session_pk: Mapped[int] = mapped_column(
        ForeignKey("sessions.pk", ondelete="CASCADE"), index=True
    )
    session_id: Mapped[str] = mapped_column(String(32), index=True)
    vehicle: Mapped[str] = mapped_column(String(64), index=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    ended_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    state: Mapped[str] = mapped_column(String(16), index=True)
    request: Mapped[dict[str, Any]] = mapped_column(JSON)
    snapshot: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    view: Mapped[dict[str, Any]] = mapped_column(JSON)
    abort_action: Mapped[str | None] = mapped_column(String(8), nullable=True)


class PlanFlightRow(Base):
    """Issue 21: an offline plan flown live -- the plan and the session its flight is.

    Written in the transaction that creates the session, never changed: every
    replica answers ``GET /v1/plans/{id}/flight`` and ``/abort`` from it, and the
    instance holding the vehicle's claim knows that the session's slots are the
    plan's (it feeds them; nobody may post them by hand).
    """

    __tablename__ = "plan_flights"

    session_pk: Mapped[int] = mapped_column(
        ForeignKey("sessions.pk", ondelete="CASCADE"), primary_key=True
    )
    session_id: Mapped[str] = mapped_column(String(32), unique=True)
    plan_id: Mapped[str] = mapped_column(String(32), index=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
class FlightSlotRow(Base):
    """One slot of a flight: its view row, its snapshot record and its decision.

    What grows with a flight is stored a row per slot (:mod:`service.db.flight_layout`);
    a save rewrites only the slots that changed.  Each column holds the flight's own
    JSON document, so keys added to a target row need no schema change.
    """

    __tablename__ = "flight_slots"
    __table_args__ = (UniqueConstraint("flight_pk", "slot", name="uq_flight_slot"),)

    pk: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    flight_pk: Mapped[int] = mapped_column(ForeignKey("flights.pk", ondelete="CASCADE"))
    slot: Mapped[int] = mapped_column(Integer)
    target: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    record: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    decision: Mapped[Any | None] = mapped_column(JSON, nullable=True)


class FlightEventRow(Base):
    """One event of a flight's view (state change, target sent, reached, ...), appended once."""

    __tablename__ = "flight_events"
    __table_args__ = (UniqueConstraint("flight_pk", "seq", name="uq_flight_event"),)

    pk: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    flight_pk: Mapped[int] = mapped_column(ForeignKey("flights.pk", ondelete="CASCADE"))
    seq: Mapped[int] = mapped_column(Integer)
    event: Mapped[dict[str, Any]] = mapped_column(JSON)


class VehicleClaimRow(Base):
    """Which flight controls a vehicle; the primary key is the vehicle's name.

    Two replicas claiming one vehicle race on the insert: the database lets
    exactly one row in.  ``owner`` is the instance driving the flight; it
    renews ``renewed_at`` while it lives, and another instance may take over
    a claim whose lease ran out (compare-and-set on ``epoch``).
    """

    __tablename__ = "vehicle_claims"

    vehicle: Mapped[str] = mapped_column(String(64), primary_key=True)
    session_id: Mapped[str] = mapped_column(String(32))
    flight_id: Mapped[str] = mapped_column(String(32), unique=True)
    owner: Mapped[str] = mapped_column(String(64))
    epoch: Mapped[int] = mapped_column(Integer, default=0)
    claimed_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    renewed_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
