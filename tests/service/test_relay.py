"""The telemetry relay's cursor, against a fake flight store (no database, no sockets).

A replica that does not drive a flight relays the flight's stored events to its
telemetry clients: what was stored when a client subscribed is history, every
later event is relayed once and in order.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

from service.api.relay import TelemetryRelay, event_key, new_events
from service.db import ClaimRecord, FlightRecord, FlightStatus

T0 = datetime(2026, 12, 15, tzinfo=UTC)
WINDOW = 50  # the controller's stored history (mavlink_bridge.flight.controller.HISTORY)


class FakeStore:
    """Flights and claims as the driving replica stores them; a clock of its own."""

    def __init__(self) -> None:
        self.flights: dict[str, dict[str, Any]] = {}
        self.claims: dict[str, str] = {}  # vehicle -> flight id
        self.ticks = 0
        self.reads = 0

    def _tick(self) -> datetime:
        self.ticks += 1
        return T0 + timedelta(milliseconds=self.ticks)

    def start(self, flight_id: str, vehicle: str = "uav1") -> None:
        self.flights[flight_id] = {"events": [], "targets": [], "updated": self._tick()}
        self.claims[vehicle] = flight_id

    def emit(self, flight_id: str, kind: str, slot: int | None = None, **fields: Any) -> None:
        flight = self.flights[flight_id]
        moment = self._tick()
        event = {"type": kind, "time": moment.isoformat(), **fields}
        if slot is not None:
            event["slot"] = slot
        if kind == "target":
            flight["targets"].append({"slot": slot, "sent_at": event["time"], "miss_m": None})
        flight["events"] = [*flight["events"], event][-WINDOW:]
        flight["updated"] = moment

    def end(self, flight_id: str, vehicle: str = "uav1") -> None:
        self.emit(flight_id, "flight", state="done")
        self.claims.pop(vehicle, None)

    def claim(self, vehicle: str) -> ClaimRecord | None:
        self.reads += 1
        flight_id = self.claims.get(vehicle)
        if flight_id is None:
            return None
        return ClaimRecord(vehicle, "s1", flight_id, "driver", 0, T0, T0)

    def status(self, flight_id: str) -> FlightStatus | None:
        flight = self.flights.get(flight_id)
        return None if flight is None else FlightStatus("flying", flight["updated"], None, None)

    def get(self, flight_id: str) -> FlightRecord | None:
        self.reads += 1
        flight = self.flights.get(flight_id)
        if flight is None:
            return None
        view = {"events": list(flight["events"]), "targets": list(flight["targets"])}
        return FlightRecord(
            1, flight_id, 1, "s1", "uav1", "flying", {}, None, view, T0, flight["updated"], None
        )


class Clients:
    """Subscribers of one vehicle: each receives what is published while it is subscribed."""

    def __init__(self) -> None:
        self.inboxes: list[list[dict[str, Any]]] = []

    def add(self) -> list[dict[str, Any]]:
        inbox: list[dict[str, Any]] = []
        self.inboxes.append(inbox)
        return inbox

    def publish(self, vehicle: str, message: dict[str, Any]) -> None:
        assert vehicle == "uav1"
        for inbox in self.inboxes:
            inbox.append(message)


def _setup() -> tuple[FakeStore, Clients, TelemetryRelay]:
    store, clients = FakeStore(), Clients()
    return store, clients, TelemetryRelay(store, clients.publish)


def _slots(inbox: list[dict[str, Any]], kind: str = "target") -> list[int]:
    return [m["slot"] for m in inbox if m["type"] == kind]


def test_events_stored_between_subscription_and_first_poll_are_relayed() -> None:
    # The bug: the cursor was taken at the first poll, so these were lost as "history".
    store, clients, relay = _setup()
    store.start("f1")
    store.emit("f1", "target", slot=0)
    store.emit("f1", "reached", slot=0)
    inbox = relay.subscribe("uav1", clients.add)
    store.emit("f1", "target", slot=1)
    store.emit("f1", "flight", state="flying", slot=1)
    relay.poll("uav1")
    assert [(m["type"], m.get("slot")) for m in inbox] == [("target", 1), ("flight", 1)]
    assert inbox[0]["flight"] == "f1" and inbox[0]["session"] == "s1"
    assert inbox[0]["sent_at"] == store.flights["f1"]["targets"][1]["sent_at"]  # the row's fields


def test_what_was_stored_before_the_subscription_is_history() -> None:
    store, clients, relay = _setup()
    store.start("f1")
    for slot in range(4):
        store.emit("f1", "target", slot=slot)
    inbox = relay.subscribe("uav1", clients.add)
    relay.poll("uav1")
    relay.poll("uav1")
    assert inbox == []


def test_each_event_is_relayed_once_in_order_across_polls() -> None:
    store, clients, relay = _setup()
    store.start("f1")
    inbox = relay.subscribe("uav1", clients.add)
    for slot in range(1, 8):
        store.emit("f1", "target", slot=slot)
        if slot % 2:
            relay.poll("uav1")
        store.emit("f1", "reached", slot=slot)
    relay.poll("uav1")
    relay.poll("uav1")
    assert _slots(inbox) == list(range(1, 8))
    assert _slots(inbox, "reached") == list(range(1, 8))
    kinds = [(m["type"], m["slot"]) for m in inbox]
    assert kinds == [(k, n) for n in range(1, 8) for k in ("target", "reached")]


def test_the_stored_window_sliding_does_not_repeat_or_lose_events() -> None:
    store, clients, relay = _setup()
    store.start("f1")
    for slot in range(WINDOW):  # a full window before the subscription
        store.emit("f1", "target", slot=slot)
    inbox = relay.subscribe("uav1", clients.add)
    for slot in range(WINDOW, 3 * WINDOW):
        store.emit("f1", "target", slot=slot)
        if slot % 7 == 0:
            relay.poll("uav1")
    relay.poll("uav1")
    assert _slots(inbox) == list(range(WINDOW, 3 * WINDOW))


def test_a_flight_that_starts_after_the_subscription_is_relayed_from_its_first_event() -> None:
    store, clients, relay = _setup()
    inbox = relay.subscribe("uav1", clients.add)  # no flight controls the vehicle yet
    relay.poll("uav1")
    store.start("f1")
    store.emit("f1", "flight", state="preparing", slot=0)
    store.emit("f1", "target", slot=0)
    relay.poll("uav1")
    store.emit("f1", "target", slot=1)
    relay.poll("uav1")
    assert [(m["type"], m.get("slot")) for m in inbox] == [
        ("flight", 0),
        ("target", 0),
        ("target", 1),
    ]


def test_a_flight_ending_and_the_next_starting_between_two_polls() -> None:
    store, clients, relay = _setup()
    store.start("f1")
    store.emit("f1", "target", slot=1)
    inbox = relay.subscribe("uav1", clients.add)
    store.emit("f1", "target", slot=2)
    store.end("f1")
    store.start("f2")
    store.emit("f2", "target", slot=0)
    relay.poll("uav1")
    assert [(m["flight"], m["type"], m.get("slot")) for m in inbox] == [
        ("f1", "target", 2),
        ("f1", "flight", None),
        ("f2", "target", 0),
    ]
    assert inbox[1]["state"] == "done"


def test_a_later_subscriber_gets_only_what_follows_its_own_subscription() -> None:
    store, clients, relay = _setup()
    store.start("f1")
    first = relay.subscribe("uav1", clients.add)
    store.emit("f1", "target", slot=1)
    second = relay.subscribe("uav1", clients.add)  # slot 1 is history to this one
    store.emit("f1", "target", slot=2)
    relay.poll("uav1")
    assert _slots(first) == [1, 2]
    assert _slots(second) == [2]


def test_status_events_are_not_relayed() -> None:
    # The vehicle's STATUSTEXT reaches this replica over its own link.
    store, clients, relay = _setup()
    store.start("f1")
    inbox = relay.subscribe("uav1", clients.add)
    store.emit("f1", "status", text="Arm: Need Position Estimate")
    store.emit("f1", "target", slot=1)
    relay.poll("uav1")
    assert [m["type"] for m in inbox] == ["target"]


def test_events_this_instance_published_itself_are_not_relayed_again() -> None:
    store, clients, relay = _setup()
    store.start("f1")
    store.emit("f1", "target", slot=1)
    events = list(store.flights["f1"]["events"])
    inbox = relay.subscribe("uav1", clients.add, local=("f1", events))
    store.emit("f1", "target", slot=2)  # published locally too ...
    relay.local("uav1", "f1", list(store.flights["f1"]["events"]))  # ... then it stops driving
    store.emit("f1", "target", slot=3)  # the next driver's
    relay.poll("uav1")
    assert _slots(inbox) == [3]


def test_an_unchanged_flight_is_not_read_again() -> None:
    store, clients, relay = _setup()
    store.start("f1")
    inbox = relay.subscribe("uav1", clients.add)
    store.emit("f1", "target", slot=1)
    relay.poll("uav1")
    reads = store.reads
    relay.poll("uav1")
    relay.poll("uav1")
    assert store.reads == reads + 2  # the claim each time; the flight's view not at all
    assert _slots(inbox) == [1]


def test_cursors_of_vehicles_nobody_follows_are_forgotten() -> None:
    _, clients, relay = _setup()
    relay.subscribe("uav1", clients.add)
    relay.keep_only(lambda: ["uav1"])
    assert relay.following("uav1")
    relay.keep_only(list)
    assert not relay.following("uav1")


def test_new_events_follow_the_newest_seen_one() -> None:
    a, b, c = ({"type": "target", "slot": n, "time": str(n)} for n in range(3))
    assert new_events({event_key(a)}, [a, b, c]) == [b, c]
    assert new_events({event_key(a), event_key(b)}, [b, c]) == [c]
    assert new_events(set(), [a, b]) == [a, b]
    assert new_events({event_key(c)}, [a, b, c]) == []
