"""The repository: every database access of the service, as short blocking calls.

The API runs these in worker threads (never on the event loop).  Each method
is one transaction and returns plain frozen records, so nothing ORM-bound
leaks into the routes.  SQLite (the default) runs in WAL mode with a busy
timeout, so several processes can share one file; PostgreSQL works through
the same code.
"""

from __future__ import annotations

import functools
import json
import sqlite3
import threading
import time
import uuid
from collections import OrderedDict
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path
from typing import Any

from sqlalchemy import (
    Connection,
    Engine,
    bindparam,
    create_engine,
    delete,
    event,
    func,
    insert,
    select,
    text,
)
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.engine import make_url
from sqlalchemy.exc import DBAPIError, IntegrityError, OperationalError
from sqlalchemy.orm import Session, sessionmaker

from service.db import schema
from service.db.base import R, Store, aware
from service.db.cache import SessionCache
from service.db.flights import FlightStore
from service.db.models import (
    Base,
    DecisionRow,
    PlanFlightRow,
    PlanRow,
    SessionRow,
    UploadRow,
    utcnow,
)
from service.db.positions import PositionStore
from service.db.records import (
    DecisionRecord,
    PlanRecord,
    SessionRecord,
    UploadRecord,
    decision_record,
    plan_record,
    upload_record,
)
from service.db.writer import DecisionWriter, PendingDecision

__all__ = [
    "DecisionRecord",
    "PlanRecord",
    "Repository",
    "SessionRecord",
    "SlotTakenError",
    "UploadRecord",
    "make_engine",
    "new_id",
]

SQLITE_BUSY_TIMEOUT_S = 15.0
#: The columns of a decision (not the slot body, which only the event feed reads).
DECISION_COLUMNS = (
    DecisionRow.slot,
    DecisionRow.body_sha256,
    DecisionRow.breaking_point_m,
    DecisionRow.power_w,
    DecisionRow.rates_bps_hz,
    DecisionRow.slot_rate_bps_hz,
    DecisionRow.total_rate_bps_hz,
    DecisionRow.end_miss_m,
    DecisionRow.kinematics,
)


class SlotTakenError(Exception):
    """Another request already stored a decision for this slot."""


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
        ``PRAGMA synchronous`` for SQLite files (``NORMAL``: in WAL mode a commit
        does not wait for the disk, a checkpoint does; a power cut may lose the
        last commits but never corrupts the file).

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
        _enter_wal(cursor)
        cursor.execute(f"PRAGMA synchronous={sqlite_synchronous}")
        cursor.execute(f"PRAGMA busy_timeout={int(SQLITE_BUSY_TIMEOUT_S * 1000)}")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.close()

    return engine


def _enter_wal(cursor: Any) -> None:
    """``PRAGMA journal_mode=WAL``, waiting out the others that switch a new file at once.

    The switch takes an exclusive lock and SQLite answers "database is locked" at once, busy
    timeout or not, while another connection holds one (seen: replicas starting together on
    a new file); it is retried for the busy timeout, then the error is raised.
    """
    deadline = time.monotonic() + SQLITE_BUSY_TIMEOUT_S
    while True:
        try:
            cursor.execute("PRAGMA journal_mode=WAL")
            return
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) or time.monotonic() > deadline:
                raise
            time.sleep(0.005)


def _last_slot() -> Any:
    """The last decided slot of the session row selected (a correlated subquery)."""
    return (
        select(func.max(DecisionRow.slot))
        .where(DecisionRow.session_pk == SessionRow.pk)
        .scalar_subquery()
    )


# The statements of a slot update, built once: executed on a plain connection
# with bound parameters, they cost a fifth of the ORM forms (measured: an insert
# and a status read 0.12 ms against 0.63 ms through the ORM session).
_SESSION_STATE = select(SessionRow.pk, SessionRow.status, _last_slot()).where(
    SessionRow.id == bindparam("id")
)
_SESSION_FIXED = select(SessionRow.config, SessionRow.slots, SessionRow.created_at).where(
    SessionRow.pk == bindparam("pk")
)
_SESSION_STATUS = select(SessionRow.status).where(SessionRow.pk == bindparam("pk"))
_DECISIONS_AT = select(*DECISION_COLUMNS).where(
    DecisionRow.session_pk == bindparam("pk"),
    DecisionRow.slot.in_(bindparam("slots", expanding=True)),
)
_DECISIONS_AFTER = (
    select(*DECISION_COLUMNS)
    .where(DecisionRow.session_pk == bindparam("pk"), DecisionRow.slot > bindparam("after"))
    .order_by(DecisionRow.slot)
)
_DECISIONS_BETWEEN = (
    select(*DECISION_COLUMNS)
    .where(
        DecisionRow.session_pk == bindparam("pk"),
        DecisionRow.slot > bindparam("after"),
        DecisionRow.slot <= bindparam("through"),
    )
    .order_by(DecisionRow.slot)
)
_INSERT_DECISION = insert(Base.metadata.tables[DecisionRow.__tablename__])


_ACTIVE_SESSIONS = select(SessionRow.pk).where(
    SessionRow.pk.in_(bindparam("pks", expanding=True)), SessionRow.status == "active"
)
_DECISIONS_TABLE = Base.metadata.tables[DecisionRow.__tablename__]
_DELETE_DECISION = delete(_DECISIONS_TABLE).where(
    _DECISIONS_TABLE.c.session_pk == bindparam("pk"), _DECISIONS_TABLE.c.slot == bindparam("slot")
)


@functools.cache
def _insert_new_decisions(dialect: str) -> Any:
    """``INSERT ... ON CONFLICT (session_pk, slot) DO NOTHING RETURNING session_pk, slot``."""
    table = _DECISIONS_TABLE
    stmt: Any = (postgresql.insert if dialect == "postgresql" else sqlite.insert)(table)
    return stmt.on_conflict_do_nothing(index_elements=["session_pk", "slot"]).returning(
        table.c.session_pk, table.c.slot
    )


#: Issue 24: a PostgreSQL batch of decisions in one statement, so one round trip in
#: autocommit (no BEGIN, no COMMIT, no status read after it): the batch is one JSON array
#: parameter (a fixed text, so psycopg prepares it); only the rows of sessions still active
#: are inserted (each looked up by its primary key: a join would scan every session), their
#: session rows share-locked, so an end of the session committed first
#: is seen and one arriving meanwhile waits for this insert (as the status read after the
#: insert did in one transaction).  The JSON values are stored as the text given, as the
#: driver would have bound them.
_INSERT_ACTIVE_BATCH = text(
    "INSERT INTO session_slots (session_pk, slot, body_sha256, body, breaking_point_m,"
    " power_w, rates_bps_hz, slot_rate_bps_hz, total_rate_bps_hz, end_miss_m, decided_at,"
    " kinematics)"
    " SELECT s.pk, (b.e->>'slot')::int, b.e->>'body_sha256', b.e->'body',"
    " b.e->'breaking_point_m', b.e->'power_w', b.e->'rates_bps_hz',"
    " (b.e->>'slot_rate_bps_hz')::float8, (b.e->>'total_rate_bps_hz')::float8,"
    " (b.e->>'end_miss_m')::float8, (b.e->>'decided_at')::timestamptz, b.e->'kinematics'"
    " FROM json_array_elements(CAST(:batch AS json)) WITH ORDINALITY AS b(e, n)"
    " CROSS JOIN LATERAL (SELECT sessions.pk FROM sessions"
    " WHERE sessions.pk = (b.e->>'session_pk')::int AND sessions.status = 'active'"
    " FOR SHARE) AS s ORDER BY b.n"
    " ON CONFLICT (session_pk, slot) DO NOTHING RETURNING session_pk, slot"
)
_DECISION_EXISTS = select(_DECISIONS_TABLE.c.pk).where(
    _DECISIONS_TABLE.c.session_pk == bindparam("pk"), _DECISIONS_TABLE.c.slot == bindparam("slot")
)


def _decision_values(
    session_pk: int, body: dict[str, Any], record: DecisionRecord, now: Any
) -> dict[str, Any]:
    return {**record.row_values(session_pk, now), "body": body}


def _json_time(value: Any) -> str:
    if isinstance(value, datetime):
        return value.isoformat()
    raise TypeError(f"not JSON: {type(value).__name__}")


class Repository(Store):
    """Blocking data access over one engine.

    A session's fixed part and its decisions are kept in a :class:`SessionCache`
    (they never change once stored); its status and last slot are read on
    every call.

    Parameters
    ----------
    engine : Engine
    """

    def __init__(self, engine: Engine) -> None:
        self.engine = engine
        self._sessions = sessionmaker(engine, expire_on_commit=False)
        super().__init__(self._begin)
        self.cache = SessionCache()
        # Issue 21: session pk -> its plan's id (None: not a plan's); never changes once the
        # session exists (the link is written in the session's own transaction).
        self._plan_of: OrderedDict[int, str | None] = OrderedDict()
        self._plan_lock = threading.Lock()
        self.flights = FlightStore(self._tx)
        self.positions = PositionStore(self._tx)
        self.writer = DecisionWriter(self.add_decisions)
        # Issue 24: the writer's own pool on PostgreSQL, without the pre-ping (a round trip,
        # about a fifth of a batch's); a connection found dead retries its batch once
        # (:meth:`add_decisions`).  SQLite has no server to lose.
        self._write_engine = engine
        if engine.dialect.name == "postgresql":
            self._write_engine = create_engine(
                engine.url,
                pool_pre_ping=False,
                pool_size=1,
                max_overflow=1,
                isolation_level="AUTOCOMMIT",  # its statements are whole transactions
            )
        # The batch statement as the driver's SQL, sent with exec_driver_sql: no statement
        # cache lookup, bind processing or typed result per batch (about a third of the
        # writer thread's CPU per batch, held under the GIL the event loop needs too).
        self._insert_batch_sql = str(
            _INSERT_ACTIVE_BATCH.compile(dialect=self._write_engine.dialect)
        )

    @contextmanager
    def _begin(self) -> Iterator[Session]:
        with self._sessions.begin() as session:
            yield session

    def create_schema(self, attempts: int = 3) -> None:
        """Bring the database to this release's schema (:func:`service.db.schema.upgrade`):
        an empty one is created at head, one that is behind is upgraded."""
        self._schema(lambda: schema.upgrade(self.engine), attempts)

    def prepare_schema(self, auto_upgrade: bool, attempts: int = 3) -> schema.SchemaState:
        """The service's start (:func:`service.db.schema.prepare`): an empty database is
        created at head; one that is behind raises :class:`~service.db.schema.SchemaBehindError`
        unless ``auto_upgrade``."""
        return self._schema(
            lambda: schema.prepare(self.engine, auto_upgrade=auto_upgrade), attempts
        )

    def _schema(self, step: Callable[[], R], attempts: int) -> R:
        # The migration lock serialises replicas; a connection lost on the way is retried.
        attempt = 1
        while True:
            try:
                return step()
            except OperationalError:
                if attempt >= attempts:
                    raise
                attempt += 1

    def ping(self) -> None:
        """Run a trivial query (readiness)."""
        with self.engine.connect() as conn:
            conn.execute(text("SELECT 1"))

    def dispose(self) -> None:
        """Write the decisions still queued, then close pooled connections."""
        self.writer.close()
        if self._write_engine is not self.engine:
            self._write_engine.dispose()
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
            return plan_record(row)

    def get_plan(self, plan_id: str) -> PlanRecord | None:
        """The plan with this id, or None."""
        return self._one(select(PlanRow).where(PlanRow.id == plan_id), plan_record)

    def list_plans(self, limit: int, offset: int) -> tuple[list[PlanRecord], int]:
        """A page of plans, newest first, and the total count."""
        with self._tx() as s:
            total = s.scalar(select(func.count()).select_from(PlanRow)) or 0
            rows = s.scalars(
                select(PlanRow).order_by(PlanRow.pk.desc()).limit(limit).offset(offset)
            )
            return [plan_record(r) for r in rows], int(total)

    # -- sessions ----------------------------------------------------------------
    def create_session(
        self,
        config: dict[str, Any],
        slots: int,
        *,
        wall_clock: bool = False,
        plan_id: str | None = None,
    ) -> SessionRecord:
        """Store a new active session (with its clock's lease row when ``wall_clock``; with
        its link to the plan it flies when ``plan_id``, issue 21)."""
        with self._tx() as s:
            row = SessionRow(
                id=new_id(), created_at=utcnow(), config=config, slots=slots, status="active"
            )
            s.add(row)
            s.flush()
            if wall_clock:
                self.positions.add_clock(s, row.pk, row.id)
            if plan_id is not None:
                s.add(PlanFlightRow(session_pk=row.pk, session_id=row.id, plan_id=plan_id))
            pk, session_id, created_at = row.pk, row.id, aware(row.created_at)
        self._remember_plan(pk, plan_id)
        fixed = self.cache.put(pk, session_id, dict(config), slots, created_at)
        return SessionRecord(pk, session_id, created_at, fixed.config, slots, "active", 0)

    def _session(self, conn: Connection, session_id: str) -> SessionRecord | None:
        found = conn.execute(_SESSION_STATE, {"id": session_id}).first()
        if found is None:
            return None
        pk, status, last = found
        fixed = self.cache.session(pk, session_id)
        if fixed is None:
            row = conn.execute(_SESSION_FIXED, {"pk": pk}).one()
            fixed = self.cache.put(
                pk, session_id, dict(row.config), row.slots, aware(row.created_at)
            )
        return SessionRecord(
            pk, session_id, fixed.created_at, fixed.config, fixed.slots, status, int(last or 0)
        )

    def list_sessions(self, limit: int, offset: int) -> tuple[list[SessionRecord], int]:
        """A page of active sessions (not ended), newest first, and their total count."""
        with self._tx() as s:
            active = SessionRow.status == "active"
            total = s.scalar(select(func.count()).select_from(SessionRow).where(active)) or 0
            rows = s.execute(
                select(SessionRow, _last_slot())
                .where(active)
                .order_by(SessionRow.pk.desc())
                .limit(limit)
                .offset(offset)
            )
            records = [
                SessionRecord(
                    row.pk,
                    row.id,
                    aware(row.created_at),
                    dict(row.config),
                    row.slots,
                    row.status,
                    int(last_slot or 0),
                )
                for row, last_slot in rows
            ]
            return records, int(total)

    def plan_sessions(self, plan_id: str) -> list[str]:
        """Issue 21: the sessions flying plan ``plan_id``, newest first."""
        with self._tx() as s:
            rows = s.scalars(
                select(PlanFlightRow.session_id)
                .where(PlanFlightRow.plan_id == plan_id)
                .order_by(PlanFlightRow.session_pk.desc())
            )
            return list(rows)

    def plan_of_session(self, session_pk: int) -> str | None:
        """Issue 21: the plan session ``session_pk`` flies, or None (a plain session)."""
        with self._plan_lock:
            if session_pk in self._plan_of:
                self._plan_of.move_to_end(session_pk)
                return self._plan_of[session_pk]
        with self._tx() as s:
            plan_id = s.scalar(
                select(PlanFlightRow.plan_id).where(PlanFlightRow.session_pk == session_pk)
            )
        self._remember_plan(session_pk, plan_id)
        return plan_id

    def plan_known(self, session_pk: int) -> bool:
        """Whether :meth:`plan_of_session` answers ``session_pk`` without a read."""
        with self._plan_lock:
            return session_pk in self._plan_of

    def _remember_plan(self, session_pk: int, plan_id: str | None) -> None:
        with self._plan_lock:
            self._plan_of[session_pk] = plan_id
            self._plan_of.move_to_end(session_pk)
            while len(self._plan_of) > self.cache.max_sessions:
                self._plan_of.popitem(last=False)

    def get_session(self, session_id: str) -> SessionRecord | None:
        """The session (with its last decided slot), or None."""
        with self.engine.begin() as conn:
            return self._session(conn, session_id)

    def session_state(
        self, session_id: str, slot: int
    ) -> tuple[SessionRecord, DecisionRecord | None, DecisionRecord | None] | None:
        """The session, the decision of ``slot - 1`` and that of ``slot`` (each may be None)."""
        with self.engine.begin() as conn:
            record = self._session(conn, session_id)
            if record is None:
                return None
            wanted = [n for n in (slot - 1, slot) if 1 <= n <= record.last_slot]
            known = {n: self.cache.decision(record.pk, n) for n in wanted}
            missing = [n for n, d in known.items() if d is None]
            if missing:
                rows = conn.execute(_DECISIONS_AT, {"pk": record.pk, "slots": missing})
                fetched = [decision_record(r) for r in rows]
                self.cache.add(record.pk, fetched)
                known.update({d.slot: d for d in fetched})
            return record, known.get(slot - 1), known.get(slot)

    def next_slot_state(
        self, session_id: str, slot: int
    ) -> tuple[SessionRecord, DecisionRecord | None] | None:
        """:meth:`session_state` for the next slot of a session known here, without blocking.

        None unless the cache knows the session and slot ``slot - 1`` decided and not
        ``slot`` (:meth:`SessionCache.next_slot`); the record then says ``active`` with
        ``slot - 1`` decided, which :meth:`add_decision` checks when it writes (another
        replica's decision of ``slot`` is its :class:`SlotTakenError`, an end its False).
        """
        found = self.cache.next_slot(session_id, slot)
        if found is None:
            return None
        pk, fixed, previous = found
        record = SessionRecord(
            pk, session_id, fixed.created_at, fixed.config, fixed.slots, "active", slot - 1
        )
        return record, previous

    def known_decisions(self, session_pk: int, through_slot: int) -> list[DecisionRecord] | None:
        """Slots 1..``through_slot`` from the cache without blocking; None when one is missing."""
        known = self.cache.decisions(session_pk, 0, through_slot)
        return known if len(known) == through_slot else None

    def decisions(
        self, session_pk: int, after_slot: int = 0, through_slot: int | None = None
    ) -> list[DecisionRecord]:
        """The decided slots of a session after ``after_slot`` (through ``through_slot``),
        in slot order.  Only the slots not known here yet are read."""
        if through_slot is not None:
            cached = self.cache.decisions(session_pk, after_slot, through_slot)
            if len(cached) == max(0, through_slot - after_slot):
                return cached
        known = self.cache.through(session_pk)
        start = max(after_slot, known)  # every slot up to ``known`` is in the cache
        fetched = self._read_decisions(session_pk, start, through_slot)
        self.cache.add(session_pk, fetched)
        head = self.cache.decisions(session_pk, after_slot, start)
        if len(head) != start - after_slot:  # forgotten meanwhile (LRU): read them all
            return self._read_decisions(session_pk, after_slot, through_slot)
        return head + fetched

    def _read_decisions(
        self, session_pk: int, after_slot: int, through_slot: int | None
    ) -> list[DecisionRecord]:
        params = {"pk": session_pk, "after": after_slot, "through": through_slot}
        query = _DECISIONS_AFTER if through_slot is None else _DECISIONS_BETWEEN
        with self.engine.begin() as conn:
            return [decision_record(r) for r in conn.execute(query, params)]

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
            return [(decision_record(r), dict(r.body)) for r in rows]

    def add_decision(self, session_pk: int, body: dict[str, Any], record: DecisionRecord) -> bool:
        """Commit a decision; False when the session was ended meanwhile.

        Raises
        ------
        SlotTakenError
            When a decision for this slot exists already (another replica won).
        """
        values = _decision_values(session_pk, body, record, utcnow())
        with self.engine.connect() as conn, conn.begin() as transaction:
            try:
                # The insert comes first: it takes SQLite's write lock before the status
                # read, so an end of the session cannot slip in between.
                conn.execute(_INSERT_DECISION, values)
            except IntegrityError as exc:
                raise SlotTakenError(str(record.slot)) from exc
            if conn.execute(_SESSION_STATUS, {"pk": session_pk}).scalar() != "active":
                transaction.rollback()
                return False
        self.cache.add(session_pk, [record])
        return True

    def write_decision(
        self, session_pk: int, body: dict[str, Any], record: DecisionRecord
    ) -> Future[bool | None]:
        """:meth:`add_decision` through the group-committing writer (issue 24): the future
        gives True (stored), False (the session was ended) or None (the slot was taken)."""
        return self.writer.submit(session_pk, body, record)

    def add_decisions(self, batch: Sequence[PendingDecision]) -> list[bool | None]:
        """Commit several sessions' decisions in one transaction; per decision True (stored),
        False (its session was ended meanwhile: not stored) or None (its slot was taken).

        Each outcome is what :meth:`add_decision` alone would give: the inserts skip a slot
        that exists (the unique ``(session, slot)``, a later duplicate in the batch too),
        then, as there, the status is read after the insert took the write lock, and the
        rows of sessions no longer active are deleted before the commit.
        """
        now = utcnow()
        rows = [_decision_values(p.session_pk, p.body, p.record, now) for p in batch]
        write = self._insert_batch
        if self._write_engine is not self.engine:
            write = self._insert_batch_statement
        try:
            inserted, ended = write(rows)
        except DBAPIError as exc:
            if not exc.connection_invalidated:
                raise
            # The pooled connection was dead (a database restart: the writer does not
            # pre-ping).  Once more on a new one; a batch whose commit did reach the
            # database finds its slots taken, and each caller replays the stored decision
            # of the same body (service.api.online), so nothing is lost or written twice.
            inserted, ended = write(rows)
        outcomes: list[bool | None] = []
        for pending in batch:
            key = (pending.session_pk, pending.record.slot)
            if key in ended:
                outcomes.append(False)
            elif key not in inserted:
                outcomes.append(None)
            else:
                inserted.discard(key)  # a duplicate later in the batch was not inserted
                self.cache.add(pending.session_pk, [pending.record])
                outcomes.append(True)
        return outcomes

    def _insert_batch(
        self, rows: list[dict[str, Any]]
    ) -> tuple[set[tuple[int, int]], set[tuple[int, int]]]:
        """One transaction of :meth:`add_decisions`: the keys stored, and those not stored
        because their session is not active (a key in neither was taken)."""
        dialect = self.engine.dialect.name
        pks = sorted({int(r["session_pk"]) for r in rows})
        with self.engine.connect() as conn, conn.begin():
            inserted = {
                (int(pk), int(slot))
                for pk, slot in conn.execute(_insert_new_decisions(dialect), rows)
            }
            active = {int(pk) for (pk,) in conn.execute(_ACTIVE_SESSIONS, {"pks": pks})}
            ended = {k for k in inserted if k[0] not in active}
            for key in sorted(ended):
                conn.execute(_DELETE_DECISION, {"pk": key[0], "slot": key[1]})
        return inserted - ended, ended

    def _insert_batch_statement(
        self, rows: list[dict[str, Any]]
    ) -> tuple[set[tuple[int, int]], set[tuple[int, int]]]:
        """:meth:`_insert_batch` on PostgreSQL as :data:`_INSERT_ACTIVE_BATCH`, one round
        trip; a key not inserted is looked up (rare: a re-send, another replica, an end)."""
        try:
            batch = json.dumps(rows, default=_json_time, allow_nan=False)
        except ValueError:  # a non-finite float: bound as the driver binds it
            return self._insert_batch(rows)
        with self._write_engine.connect() as conn:
            inserted = {
                (int(pk), int(slot))
                for pk, slot in conn.exec_driver_sql(self._insert_batch_sql, {"batch": batch})
            }
            ended: set[tuple[int, int]] = set()
            for key in {(int(r["session_pk"]), int(r["slot"])) for r in rows} - inserted:
                found = conn.execute(_DECISION_EXISTS, {"pk": key[0], "slot": key[1]})
                if found.first() is None:
                    ended.add(key)
        return inserted, ended

    def end_session(self, session_id: str) -> SessionRecord | None:
        """Mark an active session ended; None when it does not exist or was ended."""
        with self._tx() as s:
            row = s.scalar(select(SessionRow).where(SessionRow.id == session_id))
            if row is None or row.status != "active":
                return None
            row.status, row.ended_at = "ended", utcnow()
        self.cache.ended(session_id)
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
            return upload_record(row)

    def last_upload(self, vehicle: str) -> UploadRecord | None:
        """The latest upload attempt to ``vehicle``, or None."""
        return self._newest(UploadRow, UploadRow.vehicle == vehicle, upload_record)
