"""Position feeds and wall clocks in the database, so that every replica sees them.

``feed_fixes`` holds each user's latest fix (one row per user, replaced only by a fix
that is not older), ``feed_fix_history`` a bounded history for the dashboard (pruned to
the newest rows per user), ``session_clocks`` one row per ``wall`` session: the lease
of the replica that decides its deadlines.  Like the vehicle claims
(:mod:`service.db.flights`) the lease is timed by the database's clock: a replica holds
it while it renews it; one whose lease ran out (it died) is replaced in the same
statement that decides "expired", so replicas whose clocks disagree never both hold it.
Exactly one decision per slot is kept by the decisions' own unique ``(session, slot)``.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    and_,
    bindparam,
    case,
    cast,
    delete,
    func,
    insert,
    or_,
    select,
    update,
)
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.engine import Connection, Engine
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Mapped, Session, mapped_column

from service.db.base import Store, Transactions, db_now, db_now_minus
from service.db.models import Base, DecisionRow, SessionRow, utcnow
from service.db.records import DecisionRecord
from service.feeds.clock import StoredFix
from service.feeds.record import Fix


class _FixColumns:
    user: Mapped[str]
    source: Mapped[str] = mapped_column(String(16))
    time_s: Mapped[float] = mapped_column(Float)
    received_s: Mapped[float] = mapped_column(Float)
    lat_deg: Mapped[float | None] = mapped_column(Float, nullable=True)
    lon_deg: Mapped[float | None] = mapped_column(Float, nullable=True)
    alt_m: Mapped[float | None] = mapped_column(Float, nullable=True)
    east_m: Mapped[float | None] = mapped_column(Float, nullable=True)
    north_m: Mapped[float | None] = mapped_column(Float, nullable=True)
    accuracy_m: Mapped[float | None] = mapped_column(Float, nullable=True)
    speed_mps: Mapped[float | None] = mapped_column(Float, nullable=True)


class FixRow(_FixColumns, Base):
    """A user's latest fix (times UNIX seconds: ``time_s`` the fix's, ``received_s`` the
    arrival by the receiving replica's clock)."""

    __tablename__ = "feed_fixes"

    user: Mapped[str] = mapped_column(String(128), primary_key=True)


class FixHistoryRow(_FixColumns, Base):
    """Every stored fix, pruned to the newest per user (:meth:`PositionStore.prune`)."""

    __tablename__ = "feed_fix_history"
    __table_args__ = (Index("ix_feed_fix_history_user_pk", "user", "pk"),)

    pk: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    user: Mapped[str] = mapped_column(String(128))


class SessionClockRow(Base):
    """A ``wall`` session's lease: which replica decides its deadlines."""

    __tablename__ = "session_clocks"

    session_pk: Mapped[int] = mapped_column(
        ForeignKey("sessions.pk", ondelete="CASCADE"), primary_key=True
    )
    session_id: Mapped[str] = mapped_column(String(32), unique=True)
    owner: Mapped[str | None] = mapped_column(String(64), nullable=True)
    epoch: Mapped[int] = mapped_column(Integer, default=0)
    renewed_at: Mapped[Any] = mapped_column(DateTime(timezone=True), nullable=True)
    finished: Mapped[bool] = mapped_column(Boolean, default=False)


def _values(fix: Fix, received_s: float, position_m: tuple[float, float] | None) -> dict[str, Any]:
    east, north = position_m if position_m is not None else (None, None)
    return {
        "user": fix.user,
        "source": fix.source,
        "time_s": fix.time_s if fix.time_s is not None else received_s,
        "received_s": received_s,
        "lat_deg": fix.lat_deg,
        "lon_deg": fix.lon_deg,
        "alt_m": fix.alt_m,
        "east_m": east,
        "north_m": north,
        "accuracy_m": fix.accuracy_m,
        "speed_mps": fix.speed_mps,
    }


def _stored(row: Any) -> StoredFix:
    local = (row.east_m, row.north_m) if row.east_m is not None else None
    return StoredFix(
        row.user,
        row.time_s,
        row.lat_deg,
        row.lon_deg,
        row.alt_m,
        local,
        row.accuracy_m,
        row.source,
    )


class PositionStore(Store):
    """Blocking access to the fixes and the wall-session leases (one transaction per call)."""

    def __init__(self, tx: Transactions) -> None:
        super().__init__(tx)
        self._wall_lock = threading.Lock()
        self._wall: Connection | None = None  # SQLite: the wall decisions' own connection
        self._wall_engine: Engine | None = None  # SQLite: its engine (None: not seen yet)

    def add_fixes(self, fixes: Sequence[tuple[Fix, float]]) -> int:
        """Store ``(fix, received_s)`` pairs: history rows, and each user's latest fix
        unless the stored one is newer (messages may arrive out of order).  The count."""
        if not fixes:
            return 0
        rows = [_values(fix, received, fix.position_m) for fix, received in fixes]
        latest: dict[str, dict[str, Any]] = {}
        for row in rows:  # one upsert per user and batch: the newest of the batch
            if row["user"] not in latest or row["time_s"] >= latest[row["user"]]["time_s"]:
                latest[row["user"]] = row
        with self._tx() as s:
            # The driver's executemany of statements compiled once (no per-row work in
            # SQLAlchemy): 1,000 rows in a few ms instead of tens.
            connection = s.connection()
            dialect = connection.dialect
            for statement, values in (
                (_driver_statement(dialect, "history"), rows),
                (_driver_statement(dialect, "latest"), list(latest.values())),
            ):
                sql, keys = statement
                params = [tuple(v[k] for k in keys) for v in values] if keys else values
                connection.exec_driver_sql(sql, params)
        return len(rows)

    def latest(self, users: Iterable[str] | None = None) -> list[StoredFix]:
        """The latest fix of each of ``users`` that has one (every user's when None).

        One statement of the driver's own (:func:`_latest_sql`): the users go as one
        parameter (a JSON array for SQLite, an array for PostgreSQL), not one bound
        parameter per user, and the rows come back as the driver's tuples.  At a wall
        deadline with 1,000 users this is the read the decision waits for.
        """
        wanted: list[str] | None = None
        if users is not None:
            wanted = sorted(set(users))
            if not wanted:
                return []
        with self._tx() as s:
            connection = s.connection()
            name = connection.dialect.name
            sql = _latest_sql(name, wanted is not None)
            if wanted is None:
                params: Any = ()
            elif name == "postgresql":
                params = (wanted,)
            else:
                params = (json.dumps(wanted),)
            rows = connection.exec_driver_sql(sql, params).fetchall()
        # Unpacked by position: a Row's attributes by name cost more than the query.
        return [
            StoredFix(user, t, lat, lon, alt, (e, n) if e is not None else None, acc, source)
            for user, t, lat, lon, alt, e, n, acc, source in rows
        ]

    def latest_since(
        self, users: Sequence[str], cursor: FixCursor | None = None
    ) -> tuple[list[StoredFix], FixCursor]:
        """The latest fixes of ``users`` (``cursor`` None), or of every user whose latest fix
        may have changed since the read that gave ``cursor``; and this read's cursor.

        What a wall session's scheduler keeps between deadlines (issue 23): it reads the
        roster's fixes once, then only what changed, up to the deadline itself.  Each read
        is one statement, so its rows and its cursor come from one snapshot of the
        database, whoever committed meanwhile (:class:`FixCursor` says why nothing is
        missed).  A changed read may also name users outside ``users`` and users whose fix
        did not change (a superset: reading a fix again is harmless).
        """
        with self._tx() as s:
            connection = s.connection()
            name = connection.dialect.name
            if cursor is None:
                wanted = sorted(set(users))
                params: tuple[Any, ...] = (
                    (wanted,) if name == "postgresql" else (json.dumps(wanted),)
                )
                sql = _since_sql(name, changed=False)
            elif name == "postgresql":
                params = (list(cursor.xip), cursor.xmax)
                sql = _since_sql(name, changed=True)
            else:
                params = (cursor.history_pk,)
                sql = _since_sql(name, changed=True)
            rows = connection.exec_driver_sql(sql, params).fetchall()
        fixes: list[StoredFix] = []
        mark: Any = None
        for user, t, lat, lon, alt, e, n, acc, source, head in rows:
            if user is None:  # the header row: this snapshot's cursor
                mark = head
                continue
            position = (e, n) if e is not None else None
            fixes.append(StoredFix(user, t, lat, lon, alt, position, acc, source))
        return fixes, FixCursor.parse(name, mark)

    def history(self, user: str, limit: int) -> list[StoredFix]:
        """A user's newest stored fixes, newest first."""
        query = (
            select(FixHistoryRow)
            .where(FixHistoryRow.user == user)
            .order_by(FixHistoryRow.pk.desc())
            .limit(limit)
        )
        with self._tx() as s:
            return [_stored(r) for r in s.scalars(query)]

    def prune(self, keep_per_user: int) -> int:
        """Delete history rows beyond the newest ``keep_per_user`` of each user; the count."""
        ranked = select(
            FixHistoryRow.pk,
            func.row_number()
            .over(partition_by=FixHistoryRow.user, order_by=FixHistoryRow.pk.desc())
            .label("rank"),
        ).subquery()
        old = select(ranked.c.pk).where(ranked.c.rank > keep_per_user)
        with self._tx() as s:
            result = s.execute(delete(FixHistoryRow).where(FixHistoryRow.pk.in_(old)))
            return int(getattr(result, "rowcount", 0) or 0)

    def outcomes(self, session_pk: int) -> list[tuple[int, dict[str, Any] | None]]:
        """``(slot, outcome)`` of every decided slot of a session, in slot order: only the
        ``outcome`` of each slot body's ``clock`` record (None when it has none), read in
        the database, not the whole bodies (a wall slot's lists every user it used)."""
        outcome = DecisionRow.body[("clock", "outcome")]
        query = (
            select(DecisionRow.slot, outcome)
            .where(DecisionRow.session_pk == session_pk)
            .order_by(DecisionRow.slot)
        )
        with self._tx() as s:
            return [
                (int(slot), value if isinstance(value, dict) else None)
                for slot, value in s.execute(query)
            ]

    def add_wall_decision(
        self, session_pk: int, body_json: str, record: DecisionRecord, warm_only: bool = False
    ) -> bool | None:
        """Commit a wall slot's decision whose body is JSON text already (issue 23's fast
        path, :mod:`service.api.wallslot`: the body's positions are serialised once, for
        the digest and the row alike); True stored, False the session was ended (nothing
        stored), None the slot was decided already (another replica's).

        As :meth:`service.db.repository.Repository.add_decision`: the insert first (it
        takes SQLite's write lock), then the session's status, in one transaction
        (``warm_only``: then rolled back, see :meth:`warm_wall_decision`).
        """
        values = {**record.row_values(session_pk, utcnow()), "body_json": body_json}
        if self._wall_engine is not None:  # SQLite, seen before
            return self._add_wall_sqlite(self._wall_engine, session_pk, values, warm_only)
        try:
            with self._tx() as s:
                connection = s.connection()
                if connection.dialect.name == "sqlite":
                    # Not in this pooled connection: on the wall decisions' own, which
                    # never checkpoints (below).
                    self._wall_engine = connection.engine
                else:
                    self._insert_wall(connection, session_pk, values, warm_only)
        except IntegrityError:
            return None
        except _Ended:
            return False
        if self._wall_engine is not None:
            return self._add_wall_sqlite(self._wall_engine, session_pk, values, warm_only)
        return True

    def _add_wall_sqlite(
        self, engine: Engine, session_pk: int, values: dict[str, Any], warm_only: bool
    ) -> bool | None:
        """SQLite checkpoints its write-ahead log on the commit that takes it past 1,000
        pages, whichever connection commits: two file syncs and megabytes of copying, now
        and then on a deadline's commit.  The wall decisions commit on a connection of
        their own with ``wal_autocheckpoint`` 0, so the feed's writes checkpoint instead
        (and :meth:`checkpoint` before a deadline)."""
        with self._wall_lock:
            if self._wall is None:
                self._wall = engine.connect()
                self._wall.exec_driver_sql("PRAGMA wal_autocheckpoint=0")
                self._wall.commit()  # the statement's autobegun transaction
            connection = self._wall
            try:
                with connection.begin():
                    self._insert_wall(connection, session_pk, values, warm_only)
            except IntegrityError:
                return None
            except _Ended:
                return False
            except Exception:
                self._wall = None  # a broken connection: a new one next time
                connection.invalidate()
                raise
        return True

    @staticmethod
    def _insert_wall(
        connection: Connection, session_pk: int, values: dict[str, Any], warm_only: bool
    ) -> None:
        connection.execute(_wall_insert(connection.dialect.name), values)
        status = connection.execute(_STATUS, {"pk": session_pk}).scalar()
        if status != "active" or warm_only:
            raise _Ended

    def warm_wall_decision(self, session_pk: int) -> None:
        """:meth:`add_wall_decision` of a slot 0 rolled back: its statements compiled and
        cached before the first deadline (the first compile costs milliseconds)."""
        record = DecisionRecord(0, "0" * 64, [0.0, 0.0], [0.0], [0.0], 0.0, 0.0, 0.0)
        self.add_wall_decision(session_pk, "{}", record, warm_only=True)

    def checkpoint(self) -> None:
        """SQLite: copy the write-ahead log into the database now (``PASSIVE``: waits for
        no one), so that the next commits restart a short log; PostgreSQL: nothing.

        A wall deadline's scheduler calls it a quarter second ahead: SQLite checkpoints
        on the commit that takes the log past 1,000 pages (about a second of 1,000 users'
        fixes here), two file syncs that would otherwise land, now and then, on the
        deadline's own commit.
        """
        with self._tx() as s:
            connection = s.connection()
            if connection.dialect.name == "sqlite":
                connection.exec_driver_sql("PRAGMA wal_checkpoint(PASSIVE)").fetchall()

    # -- wall clocks -------------------------------------------------------------
    def add_clock(self, s: Session, session_pk: int, session_id: str) -> None:
        """The lease row of a new wall session (in the session's own transaction)."""
        s.add(SessionClockRow(session_pk=session_pk, session_id=session_id, epoch=0))

    def open_clocks(self) -> list[tuple[int, str]]:
        """``(session_pk, session_id)`` of every wall session not finished and not ended."""
        query = (
            select(SessionClockRow.session_pk, SessionClockRow.session_id)
            .join(SessionRow, SessionRow.pk == SessionClockRow.session_pk)
            .where(SessionClockRow.finished.is_(False), SessionRow.status == "active")
            .order_by(SessionClockRow.session_pk)
        )
        with self._tx() as s:
            return [(int(pk), str(sid)) for pk, sid in s.execute(query)]

    def hold(self, session_pk: int, owner: str, lease_s: float) -> bool:
        """Take or renew the session's lease for ``owner``; False when another holds it.

        Free, already ``owner``'s, or not renewed for ``lease_s`` by the database's clock:
        one statement decides and writes, so two replicas never both get True.
        """
        row = SessionClockRow
        statement = (
            update(row)
            .where(
                row.session_pk == session_pk,
                row.finished.is_(False),
                or_(
                    row.owner.is_(None),
                    row.owner == owner,
                    row.renewed_at < db_now_minus(lease_s),
                ),
            )
            .values(
                owner=owner,
                renewed_at=db_now(),
                epoch=row.epoch + case((row.owner == owner, 0), else_=1),
            )
        )
        with self._tx() as s:
            return bool(getattr(s.execute(statement), "rowcount", 0))

    def finish(self, session_pk: int, owner: str) -> None:
        """Every slot is decided: the lease is released for good."""
        with self._tx() as s:
            s.execute(
                update(SessionClockRow)
                .where(and_(SessionClockRow.session_pk == session_pk))
                .values(finished=True, owner=None)
            )

    def clock(self, session_pk: int) -> dict[str, Any] | None:
        """The lease as JSON (``owner``, ``epoch``, ``finished``), or None."""
        with self._tx() as s:
            row = s.get(SessionClockRow, session_pk)
            if row is None:
                return None
            return {"owner": row.owner, "epoch": row.epoch, "finished": row.finished}


_HISTORY = Base.metadata.tables[FixHistoryRow.__tablename__]
_LATEST = Base.metadata.tables[FixRow.__tablename__]


_STORED_COLUMNS = (
    "user",
    "time_s",
    "lat_deg",
    "lon_deg",
    "alt_m",
    "east_m",
    "north_m",
    "accuracy_m",
    "source",
)
_COMPILED: dict[tuple[str, str], tuple[str, tuple[str, ...] | None]] = {}


def _latest_sql(dialect: str, by_user: bool) -> str:
    """The latest fixes' query in the driver's own SQL: every row, or the rows of the users
    in the one parameter (``unnest`` of an array in PostgreSQL, ``json_each`` in SQLite)."""
    columns = ", ".join(f'"{c}"' for c in _STORED_COLUMNS)
    sql = f"SELECT {columns} FROM {_LATEST.name}"
    if not by_user:
        return sql
    if dialect == "postgresql":
        # A hash join with the array, not ``= ANY``: that compares each row with every
        # element (1,000 users: a million comparisons).
        return (
            f"SELECT {', '.join(f'f.{c}' for c in columns.split(', '))} FROM {_LATEST.name} f "
            'JOIN unnest(%s::varchar[]) AS w(u) ON f."user" = w.u'
        )
    return sql + ' WHERE "user" IN (SELECT value FROM json_each(?))'


class _Ended(Exception):
    """The session was ended before the decision's commit: roll it back."""


_STATUS = select(SessionRow.status).where(SessionRow.pk == bindparam("pk"))
_WALL_INSERTS: dict[str, Any] = {}


def _wall_insert(dialect: str) -> Any:
    """The decision insert with the body bound as JSON text: as given on SQLite (the column
    holds text), cast on PostgreSQL."""
    if dialect not in _WALL_INSERTS:
        text = bindparam("body_json", type_=String())
        body = cast(text, JSON) if dialect == "postgresql" else text
        table = Base.metadata.tables[DecisionRow.__tablename__]
        _WALL_INSERTS[dialect] = insert(table).values(body=body)
    return _WALL_INSERTS[dialect]


@dataclass(frozen=True)
class FixCursor:
    """Where a read of the latest fixes stood, so that the next reads only what changed.

    SQLite: ``history_pk``, the highest ``feed_fix_history.pk`` the read's snapshot held.
    Every stored fix adds a history row in the transaction that upserts the latest fix,
    and SQLite has one writer at a time: a later commit's rows get higher keys than any
    an earlier snapshot held (the key is the largest plus one, and the largest row, the
    newest of its user, is never pruned).  So a user whose latest fix changed after the
    read has a history row above ``history_pk``, whatever the commit order of replicas.

    PostgreSQL: keys come from a sequence before the commit, so a key order is not a
    commit order (a transaction may take key 10, commit after one that took 11 and was
    read).  The cursor is instead the read's snapshot (``pg_current_snapshot()`` of the
    statement, low 32 bits of its ``xmax`` and in-progress ``xip``): a latest-fix row
    version written after it has an ``xmin`` that the snapshot did not see, one of its
    ``xip`` or at or after its ``xmax`` (modulo 2^32, within 2^31).  Fixes are written
    without savepoints (:meth:`PositionStore.add_fixes`), so ``xmin`` is a top-level
    transaction's.  A row's ``xmin`` that is older than 2^31 transactions (frozen) may
    read as changed: read once more, harmless.
    """

    history_pk: int = 0
    xmax: int = 0
    xip: tuple[int, ...] = ()

    @classmethod
    def parse(cls, dialect: str, mark: Any) -> FixCursor:
        """The cursor from a read's header value (max history key, or snapshot text)."""
        if dialect != "postgresql":
            return cls(history_pk=int(mark or 0))
        _, xmax, xip = str(mark).split(":")
        low = 0xFFFFFFFF
        return cls(xmax=int(xmax) & low, xip=tuple(int(x) & low for x in xip.split(",") if x))


def _since_sql(dialect: str, changed: bool) -> str:
    """:meth:`PositionStore.latest_since`'s statement: a header row holding the cursor (the
    user null), then the fixes, in one statement (one snapshot)."""
    columns = ", ".join(f'f."{c}"' for c in _STORED_COLUMNS)
    if dialect == "postgresql":
        header = (
            "SELECT NULL::varchar, NULL::float8, NULL::float8, NULL::float8, NULL::float8,"
            " NULL::float8, NULL::float8, NULL::float8, NULL::varchar,"
            " pg_current_snapshot()::text"
        )
        if not changed:
            where = 'JOIN unnest(%s::varchar[]) AS w(u) ON f."user" = w.u'
        else:
            xid = "f.xmin::text::bigint"
            where = (
                f"WHERE {xid} = ANY(%s::bigint[])"
                f" OR mod(mod({xid} - %s, 4294967296) + 4294967296, 4294967296) < 2147483648"
            )
        return f"{header} UNION ALL SELECT {columns}, NULL FROM {_LATEST.name} f {where}"
    header = "SELECT " + "NULL, " * len(_STORED_COLUMNS) + f"(SELECT max(pk) FROM {_HISTORY.name})"
    if not changed:
        where = 'WHERE f."user" IN (SELECT value FROM json_each(?))'
    else:
        where = f'WHERE f."user" IN (SELECT "user" FROM {_HISTORY.name} WHERE pk > ?)'
    return f"{header} UNION ALL SELECT {columns}, NULL FROM {_LATEST.name} f {where}"


def _driver_statement(dialect: Any, which: str) -> tuple[str, tuple[str, ...] | None]:
    """``(sql, keys)``: the history insert or the latest-fix upsert compiled for ``dialect``
    (cached); ``keys`` orders a row's values for a positional driver, None: by name."""
    key = (dialect.name, which)
    if key not in _COMPILED:
        statement = insert(_HISTORY) if which == "history" else _upsert(dialect.name)
        columns = ["user", *_FIXED_COLUMNS]
        compiled = statement.compile(dialect=dialect, column_keys=columns)
        order = compiled.positiontup
        _COMPILED[key] = (str(compiled), tuple(order) if order is not None else None)
    return _COMPILED[key]


def _upsert(dialect: str) -> Any:
    module: Any = postgresql if dialect == "postgresql" else sqlite
    table = _LATEST
    statement = module.insert(table)
    columns = {c: getattr(statement.excluded, c) for c in _FIXED_COLUMNS}
    return statement.on_conflict_do_update(
        index_elements=[table.c.user],
        set_=columns,
        where=statement.excluded.time_s >= table.c.time_s,
    )


_FIXED_COLUMNS = (
    "source",
    "time_s",
    "received_s",
    "lat_deg",
    "lon_deg",
    "alt_m",
    "east_m",
    "north_m",
    "accuracy_m",
    "speed_mps",
)
