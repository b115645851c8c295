"""Telemetry of a flight another replica drives, relayed from its stored view.

The replica that drives a flight publishes the flight's events (``flight``,
``target``, ``reached``) to its own telemetry clients as they happen, and
stores them in the flight's view (``view["events"]``, the controller's last
:data:`~mavlink_bridge.flight.controller.HISTORY` events, in order).  A replica that does
not drive the flight relays them to its clients from there.

Each followed vehicle has a :class:`Cursor`: which flight it follows and which
of that flight's stored events have been accounted for.  The cursor is taken
when a client subscribes (:meth:`TelemetryRelay.subscribe`): what was stored
then is history (``GET .../flight`` has it), and every event stored afterwards
is relayed once, in the order the controller emitted it -- also when the
flight starts after the subscription, ends, or is followed by another one
between two polls.  A subscriber that joins while others already follow the
vehicle first lets the relay hand the earlier subscribers what is pending
(under the relay's lock), so its own history also ends at its subscription.

The stored history is a sliding window, so a cursor does not count events: it
keeps the keys (canonical JSON) of the events seen in the last window, and
what follows the newest of them in the next window is new.  Events carry their
time to the millisecond, so two distinct events do not share a key.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Protocol, TypeVar

from service.db import ClaimRecord, FlightRecord, FlightStatus

log = logging.getLogger("skycast.flights")
RELAYED_TYPES = frozenset({"flight", "target", "reached"})
T = TypeVar("T")


class FlightSource(Protocol):
    """What the relay reads: a vehicle's claim and a stored flight (``FlightStore``)."""

    def claim(self, vehicle: str) -> ClaimRecord | None: ...

    def get(self, flight_id: str) -> FlightRecord | None: ...

    def status(self, flight_id: str) -> FlightStatus | None: ...


def event_key(event: dict[str, Any]) -> str:
    """An event's identity: its canonical JSON."""
    return json.dumps(event, sort_keys=True, separators=(",", ":"), default=str)


def new_events(seen: set[str], history: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The events of ``history`` after the newest one whose key is in ``seen``.

    All of ``history`` when none of it was seen (a flight followed from its
    start, or more events than one window between two looks).
    """
    for index in range(len(history) - 1, -1, -1):
        if event_key(history[index]) in seen:
            return history[index + 1 :]
    return list(history)


@dataclass
class Cursor:
    """Where the relay of one vehicle stands.

    ``flight_id`` is the flight followed (None: no flight controlled the
    vehicle when last looked at); ``seen`` the keys of its stored events
    accounted for; ``updated_at`` the stored view's time when last read.
    """

    flight_id: str | None
    seen: set[str] = field(default_factory=set)
    updated_at: datetime | None = None


class TelemetryRelay:
    """Cursors of the vehicles followed here, and the relay of their stored events.

    Parameters
    ----------
    store : FlightSource
        Where claims and flights are read (blocking calls).
    publish : callable
        ``publish(vehicle, message)``: hand a message to the vehicle's subscribers.
    """

    def __init__(self, store: FlightSource, publish: Callable[[str, dict[str, Any]], None]):
        self._store = store
        self._publish = publish
        self._lock = threading.Lock()
        self._cursors: dict[str, Cursor] = {}

    def subscribe(
        self,
        vehicle: str,
        add: Callable[[], T],
        local: tuple[str, list[dict[str, Any]]] | None = None,
    ) -> T:
        """Run ``add`` (which registers a new subscriber) with the vehicle's cursor current.

        Events stored before this call go to the earlier subscribers only; the
        new one gets what is stored after it.  ``local``: this instance drives
        the vehicle's flight, ``(flight id, the events it has published)``;
        nothing is read then.
        """
        with self._lock:
            if local is not None:
                self._set_local(vehicle, *local)
            else:
                self._poll(vehicle)
            return add()

    def poll(self, vehicle: str) -> None:
        """Relay what was stored since the last look (the supervisor calls it each poll)."""
        with self._lock:
            self._poll(vehicle)

    def local(self, vehicle: str, flight_id: str, events: list[dict[str, Any]]) -> None:
        """This instance drives ``flight_id`` and has published ``events`` itself.

        The cursor moves past them, so that none is relayed again once another
        instance drives the flight or it has ended.  (A cursor of a vehicle
        nobody follows is forgotten at the next :meth:`keep_only`.)
        """
        with self._lock:
            self._set_local(vehicle, flight_id, events)

    def _set_local(self, vehicle: str, flight_id: str, events: list[dict[str, Any]]) -> None:
        self._cursors[vehicle] = Cursor(flight_id, {event_key(e) for e in events})

    def keep_only(self, vehicles: Callable[[], list[str]]) -> None:
        """Forget the cursors of vehicles no longer followed (``vehicles()`` under the lock)."""
        with self._lock:
            followed = set(vehicles())
            for vehicle in [v for v in self._cursors if v not in followed]:
                del self._cursors[vehicle]

    def following(self, vehicle: str) -> bool:
        """Whether the vehicle has a cursor (a subscriber came and was not forgotten)."""
        with self._lock:
            return vehicle in self._cursors

    def _poll(self, vehicle: str) -> None:
        claim = self._store.claim(vehicle)
        current = claim.flight_id if claim is not None else None
        cursor = self._cursors.get(vehicle)
        if cursor is None:
            # A first subscriber: what is stored now is history.
            cursor = Cursor(current)
            if current is not None:
                record = self._store.get(current)
                if record is not None:
                    cursor.seen = {event_key(e) for e in _history(record)}
                    cursor.updated_at = record.updated_at
            self._cursors[vehicle] = cursor
            return
        if cursor.flight_id is not None and cursor.flight_id != current:
            # The flight followed has ended (or was replaced): its last events come first.
            record = self._store.get(cursor.flight_id)
            if record is not None:
                self._relay(vehicle, cursor, record)
            cursor.flight_id, cursor.seen, cursor.updated_at = current, set(), None
        if current is not None:
            # A flight that started after the cursor was taken is new from its first event.
            cursor.flight_id = current
            status = self._store.status(current)
            if status is None or status.updated_at == cursor.updated_at:
                return  # nothing stored since the last look: its view is not read
            record = self._store.get(current)
            if record is not None:
                self._relay(vehicle, cursor, record)

    def _relay(self, vehicle: str, cursor: Cursor, record: FlightRecord) -> None:
        history = _history(record)
        fresh = new_events(cursor.seen, history)
        if cursor.seen and len(fresh) == len(history) and history:
            log.warning(
                "flight %s: more events than its stored window between two polls; "
                "some were not relayed",
                record.id,
            )
        cursor.seen = {event_key(e) for e in history}
        cursor.updated_at = record.updated_at
        rows = {t.get("slot"): t for t in record.view.get("targets") or []}
        base = {"vehicle": vehicle, "session": record.session_id, "flight": record.id}
        for event in fresh:
            kind = event.get("type")
            if kind not in RELAYED_TYPES:
                continue  # status: the vehicle's STATUSTEXT comes from this replica's own link
            row = rows.get(event.get("slot"), {}) if kind in ("target", "reached") else {}
            self._publish(vehicle, {**row, **event, **base})


def _history(record: FlightRecord) -> list[dict[str, Any]]:
    events = record.view.get("events")
    return [e for e in events if isinstance(e, dict)] if isinstance(events, list) else []
