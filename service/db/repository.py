"""The repository: every database access of the service, as short blocking calls.

The API runs these in worker threads (never on the event loop).  Each method
is one transaction and returns plain frozen records, so nothing ORM-bound
leaks into the routes.  SQLite (the default) runs in WAL mode with a busy
timeout, so several processes can share one file; PostgreSQL works through
the same code.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event, func, select, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import IntegrityError, OperationalError
from sqlalchemy.orm import Session, sessionmaker

from service.db.flights import FlightStore
from service.db.models import Base, DecisionRow, PlanRow, SessionRow, UploadRow, utcnow

SQLITE_BUSY_TIMEOUT_S = 15.0


class SlotTakenError(Exception):
    """Another request already stored a decision for this slot."""


@dataclass(frozen=True)
class PlanRecord:
    """A stored plan."""

    id: str
    created_at: datetime
    method: str
    request: dict[str, Any]
    result: dict[str, Any]


@dataclass(frozen=True)
class SessionRecord:
    """A stored online session (``last_slot``: the last decided slot, 0 before any)."""

    pk: int
    id: str
    created_at: datetime
    config: dict[str, Any]
    slots: int
    status: str
    last_slot: int


@dataclass(frozen=True)
class DecisionRecord:
    """One decided slot; ``total_rate_bps_hz`` is cumulative up to this slot."""

    slot: int
    body_sha256: str
    breaking_point_m: list[float]
    power_w: list[float]
    rates_bps_hz: list[float]
    slot_rate_bps_hz: float
    total_rate_bps_hz: float
    end_miss_m: float


@dataclass(frozen=True)
class UploadRecord:
    """One mission upload attempt."""

    id: str
    created_at: datetime
    vehicle: str
    plan_id: str
    outcome: str
    origin: dict[str, Any]
    report: dict[str, Any]


def new_id() -> str:
    """A fresh public identifier (128 random bits, hex)."""
    return uuid.uuid4().hex


def make_engine(url: str, *, sqlite_synchronous: str = "NORMAL") -> Engine:
    """Create the engine; for SQLite make the directory, enable WAL and a busy timeout.

    Parameters
    ----------
    url : str
        SQLAlchemy database URL.
    sqlite_synchronous : str
        ``PRAGMA synchronous`` for SQLite files.

    Returns
    -------
    Engine
    """
    parsed = make_url(url)
    if parsed.get_backend_name() != "sqlite":
        return create_engine(url, pool_pre_ping=True)
    database = parsed.database or ""
    if database and database != ":memory:" and not database.startswith("file:"):
        Path(database).expanduser().resolve().parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(
        url, connect_args={"check_same_thread": False, "timeout": SQLITE_BUSY_TIMEOUT_S}
    )

    @event.listens_for(engine, "connect")
    def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
        cursor = dbapi_connection.cursor()
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute(f"PRAGMA synchronous={sqlite_synchronous}")
        cursor.execute(f"PRAGMA busy_timeout={int(SQLITE_BUSY_TIMEOUT_S * 1000)}")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.close()

    return engine


def _aware(moment: datetime) -> datetime:
    """SQLite returns naive datetimes: they were stored as UTC."""
    return moment if moment.tzinfo is not None else moment.replace(tzinfo=UTC)


def _decision(row: DecisionRow) -> DecisionRecord:
    return DecisionRecord(
        slot=row.slot,
        body_sha256=row.body_sha256,
        breaking_point_m=list(row.breaking_point_m),
        power_w=list(row.power_w),
        rates_bps_hz=list(row.rates_bps_hz),
        slot_rate_bps_hz=row.slot_rate_bps_hz,
        total_rate_bps_hz=row.total_rate_bps_hz,
        end_miss_m=row.end_miss_m,
    )


def _plan(row: PlanRow) -> PlanRecord:
    return PlanRecord(
        row.id, _aware(row.created_at), row.method, dict(row.request), dict(row.result)
    )


def _upload(row: UploadRow) -> UploadRecord:
    return UploadRecord(
        row.id,
        _aware(row.created_at),
        row.vehicle,
        row.plan_id,
        row.outcome,
        dict(row.origin),
        dict(row.report),
    )


class Repository:
    """Blocking data access over one engine.

    Parameters
    ----------
    engine : Engine
    """

    def __init__(self, engine: Engine) -> None:
        self.engine = engine
        self._sessions = sessionmaker(engine, expire_on_commit=False)
        self.flights = FlightStore(self._tx)

    @contextmanager
    def _tx(self) -> Iterator[Session]:
        with self._sessions.begin() as session:
            yield session

    def create_schema(self, attempts: int = 3) -> None:
        """Create missing tables (two replicas starting together may race: retried)."""
        for attempt in range(attempts):
            try:
                Base.metadata.create_all(self.engine)
                return
            except OperationalError:
                if attempt == attempts - 1:
                    raise

    def ping(self) -> None:
        """Run a trivial query (readiness)."""
        with self.engine.connect() as conn:
            conn.execute(text("SELECT 1"))

    def dispose(self) -> None:
        """Close pooled connections."""
        self.engine.dispose()

    # -- plans -------------------------------------------------------------------
    def create_plan(
        self, method: str, request: dict[str, Any], result: dict[str, Any]
    ) -> PlanRecord:
        """Store a solved plan and return it with its new id."""
        with self._tx() as s:
            row = PlanRow(
                id=new_id(), created_at=utcnow(), method=method, request=request, result=result
            )
            s.add(row)
            s.flush()
            return _plan(row)

    def get_plan(self, plan_id: str) -> PlanRecord | None:
        """The plan with this id, or None."""
        with self._tx() as s:
            row = s.scalar(select(PlanRow).where(PlanRow.id == plan_id))
            return _plan(row) if row is not None else None

    def list_plans(self, limit: int, offset: int) -> tuple[list[PlanRecord], int]:
        """A page of plans, newest first, and the total count."""
        with self._tx() as s:
            total = s.scalar(select(func.count()).select_from(PlanRow)) or 0
            rows = s.scalars(
                select(PlanRow).order_by(PlanRow.pk.desc()).limit(limit).offset(offset)
            )
            return [_plan(r) for r in rows], int(total)

    # -- sessions ----------------------------------------------------------------
    def create_session(self, config: dict[str, Any], slots: int) -> SessionRecord:
        """Store a new active session."""
        with self._tx() as s:
            row = SessionRow(
                id=new_id(), created_at=utcnow(), config=config, slots=slots, status="active"
            )
            s.add(row)
            s.flush()
            return SessionRecord(row.pk, row.id, row.created_at, dict(config), slots, "active", 0)

    def _session(self, s: Session, session_id: str) -> SessionRecord | None:
        row = s.scalar(select(SessionRow).where(SessionRow.id == session_id))
        if row is None:
            return None
        last = s.scalar(select(func.max(DecisionRow.slot)).where(DecisionRow.session_pk == row.pk))
        return SessionRecord(
            row.pk,
            row.id,
            _aware(row.created_at),
            dict(row.config),
            row.slots,
            row.status,
            int(last or 0),
        )

    def list_sessions(self, limit: int, offset: int) -> tuple[list[SessionRecord], int]:
        """A page of active sessions (not ended), newest first, and their total count."""
        with self._tx() as s:
            active = SessionRow.status == "active"
            total = s.scalar(select(func.count()).select_from(SessionRow).where(active)) or 0
            last = (
                select(DecisionRow.session_pk, func.max(DecisionRow.slot).label("last"))
                .group_by(DecisionRow.session_pk)
                .subquery()
            )
            rows = s.execute(
                select(SessionRow, last.c.last)
                .outerjoin(last, last.c.session_pk == SessionRow.pk)
                .where(active)
                .order_by(SessionRow.pk.desc())
                .limit(limit)
                .offset(offset)
            )
            records = [
                SessionRecord(
                    row.pk,
                    row.id,
                    _aware(row.created_at),
                    dict(row.config),
                    row.slots,
                    row.status,
                    int(last_slot or 0),
                )
                for row, last_slot in rows
            ]
            return records, int(total)

    def get_session(self, session_id: str) -> SessionRecord | None:
        """The session (with its last decided slot), or None."""
        with self._tx() as s:
            return self._session(s, session_id)

    def session_state(
        self, session_id: str, slot: int
    ) -> tuple[SessionRecord, DecisionRecord | None, DecisionRecord | None] | None:
        """The session, the decision of ``slot - 1`` and that of ``slot`` (each may be None)."""
        with self._tx() as s:
            record = self._session(s, session_id)
            if record is None:
                return None
            rows = s.scalars(
                select(DecisionRow).where(
                    DecisionRow.session_pk == record.pk, DecisionRow.slot.in_((slot - 1, slot))
                )
            )
            by_slot = {r.slot: _decision(r) for r in rows}
            return record, by_slot.get(slot - 1), by_slot.get(slot)

    def decisions(self, session_pk: int, after_slot: int = 0) -> list[DecisionRecord]:
        """Every decided slot of a session after ``after_slot``, in slot order."""
        with self._tx() as s:
            rows = s.scalars(
                select(DecisionRow)
                .where(DecisionRow.session_pk == session_pk, DecisionRow.slot > after_slot)
                .order_by(DecisionRow.slot)
            )
            return [_decision(r) for r in rows]

    def decisions_after(
        self, session_pk: int, after_slot: int
    ) -> list[tuple[DecisionRecord, dict[str, Any]]]:
        """The decisions of slots after ``after_slot`` with the slot bodies that decided them."""
        with self._tx() as s:
            rows = s.scalars(
                select(DecisionRow)
                .where(DecisionRow.session_pk == session_pk, DecisionRow.slot > after_slot)
                .order_by(DecisionRow.slot)
            )
            return [(_decision(r), dict(r.body)) for r in rows]

    def add_decision(self, session_pk: int, body: dict[str, Any], record: DecisionRecord) -> bool:
        """Commit a decision; False when the session was ended meanwhile.

        Raises
        ------
        SlotTakenError
            When a decision for this slot exists already (another replica won).
        """
        try:
            with self._tx() as s:
                s.add(
                    DecisionRow(
                        session_pk=session_pk,
                        slot=record.slot,
                        body_sha256=record.body_sha256,
                        body=body,
                        breaking_point_m=record.breaking_point_m,
                        power_w=record.power_w,
                        rates_bps_hz=record.rates_bps_hz,
                        slot_rate_bps_hz=record.slot_rate_bps_hz,
                        total_rate_bps_hz=record.total_rate_bps_hz,
                        end_miss_m=record.end_miss_m,
                        decided_at=utcnow(),
                    )
                )
                s.flush()
                status = s.scalar(select(SessionRow.status).where(SessionRow.pk == session_pk))
                if status != "active":
                    s.rollback()
                    return False
        except IntegrityError as exc:
            raise SlotTakenError(str(record.slot)) from exc
        return True

    def end_session(self, session_id: str) -> SessionRecord | None:
        """Mark an active session ended; None when it does not exist or was ended."""
        with self._tx() as s:
            row = s.scalar(select(SessionRow).where(SessionRow.id == session_id))
            if row is None or row.status != "active":
                return None
            row.status, row.ended_at = "ended", utcnow()
        return self.get_session(session_id)

    # -- uploads -----------------------------------------------------------------
    def add_upload(
        self,
        vehicle: str,
        plan_id: str,
        outcome: str,
        origin: dict[str, Any],
        report: dict[str, Any],
    ) -> UploadRecord:
        """Store one upload attempt."""
        with self._tx() as s:
            row = UploadRow(
                id=new_id(),
                created_at=utcnow(),
                vehicle=vehicle,
                plan_id=plan_id,
                outcome=outcome,
                origin=origin,
                report=report,
            )
            s.add(row)
            s.flush()
            return _upload(row)

    def last_upload(self, vehicle: str) -> UploadRecord | None:
        """The latest upload attempt to ``vehicle``, or None."""
        with self._tx() as s:
            row = s.scalar(
                select(UploadRow)
                .where(UploadRow.vehicle == vehicle)
                .order_by(UploadRow.pk.desc())
                .limit(1)
            )
            return _upload(row) if row is not None else None
