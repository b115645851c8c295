"""Live flights and vehicle claims: the part of the repository that lets replicas agree.

A flight is created together with its vehicle's claim, in one transaction:
the claim's primary key is the vehicle's name, so of two replicas (or two
requests) claiming one vehicle at the same instant the database lets exactly
one in; the other gets :class:`VehicleClaimedError` naming the session that
holds the vehicle.  The instance driving a flight renews its claim's lease;
when the lease runs out (the process was killed), another instance takes the
claim over with a compare-and-set on ``epoch`` and resumes the flight from
its stored snapshot.  The claim is deleted in the same transaction that
stores the flight's final state.

What grows with a flight -- its targets, decisions and events -- is stored as rows,
one per slot and one per event, and a save writes only the slots that changed and the
new events (:mod:`service.db.flight_layout`): an event costs the same at slot 2,000 as at
slot 2.  The records read back are the whole view and snapshot, as they were given.

Leases are timed by the database's clock (:class:`~service.db.base.db_now`), never a
replica's: a renewal stores the database's time, and "expired" is decided in the same
statement as the take-over, so replicas whose clocks disagree still never fly one
vehicle twice.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

from sqlalchemy import delete, insert, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.db import flight_layout
from service.db.base import Store, Transactions, aware, aware_or_none, db_now, db_now_minus
from service.db.models import FlightEventRow, FlightRow, FlightSlotRow, VehicleClaimRow, utcnow

#: Stored events a writer keeps in memory to find which of a view's window are new
#: (more than a window: the controller keeps 50).
EVENT_TAIL = 200
#: A save compares the last RECENT_SLOTS slots of a flight with what it stored (the
#: controller changes its current target only); every FULL_EVERY_S, at the flight's end
#: and on a writer's first save it compares them all, so that any other change is
#: stored within that time.
RECENT_SLOTS = 64
FULL_EVERY_S = 5.0


class VehicleClaimedError(Exception):
    """The vehicle is controlled by another flight (``claim`` says whose)."""

    def __init__(self, claim: ClaimRecord | None) -> None:
        who = f"session {claim.session_id}" if claim is not None else "another flight"
        super().__init__(f"the vehicle is controlled by {who}")
        self.claim = claim


@dataclass(frozen=True)
class NewFlight:
    """One flight to store with its vehicle's claim (:meth:`FlightStore.create_many`)."""

    flight_id: str
    session_pk: int
    session_id: str
    vehicle: str
    request: dict[str, Any]
    view: dict[str, Any]


class SessionFlyingError(Exception):
    """The session already has a flight that has not ended (``flight`` is it)."""

    def __init__(self, flight: FlightRecord) -> None:
        super().__init__(f"the session already flies {flight.vehicle!r} (flight {flight.id})")
        self.flight = flight


@dataclass(frozen=True)
class FlightRecord:
    """A stored flight (``ended_at`` None while it may still control its vehicle)."""

    pk: int
    id: str
    session_pk: int
    session_id: str
    vehicle: str
    state: str
    request: dict[str, Any]
    snapshot: dict[str, Any] | None
    view: dict[str, Any]
    created_at: datetime
    updated_at: datetime
    ended_at: datetime | None
    abort_action: str | None = None


@dataclass(frozen=True)
class FlightStatus:
    """The small columns of a stored flight: what a poll needs, without view and snapshot."""

    state: str
    updated_at: datetime
    ended_at: datetime | None
    abort_action: str | None


@dataclass(frozen=True)
class ClaimRecord:
    """Who controls a vehicle: the flight, its session and the instance driving it."""

    vehicle: str
    session_id: str
    flight_id: str
    owner: str
    epoch: int
    claimed_at: datetime
    renewed_at: datetime

    def age_s(self, now: datetime | None = None) -> float:
        """Seconds since the owner last renewed the claim, by this process's clock (for
        display: leases are decided by the database's, :meth:`FlightStore.expired_claims`)."""
        return ((now or utcnow()) - self.renewed_at).total_seconds()


def event_key(event: dict[str, Any]) -> str:
    """An event's identity: its canonical JSON (events carry their time to the ms)."""
    return json.dumps(event, sort_keys=True, separators=(",", ":"), default=str)


@dataclass
class _Written:
    """What this process last stored of a flight it writes (to write only the changes)."""

    pk: int
    cols: dict[str, dict[int, Any]] = field(default_factory=dict)  # column -> slot -> doc
    tail: list[dict[str, Any]] = field(default_factory=list)  # last events, oldest first
    keys: list[str] = field(default_factory=list)  # their event_key
    seq: int = 0  # the last event's number
    full_at: float = float("-inf")  # time.monotonic() of the last whole comparison
    rows: set[str] = field(default_factory=set)  # the slot columns stored as rows

    def key_of(self) -> Any:
        """:func:`event_key`, known at once for the events stored from this process (the
        window's events are the very objects stored: an event is never changed)."""
        known = {id(e): k for e, k in zip(self.tail, self.keys, strict=True)}

        def key(event: dict[str, Any]) -> str:
            return known.get(id(event)) or event_key(event)

        return key



def _slot_docs(s: Session, flight_pk: int) -> dict[int, dict[str, Any]]:
    rows = s.execute(
        select(FlightSlotRow.slot, FlightSlotRow.target, FlightSlotRow.record,
               FlightSlotRow.decision).where(FlightSlotRow.flight_pk == flight_pk)
    )  # fmt: skip
    return {
        r.slot: {c: v for c, v in zip(flight_layout.SLOT_COLUMNS, r[1:], strict=True)
                 if v is not None}
        for r in rows
    }  # fmt: skip


def _columns(slots: dict[int, dict[str, Any]]) -> dict[str, dict[int, Any]]:
    cols: dict[str, dict[int, Any]] = {c: {} for c in flight_layout.SLOT_COLUMNS}
    for slot in sorted(slots):
        for column, doc in slots[slot].items():
            cols[column][slot] = doc
    return cols


def _last_events(s: Session, flight_pk: int, n: int) -> tuple[list[dict[str, Any]], int]:
    """The last ``n`` events of a flight (oldest first) and the last one's number."""
    rows = s.execute(
        select(FlightEventRow.seq, FlightEventRow.event)
        .where(FlightEventRow.flight_pk == flight_pk)
        .order_by(FlightEventRow.seq.desc())
        .limit(max(n, 1))
    ).all()
    seq = rows[0].seq if rows else 0
    return [r.event for r in reversed(rows)][-n:] if n else [], seq


def _flight(s: Session, row: FlightRow) -> FlightRecord:
    stored_view = dict(row.view)
    stored_snapshot = dict(row.snapshot) if row.snapshot is not None else None
    events, _ = _last_events(s, row.pk, flight_layout.events_needed(stored_view, stored_snapshot))
    view, snapshot = flight_layout.join(stored_view, stored_snapshot, _slot_docs(s, row.pk), events)
    return FlightRecord(
        pk=row.pk,
        id=row.id,
        session_pk=row.session_pk,
        session_id=row.session_id,
        vehicle=row.vehicle,
        state=row.state,
        request=dict(row.request),
        snapshot=snapshot,
        view=view,
        created_at=aware(row.created_at),
        updated_at=aware(row.updated_at),
        ended_at=aware_or_none(row.ended_at),
        abort_action=row.abort_action,
    )


def _claim(row: VehicleClaimRow) -> ClaimRecord:
    return ClaimRecord(
        vehicle=row.vehicle,
        session_id=row.session_id,
        flight_id=row.flight_id,
        owner=row.owner,
        epoch=row.epoch,
        claimed_at=aware(row.claimed_at),
        renewed_at=aware(row.renewed_at),
    )


_MISSING = object()


def write_rows(
    s: Session,
    written: _Written,
    parts: flight_layout.Split,
    new_events: list[dict[str, Any]],
) -> _Written:
    """Store the slot documents of ``parts`` that differ from ``written`` and append
    ``new_events``; ``written`` becomes what is stored (the caller forgets it when the
    transaction fails)."""
    cols = written.cols
    changed: dict[int, dict[str, Any]] = {}  # slot -> column -> new doc (None: removed)
    for column, docs in parts.cols.items():
        old = cols.get(column, {})
        for slot, doc in docs.items():
            if old.get(slot, _MISSING) != doc:
                changed.setdefault(slot, {})[column] = doc
        if parts.full:
            for slot in [n for n in old if n not in docs]:
                changed.setdefault(slot, {})[column] = None
    for slot in sorted(changed):
        values = changed[slot]
        exists = any(slot in docs for docs in cols.values())
        for column, doc in values.items():
            if doc is None:
                cols.setdefault(column, {}).pop(slot, None)
            else:
                cols.setdefault(column, {})[slot] = doc
        if exists:
            s.execute(
                update(FlightSlotRow)
                .where(FlightSlotRow.flight_pk == written.pk, FlightSlotRow.slot == slot)
                .values(**values)
            )
        else:
            s.execute(insert(FlightSlotRow).values(flight_pk=written.pk, slot=slot, **values))
    seq = written.seq
    if new_events:
        s.execute(
            insert(FlightEventRow),
            [{"flight_pk": written.pk, "seq": seq + i, "event": e}
             for i, e in enumerate(new_events, start=1)],
        )  # fmt: skip
        seq += len(new_events)
    written.tail = [*written.tail, *new_events][-EVENT_TAIL:]
    written.keys = [*written.keys, *(event_key(e) for e in new_events)][-EVENT_TAIL:]
    written.seq = seq
    return written


class WholeSaveNeeded(Exception):
    """:meth:`FlightStore.save_changes` cannot store only the changes (this process has not
    stored the flight whole yet, or its rows are laid out otherwise): save it whole."""


class FlightStore(Store):
    """Blocking access to ``flights`` and ``vehicle_claims`` (one transaction per call).

    A flight's writer (the instance driving it) keeps what it last stored of it in
    memory, so that a save writes only the changes; a take-over forgets it.
    """

    def __init__(self, tx: Transactions) -> None:
        super().__init__(tx)
        self._written: dict[str, _Written] = {}
        self._write_lock = threading.Lock()

    def _load(self, s: Session, flight_id: str) -> _Written | None:
        pk = s.scalar(select(FlightRow.pk).where(FlightRow.id == flight_id))
        if pk is None:
            return None
        tail, seq = _last_events(s, pk, EVENT_TAIL)
        rest = s.execute(select(FlightRow.view, FlightRow.snapshot).where(FlightRow.pk == pk)).one()
        keys = [event_key(e) for e in tail]
        written = _Written(pk, _columns(_slot_docs(s, pk)), tail, keys, seq)
        written.rows = flight_layout.row_columns(rest.view, rest.snapshot)
        return written

    def create(
        self,
        *,
        flight_id: str,
        session_pk: int,
        session_id: str,
        vehicle: str,
        owner: str,
        state: str,
        request: dict[str, Any],
        view: dict[str, Any],
    ) -> FlightRecord:
        """Store a new flight and claim its vehicle, atomically.

        Raises
        ------
        VehicleClaimedError
            Another flight holds the vehicle (this one is not stored).
        SessionFlyingError
            The session already has a flight that has not ended.
        """
        return self.create_many(
            [
                NewFlight(
                    flight_id=flight_id,
                    session_pk=session_pk,
                    session_id=session_id,
                    vehicle=vehicle,
                    request=request,
                    view=view,
                )
            ],
            owner=owner,
            state=state,
        )[0]

    def create_many(
        self, flights: list[NewFlight], *, owner: str, state: str
    ) -> list[FlightRecord]:
        """Store new flights and claim all their vehicles in one transaction: all or none.

        A fleet flight (issue 25) claims every vehicle this way: a conflict on any one
        stores and claims nothing.

        Raises
        ------
        VehicleClaimedError
            Another flight holds one of the vehicles (``claim`` is the first such).
        SessionFlyingError
            One of the sessions already has a flight that has not ended.
        """
        now = utcnow()
        try:
            records: list[FlightRecord] = []
            written: dict[str, _Written] = {}
            with self._tx() as s:
                # The claims are written first: they take SQLite's write lock before any
                # read, so a racing replica waits (busy timeout) and then meets the key.
                for new in flights:
                    s.execute(
                        insert(VehicleClaimRow).values(
                            vehicle=new.vehicle,
                            session_id=new.session_id,
                            flight_id=new.flight_id,
                            owner=owner,
                            epoch=0,
                            claimed_at=db_now(),
                            renewed_at=db_now(),
                        )
                    )
                for new in flights:
                    current = s.scalar(
                        select(FlightRow).where(
                            FlightRow.session_pk == new.session_pk, FlightRow.ended_at.is_(None)
                        )
                    )
                    if current is not None:
                        raise SessionFlyingError(_flight(s, current))  # rolls the claims back
                    row = FlightRow(
                        id=new.flight_id,
                        session_pk=new.session_pk,
                        session_id=new.session_id,
                        vehicle=new.vehicle,
                        created_at=now,
                        updated_at=now,
                        state=state,
                        request=new.request,
                        snapshot=None,
                        view=new.view,
                    )
                    parts = flight_layout.split(new.view, None)
                    new_events = flight_layout.split_events(parts, [], event_key)
                    row.view = parts.view
                    s.add(row)
                    s.flush()
                    written[new.flight_id] = write_rows(s, _Written(row.pk), parts, new_events)
                    records.append(_flight(s, row))
            with self._write_lock:
                self._written.update(written)
            return records
        except IntegrityError as exc:
            holders = (self.claim(new.vehicle) for new in flights)
            raise VehicleClaimedError(next((c for c in holders if c is not None), None)) from exc

    def _records(self, statement: Any) -> list[FlightRecord]:
        with self._tx() as s:
            return [_flight(s, row) for row in s.scalars(statement)]

    def get(self, flight_id: str) -> FlightRecord | None:
        """The flight with this id, or None."""
        found = self._records(select(FlightRow).where(FlightRow.id == flight_id))
        return found[0] if found else None

    def status(self, flight_id: str) -> FlightStatus | None:
        """State, update time, end and asked abort of a flight (its JSON is not read)."""
        small = select(FlightRow.state, FlightRow.updated_at, FlightRow.ended_at)
        with self._tx() as s:
            row = s.execute(
                small.add_columns(FlightRow.abort_action).where(FlightRow.id == flight_id)
            ).first()
            if row is None:
                return None
            return FlightStatus(
                row.state, aware(row.updated_at), aware_or_none(row.ended_at), row.abort_action
            )

    def latest(self, session_id: str) -> FlightRecord | None:
        """The session's most recent flight, or None."""
        found = self._records(
            select(FlightRow)
            .where(FlightRow.session_id == session_id)
            .order_by(FlightRow.pk.desc())
            .limit(1)
        )
        return found[0] if found else None

    def unended(self) -> list[FlightRecord]:
        """Every flight that has not ended, oldest first."""
        return self._records(
            select(FlightRow).where(FlightRow.ended_at.is_(None)).order_by(FlightRow.pk)
        )

    def save(
        self,
        flight_id: str,
        *,
        state: str,
        view: dict[str, Any],
        snapshot: dict[str, Any] | None,
        ended: bool,
    ) -> bool:
        """Store the flight's state; when ``ended``, also release its claim.

        Returns
        -------
        bool
            False when the flight does not exist or had already ended.
        """

        def parts(written: _Written) -> flight_layout.Split:
            parts = self._split(written, view, snapshot, ended)
            written.rows = set(parts.cols)
            return parts

        return self._store(flight_id, state, ended, parts)

    def save_changes(
        self,
        flight_id: str,
        *,
        state: str,
        view: dict[str, Any],
        snapshot: dict[str, Any],
        slots: dict[str, dict[int, Any]],
        ended: bool = False,
    ) -> bool:
        """Store a flight's state from what changed since this process last stored it: a
        write whose cost does not grow with the flight (issue 24 section 2).

        Parameters
        ----------
        view, snapshot : dict
            The view and snapshot with ``None`` in place of their slot collections (the
            view's and the snapshot's ``targets``, the snapshot's ``decisions``).
        slots : dict
            The documents of the slots that changed: ``"target"`` (the view's rows),
            ``"record"`` (the snapshot's), ``"decision"``, each slot -> document.

        Returns
        -------
        bool
            As :meth:`save`.

        Raises
        ------
        WholeSaveNeeded
            This process has not stored the flight whole since it last failed to store
            it (or ever), or the stored rows are laid out otherwise: nothing was written;
            :meth:`save` it whole.
        """
        parts = flight_layout.partial(view, snapshot, slots)

        def checked(written: _Written) -> flight_layout.Split:
            if set(parts.cols) != written.rows:
                raise WholeSaveNeeded(f"flight {flight_id}: its rows are laid out otherwise")
            return parts

        with self._write_lock:
            if flight_id not in self._written:
                raise WholeSaveNeeded(f"flight {flight_id}: not stored whole from here yet")
        return self._store(flight_id, state, ended, checked)

    def _store(
        self,
        flight_id: str,
        state: str,
        ended: bool,
        make_parts: Any,
    ) -> bool:
        now = utcnow()
        with self._write_lock:
            try:
                with self._tx() as s:
                    written = self._written.get(flight_id) or self._load(s, flight_id)
                    if written is None:
                        return False
                    parts: flight_layout.Split = make_parts(written)
                    new_events = flight_layout.split_events(parts, written.keys, written.key_of())
                    values: dict[str, Any] = {"state": state, "view": parts.view,
                                              "updated_at": now}  # fmt: skip
                    if parts.snapshot is not None:
                        values["snapshot"] = parts.snapshot
                    elif new_events:
                        self._keep_history(s, written, values)
                    if ended:
                        values["ended_at"] = now
                    result = s.execute(
                        update(FlightRow)
                        .where(FlightRow.pk == written.pk, FlightRow.ended_at.is_(None))
                        .values(**values)
                    )
                    if not getattr(result, "rowcount", 0):
                        self._written.pop(flight_id, None)
                        return False
                    stored = write_rows(s, written, parts, new_events)
                    if ended:
                        s.execute(
                            delete(VehicleClaimRow).where(VehicleClaimRow.flight_id == flight_id)
                        )
            except WholeSaveNeeded:
                raise  # nothing written; what this process stored is still as it was
            except BaseException:
                self._written.pop(flight_id, None)  # read afresh next time
                raise
            if ended:
                self._written.pop(flight_id, None)
            else:
                self._written[flight_id] = stored
            return True

    @staticmethod
    def _split(
        written: _Written, view: dict[str, Any], snapshot: dict[str, Any] | None, ended: bool
    ) -> flight_layout.Split:
        """``view`` and ``snapshot`` split: only their last :data:`RECENT_SLOTS` slots,
        unless the whole comparison is due (every :data:`FULL_EVERY_S`, at the end, for
        a flight this process has not compared yet) or the recent ones do not fit."""
        clock = time.monotonic()
        if not ended and clock - written.full_at < FULL_EVERY_S:
            parts = flight_layout.split(view, snapshot, RECENT_SLOTS)
            if all(parts.counts[c] >= len(written.cols.get(c, ())) for c in parts.cols):
                return parts
        written.full_at = clock
        return flight_layout.split(view, snapshot)

    @staticmethod
    def _keep_history(s: Session, written: _Written, values: dict[str, Any]) -> None:
        """A save without a snapshot appends events: the stored snapshot's history, a
        count of the last events, is written out whole first (it would shift)."""
        snapshot = s.scalar(select(FlightRow.snapshot).where(FlightRow.pk == written.pk))
        if snapshot is None:
            return
        count = snapshot.get(flight_layout.SNAPSHOT_HISTORY)
        if isinstance(count, int) and not isinstance(count, bool):
            history = written.tail[max(len(written.tail) - count, 0) :] if count else []
            values["snapshot"] = {**snapshot, flight_layout.SNAPSHOT_HISTORY: history}

    def request_abort(self, flight_id: str, action: str) -> bool:
        """Ask the instance driving the flight to abort it; False when it has ended."""
        with self._tx() as s:
            result = s.execute(
                update(FlightRow)
                .where(FlightRow.id == flight_id, FlightRow.ended_at.is_(None))
                .values(abort_action=action)
            )
            return bool(getattr(result, "rowcount", 0))

    # -- claims ------------------------------------------------------------------
    def claim(self, vehicle: str) -> ClaimRecord | None:
        """The claim on ``vehicle``, or None when no flight controls it."""
        with self._tx() as s:
            row = s.get(VehicleClaimRow, vehicle)
            return _claim(row) if row is not None else None

    def claims(self) -> list[ClaimRecord]:
        """Every claim, by vehicle name."""
        return self._all(select(VehicleClaimRow).order_by(VehicleClaimRow.vehicle), _claim)

    def renew(self, owner: str, flight_ids: Iterator[str] | list[str]) -> set[str]:
        """Renew ``owner``'s claims of ``flight_ids``; the ids it still holds."""
        ids = list(flight_ids)
        if not ids:
            return set()
        with self._tx() as s:
            s.execute(
                update(VehicleClaimRow)
                .where(VehicleClaimRow.owner == owner, VehicleClaimRow.flight_id.in_(ids))
                .values(renewed_at=db_now())
            )
            held = s.scalars(
                select(VehicleClaimRow.flight_id).where(
                    VehicleClaimRow.owner == owner, VehicleClaimRow.flight_id.in_(ids)
                )
            )
            return set(held)

    def expired_claims(self, lease_s: float) -> list[ClaimRecord]:
        """The claims not renewed for ``lease_s`` by the database's clock, by vehicle name."""
        return self._all(
            select(VehicleClaimRow)
            .where(VehicleClaimRow.renewed_at < db_now_minus(lease_s))
            .order_by(VehicleClaimRow.vehicle),
            _claim,
        )

    def take_over(
        self, claim: ClaimRecord, owner: str, *, expired_after_s: float | None = None
    ) -> ClaimRecord | None:
        """Make ``owner`` the driver of a claim seen as ``claim`` (compare-and-set on epoch).

        Parameters
        ----------
        claim : ClaimRecord
            The claim as read; it is taken only if nobody changed it since.
        owner : str
        expired_after_s : float, optional
            Take it only if it has not been renewed for this long, by the database's
            clock, in the same statement (how a replica adopts an orphan).

        Returns
        -------
        ClaimRecord or None
            The new claim, or None when someone else changed it first (or it is live).
        """
        unchanged = [
            VehicleClaimRow.vehicle == claim.vehicle,
            VehicleClaimRow.flight_id == claim.flight_id,
            VehicleClaimRow.epoch == claim.epoch,
        ]
        if expired_after_s is not None:
            unchanged.append(VehicleClaimRow.renewed_at < db_now_minus(expired_after_s))
        with self._write_lock:
            self._written.pop(claim.flight_id, None)  # the new driver reads it afresh
        with self._tx() as s:
            result = s.execute(
                update(VehicleClaimRow)
                .where(*unchanged)
                .values(owner=owner, epoch=claim.epoch + 1, renewed_at=db_now())
            )
            if not getattr(result, "rowcount", 0):
                return None
            row = s.get(VehicleClaimRow, claim.vehicle)
            return _claim(row) if row is not None else None

    def release(self, flight_id: str) -> None:
        """Delete the claim of ``flight_id`` (if any)."""
        with self._tx() as s:
            s.execute(delete(VehicleClaimRow).where(VehicleClaimRow.flight_id == flight_id))
