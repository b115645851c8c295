"""Planned transits of a live flight: the hop to q[0] and the way home, as a chain of targets.

Without an airspace the hop from where the vehicle is after take-off to
q[0] is one straight target, and ``finish: rtl`` is the autopilot's RTL
(ArduPilot flies it straight home).  With one, either may cross a no-fly
zone.  The flight is then given a :data:`TransitPlanner` (the service plans
with the planner's airspace geometry: this package never imports the
planner): ``(from_m, to_m) -> waypoints`` after ``from_m`` and ending at
``to_m`` along the shortest allowed path, or None when there is none.
:class:`Transit` is one planned transit being flown, a waypoint at a time:
each leg is checked (the flight's ``target_check``) before it is sent,
flown at ``max_speed_mps``, and the next leg is sent once the vehicle is
within the acceptance radius of the current waypoint.

The controller (:mod:`mavlink_bridge.flight.controller`) keeps one
:class:`Transit` at a time: ``"hop"`` while preparing (phase ``q0``),
``"home"`` while finishing (``finish: rtl`` with a planner: the path home,
then LAND).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = ["TRANSIT_KINDS", "Transit", "TransitPlanner", "path_length_m"]

Point2 = tuple[float, float]
# (from [east, north] m, to [east, north] m) -> waypoints after `from`, ending at `to`,
# or None when no allowed path exists.
TransitPlanner = Callable[[Point2, Point2], "Sequence[Point2] | None"]
TRANSIT_KINDS = ("hop", "home")


def path_length_m(start_m: Point2, waypoints_m: Sequence[Point2]) -> float:
    """Length of the polyline ``start_m``, ``waypoints_m``... (metres)."""
    total, here = 0.0, start_m
    for point in waypoints_m:
        total += math.dist(here, point)
        here = point
    return total


@dataclass
class Transit:
    """One planned transit: ``start_m`` then ``waypoints_m`` (the last is the destination).

    ``index`` is the waypoint being flown (sent or about to be).
    """

    kind: str
    start_m: Point2
    waypoints_m: list[Point2]
    index: int = 0
    sent: list[bool] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.kind not in TRANSIT_KINDS:
            raise ValueError(f"transit kind must be one of {TRANSIT_KINDS}, got {self.kind!r}")
        if not self.waypoints_m:
            raise ValueError("a transit needs at least its destination")
        if not self.sent:
            self.sent = [False] * len(self.waypoints_m)

    @classmethod
    def plan(
        cls, kind: str, planner: TransitPlanner, start_m: Point2, end_m: Point2
    ) -> Transit | None:
        """The planner's transit from ``start_m`` to ``end_m`` (None: no allowed path)."""
        points = planner(start_m, end_m)
        if points is None:
            return None
        waypoints = [(float(p[0]), float(p[1])) for p in points]
        if not waypoints or math.dist(waypoints[-1], end_m) > 1e-6:
            waypoints.append((float(end_m[0]), float(end_m[1])))
        waypoints[-1] = (float(end_m[0]), float(end_m[1]))
        return cls(kind, (float(start_m[0]), float(start_m[1])), waypoints)

    @property
    def current_m(self) -> Point2:
        """The waypoint being flown."""
        return self.waypoints_m[self.index]

    @property
    def previous_m(self) -> Point2:
        """Where the current leg starts (the start, or the waypoint before)."""
        return self.start_m if self.index == 0 else self.waypoints_m[self.index - 1]

    @property
    def last(self) -> bool:
        """The current waypoint is the destination."""
        return self.index == len(self.waypoints_m) - 1

    @property
    def label(self) -> str:
        """``"hop leg 2/3"``: names the leg in events and refusals."""
        return f"{self.kind} leg {self.index + 1}/{len(self.waypoints_m)}"

    def advance(self) -> None:
        """The current waypoint is reached: the next one is flown."""
        if not self.last:
            self.index += 1

    def view(self) -> dict[str, Any]:
        """JSON-able: the path, its length, the leg being flown."""
        return {
            "kind": self.kind,
            "path_m": [[round(self.start_m[0], 3), round(self.start_m[1], 3)]]
            + [[round(e, 3), round(n, 3)] for e, n in self.waypoints_m],
            "length_m": round(path_length_m(self.start_m, self.waypoints_m), 3),
            "leg": self.index + 1,
            "legs": len(self.waypoints_m),
        }

    def snapshot(self) -> dict[str, Any]:
        """Everything to resume it."""
        return {
            "kind": self.kind,
            "start_m": list(self.start_m),
            "waypoints_m": [list(p) for p in self.waypoints_m],
            "index": self.index,
            "sent": list(self.sent),
        }

    @classmethod
    def from_snapshot(cls, row: dict[str, Any]) -> Transit:
        """Rebuild from :meth:`snapshot`."""
        return cls(
            row["kind"],
            (float(row["start_m"][0]), float(row["start_m"][1])),
            [(float(p[0]), float(p[1])) for p in row["waypoints_m"]],
            int(row["index"]),
            [bool(b) for b in row["sent"]],
        )
