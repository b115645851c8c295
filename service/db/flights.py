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

Leases are timed by the database's clock (:class:`~service.db.base.db_now`), never a
replica's: a renewal stores the database's time, and "expired" is decided in the same
statement as the take-over, so replicas whose clocks disagree still never fly one
vehicle twice.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import delete, insert, select, update
from sqlalchemy.exc import IntegrityError

from service.db.base import Store, aware, aware_or_none, db_now, db_now_minus
from service.db.models import FlightRow, VehicleClaimRow, utcnow


class VehicleClaimedError(Exception):
    """The vehicle is controlled by another flight (``claim`` says whose)."""

    def __init__(self, claim: ClaimRecord | None) -> None:
        who = f"session {claim.session_id}" if claim is not None else "another flight"
        super().__init__(f"the vehicle is controlled by {who}")
        self.claim = claim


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


def _flight(row: FlightRow) -> FlightRecord:
    return FlightRecord(
        pk=row.pk,
        id=row.id,
        session_pk=row.session_pk,
        session_id=row.session_id,
        vehicle=row.vehicle,
        state=row.state,
        request=dict(row.request),
        snapshot=dict(row.snapshot) if row.snapshot is not None else None,
        view=dict(row.view),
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


class FlightStore(Store):
    """Blocking access to ``flights`` and ``vehicle_claims`` (one transaction per call)."""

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
        now = utcnow()
        try:
            with self._tx() as s:
                # The claim is written first: it takes SQLite's write lock before any read,
                # so a racing replica waits (busy timeout) and then meets the primary key.
                s.execute(
                    insert(VehicleClaimRow).values(
                        vehicle=vehicle,
                        session_id=session_id,
                        flight_id=flight_id,
                        owner=owner,
                        epoch=0,
                        claimed_at=db_now(),
                        renewed_at=db_now(),
                    )
                )
                current = s.scalar(
                    select(FlightRow).where(
                        FlightRow.session_pk == session_pk, FlightRow.ended_at.is_(None)
                    )
                )
                if current is not None:
                    raise SessionFlyingError(_flight(current))  # rolls the claim back
                row = FlightRow(
                    id=flight_id,
                    session_pk=session_pk,
                    session_id=session_id,
                    vehicle=vehicle,
                    created_at=now,
                    updated_at=now,
                    state=state,
                    request=request,
                    snapshot=None,
                    view=view,
                )
                s.add(row)
                s.flush()
                return _flight(row)
        except IntegrityError as exc:
            raise VehicleClaimedError(self.claim(vehicle)) from exc

    def get(self, flight_id: str) -> FlightRecord | None:
        """The flight with this id, or None."""
        return self._one(select(FlightRow).where(FlightRow.id == flight_id), _flight)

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
        return self._newest(FlightRow, FlightRow.session_id == session_id, _flight)

    def unended(self) -> list[FlightRecord]:
        """Every flight that has not ended, oldest first."""
        return self._all(
            select(FlightRow).where(FlightRow.ended_at.is_(None)).order_by(FlightRow.pk), _flight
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
        now = utcnow()
        with self._tx() as s:
            values: dict[str, Any] = {"state": state, "view": view, "updated_at": now}
            if snapshot is not None:
                values["snapshot"] = snapshot
            if ended:
                values["ended_at"] = now
            result = s.execute(
                update(FlightRow)
                .where(FlightRow.id == flight_id, FlightRow.ended_at.is_(None))
                .values(**values)
            )
            if ended:
                s.execute(delete(VehicleClaimRow).where(VehicleClaimRow.flight_id == flight_id))
            return bool(getattr(result, "rowcount", 0))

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
