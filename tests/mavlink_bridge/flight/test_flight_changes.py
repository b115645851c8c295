"""FlightController.changes (issue 24 section 2): what a store writes on every event.

A long scripted flight (decisions on time, ahead, late and skipped; positions on the way
and at the targets) is mirrored from its changes alone, the way the flight store keeps
it: after every step the mirror equals the whole view and snapshot, and each step's
changes name only the few slots it touched, as many at slot 300 as at slot 3.
"""

from __future__ import annotations

from typing import Any

from mavlink_bridge.flight import FlightController
from mavlink_bridge.flight.base import FlightChanges
from tests.mavlink_bridge.bridge_helpers import ORIGIN
from tests.mavlink_bridge.flight.flight_helpers import ScriptedVehicle, feed, fly_to_ready, run
from tests.mavlink_bridge.flight.flight_helpers import settings as flight_settings

T0 = 1_800_000_000.0
TAU_S = 10.0
SLOTS = 300


class Mirror:
    """A view and snapshot rebuilt from :class:`FlightChanges` only (a store's rows)."""

    def __init__(self) -> None:
        self.view: dict[str, Any] = {}
        self.snapshot: dict[str, Any] = {}
        self.targets: dict[int, dict[str, Any]] = {}
        self.records: dict[int, dict[str, Any]] = {}
        self.decisions: dict[int, list[float]] = {}

    def apply(self, changes: FlightChanges) -> None:
        assert changes.view["targets"] is None
        assert changes.snapshot["targets"] is None and changes.snapshot["decisions"] is None
        self.view, self.snapshot = changes.view, changes.snapshot
        self.targets.update(changes.targets)
        self.records.update(changes.records)
        self.decisions.update(changes.decisions)

    def whole(self) -> tuple[dict[str, Any], dict[str, Any]]:
        view = {**self.view, "targets": [self.targets[n] for n in sorted(self.targets)]}
        snapshot = {
            **self.snapshot,
            "targets": [self.records[n] for n in sorted(self.records)],
            "decisions": {str(n): self.decisions[n] for n in sorted(self.decisions)},
        }
        return view, snapshot


def point(slot: int) -> tuple[float, float]:
    return (float(slot % 7) * 3.0, float(slot % 5) * 2.0)


def test_a_flight_mirrored_from_its_changes_equals_its_whole_view_after_every_step() -> None:
    c = FlightController(
        flight_settings(slots=SLOTS, slot_duration_s=TAU_S, stall_slots=1000), ORIGIN,
        (0.0, 0.0), T0,
    )  # fmt: skip
    v = ScriptedVehicle()
    fly_to_ready(c, v, T0)
    mirror = Mirror()
    sizes: dict[int, int] = {}

    def check(slot: int) -> None:
        changes = c.changes()
        sizes[slot] = max(sizes.get(slot, 0), len(changes.targets) + len(changes.decisions))
        mirror.apply(changes)
        view, snapshot = mirror.whole()
        whole_snapshot = c.snapshot()
        whole_snapshot["targets"] = sorted(whole_snapshot["targets"], key=lambda r: r["slot"])
        assert view == c.view(), slot
        assert snapshot == whole_snapshot, slot

    check(0)
    decided = 0
    for slot in range(1, SLOTS + 1):
        now = T0 + (slot - 1) * TAU_S
        if slot % 17 == 0:
            continue  # no decision in time: the flight waits, the next one is flown late
        while decided < min(slot + (2 if slot % 11 == 0 else 0), SLOTS):
            decided += 1  # some decisions come a few slots ahead
            run(c, v, c.decide(decided, point(decided), now), now)
        check(slot)
        east, north = point(slot)
        v.at(east + 6.0, north, 30.0)  # on the way: the miss distance only
        feed(c, v, v.position(), now + 0.4 * TAU_S)
        check(slot)
        v.at(east + 0.5, north, 30.0)  # inside the acceptance radius: reached
        feed(c, v, v.heartbeat(), now + 0.8 * TAU_S)
        feed(c, v, v.position(), now + 0.8 * TAU_S)
        check(slot)
    assert c.state == "done"
    assert len(c.view()["targets"]) == SLOTS
    # What a step changes does not grow with the flight.
    early = max(sizes.get(n, 0) for n in range(1, 40))
    late = max(sizes.get(n, 0) for n in range(SLOTS - 40, SLOTS + 1))
    assert late <= early <= 8, (early, late)


def test_a_restored_controller_reports_every_slot_once_then_only_its_changes() -> None:
    c = FlightController(flight_settings(slots=20, slot_duration_s=TAU_S), ORIGIN, (0.0, 0.0), T0)
    v = ScriptedVehicle()
    fly_to_ready(c, v, T0)
    for slot in range(1, 11):
        run(c, v, c.decide(slot, point(slot), T0 + slot), T0 + slot)
    restored = FlightController.restore(c.snapshot(), T0 + 20.0)
    first = restored.changes()
    assert sorted(first.targets) == list(range(1, 11))  # never asked: everything
    assert sorted(first.decisions) == list(range(1, 11))
    run(restored, v, restored.decide(11, point(11), T0 + 21.0), T0 + 21.0)
    # Slot 11 flown; slot 10, left, gets its miss distance.
    assert sorted(restored.changes().targets) == [10, 11]
    assert restored.changes().targets == {}
