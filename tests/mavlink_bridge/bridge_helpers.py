"""Helpers shared by the bridge tests: plan results, missions, a fake clock, byte wiring."""

from __future__ import annotations

from typing import Any

from mavlink_bridge import Origin, TransferSettings, build_mission
from mavlink_bridge.codec import Codec, Message
from mavlink_bridge.encoding import Mission, MissionItem

ORIGIN = Origin(47.397742, 8.545594, 488.0)

# Loopback timers scaled down so a lossy test costs seconds, not minutes:
# the logic is the same, only the numbers are smaller.
FAST = TransferSettings(
    timeout_s=0.3, item_timeout_s=0.1, retries=5, heartbeat_timeout_s=3.0, ready_timeout_s=5.0
)


def plan_result(
    points: list[list[float]] | None = None,
    slot_s: float = 2.0,
    altitude_m: float = 30.0,
    **extra: Any,
) -> dict[str, Any]:
    """A hand-written plan result (what the planner will produce)."""
    if points is None:
        points = [[0.0, 0.0], [50.0, 0.0], [50.0, 0.0], [50.0, 40.0], [0.0, 40.0]]
    return {
        "breaking_points_m": points,
        "slot_duration_s": slot_s,
        "altitude_m": altitude_m,
        "power_w": [1.0] * len(points),
        **extra,
    }


def zigzag_result(n_points: int, leg_m: float = 20.0, slot_s: float = 2.0) -> dict[str, Any]:
    """A plan with ``n_points`` distinct breaking points."""
    points = [[leg_m * i, (i % 2) * leg_m] for i in range(n_points)]
    return plan_result(points, slot_s)


def mission_of_size(n_items: int) -> Mission:
    """A mission with exactly ``n_items`` items (home, takeoff, waypoints, speeds)."""
    # home + takeoff + q0 + 2 per further point
    n_points = (n_items - 3) // 2 + 1
    mission = build_mission(zigzag_result(n_points), ORIGIN)
    if len(mission.items) == n_items - 1:
        mission = build_mission(zigzag_result(n_points), ORIGIN, finish="rtl")
    assert len(mission.items) == n_items
    return mission


class FakeClock:
    """A clock tests advance by hand."""

    def __init__(self, start: float = 1000.0) -> None:
        self.now = start

    def __call__(self) -> float:
        return self.now

    def advance(self, dt_s: float) -> float:
        self.now += dt_s
        return self.now


def wire(messages: list[Message], sender: Codec, receiver: Codec) -> list[Message]:
    """Send messages through real MAVLink 2 bytes, one byte at a time."""
    out: list[Message] = []
    for msg in messages:
        for byte in sender.pack(msg):
            out += receiver.feed(bytes([byte]))
    return out


_ITEM_FIELDS = ("seq", "frame", "command", "current", "autocontinue", "param1", "param2",
                "param3", "param4", "x", "y", "z", "mission_type")  # fmt: skip


def from_raw(raw: Any) -> MissionItem:
    """A MAVSDK MissionRaw item (or anything with the same attributes) as the bridge's item."""
    return MissionItem(*(getattr(raw, name) for name in _ITEM_FIELDS))
