"""The mock autopilot's geofence check and its ``FENCE_STATUS``.

:class:`FenceMonitor` turns the stored fence items (``mission_type`` 1) into
shapely geometry in the vehicle's east-north frame at home (pymap3d, as the
vehicle simulation does) and checks every piece of the flown path against
it: the straight chord between two consecutive position samples of the
vehicle clock (the autopilot samples every ``SIM_STEP_S`` = 10 ms of vehicle
time) must stay inside every inclusion polygon / circle and out of the
interior of every exclusion polygon / circle.  Touching a zone's edge is not a
breach.  Circles are checked exactly (distance to the centre), never as
polygons.  The check only runs while the vehicle is armed, as ArduPilot's
does.

Breaches are counted on each transition from inside to outside, with the
vehicle time of the latest one, and reported as ArduPilot does in
``FENCE_STATUS`` (``breach_type`` ``FENCE_BREACH_BOUNDARY``); the mock takes
no action on a breach (``breach_mitigation`` = ``FENCE_MITIGATE_NONE``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import pymap3d
import shapely
from shapely.geometry.base import BaseGeometry

from mavlink_bridge.codec import Message, mavlink
from mavlink_bridge.encoding import MissionItem, Origin
from mavlink_bridge.fence import (
    FENCE_POLYGON_COMMANDS,
    MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
    MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
)

FENCE_BREACH_NONE = 0
FENCE_BREACH_BOUNDARY = 3
FENCE_MITIGATE_NONE = 1


@dataclass(frozen=True)
class Breach:
    """One breach: when (vehicle clock) and where (east, north at home) it began."""

    time_s: float
    east_m: float
    north_m: float


class FenceMonitor:
    """Checks the vehicle's path against its stored fence.

    Parameters
    ----------
    home : Origin
        Origin of the vehicle's east-north frame.
    """

    def __init__(self, home: Origin) -> None:
        self.home = home
        self._inclusions: list[BaseGeometry] = []
        self._exclusions: list[BaseGeometry] = []
        self._inclusion_circles: list[tuple[float, float, float]] = []
        self._exclusion_circles: list[tuple[float, float, float]] = []
        self.breached = False
        self.breach_count = 0
        self.breach_time_s = 0.0
        self.breaches: list[Breach] = []
        self.changed = False

    @property
    def active(self) -> bool:
        """True when a fence is stored."""
        return bool(
            self._inclusions
            or self._exclusions
            or self._inclusion_circles
            or self._exclusion_circles
        )

    def _enu(self, item: MissionItem) -> tuple[float, float]:
        east, north, _ = pymap3d.geodetic2enu(
            item.x / 1e7, item.y / 1e7, 0.0, self.home.lat_deg, self.home.lon_deg, 0.0
        )
        return float(east), float(north)

    def load(self, items: Sequence[MissionItem]) -> None:
        """Replace the fence with ``items`` (as the fence server committed them)."""
        self._inclusions, self._exclusions = [], []
        self._inclusion_circles, self._exclusion_circles = [], []
        index = 0
        while index < len(items):
            item = items[index]
            if item.command in FENCE_POLYGON_COMMANDS:
                count = int(item.param1)
                polygon = shapely.Polygon([self._enu(i) for i in items[index : index + count]])
                shapely.prepare(polygon)
                if item.command == MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION:
                    self._inclusions.append(polygon)
                else:
                    self._exclusions.append(polygon)
                index += max(count, 1)
                continue
            if item.command == MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION:
                self._exclusion_circles.append((*self._enu(item), float(item.param1)))
            elif item.command == MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION:
                self._inclusion_circles.append((*self._enu(item), float(item.param1)))
            index += 1
        self.changed = True

    def outside(self, start_m: tuple[float, float], end_m: tuple[float, float]) -> bool:
        """True when the chord ``start_m`` -> ``end_m`` leaves the allowed region."""
        path = shapely.Point(end_m) if start_m == end_m else shapely.LineString([start_m, end_m])
        if any(not polygon.covers(path) for polygon in self._inclusions):
            return True
        if any(
            polygon.intersects(path) and not polygon.touches(path) for polygon in self._exclusions
        ):
            return True
        for east, north, radius in self._inclusion_circles:
            # The farthest point of a segment from a centre is one of its ends.
            if max(math.dist(start_m, (east, north)), math.dist(end_m, (east, north))) > radius:
                return True
        return any(
            path.distance(shapely.Point(east, north)) < radius
            for east, north, radius in self._exclusion_circles
        )

    def update(
        self,
        start_m: tuple[float, float],
        end_m: tuple[float, float],
        time_s: float,
        armed: bool,
    ) -> None:
        """Check one chord of the flown path, ending at vehicle time ``time_s``."""
        if not self.active:
            return
        breached = armed and self.outside(start_m, end_m)
        if breached and not self.breached:
            self.breach_count += 1
            self.breach_time_s = time_s
            self.breaches.append(Breach(time_s, end_m[0], end_m[1]))
        if breached != self.breached:
            self.breached = breached
            self.changed = True

    def status_msg(self) -> Message:
        """``FENCE_STATUS`` as ArduPilot sends it."""
        self.changed = False
        return mavlink.MAVLink_fence_status_message(
            int(self.breached),
            min(self.breach_count, 0xFFFF),
            FENCE_BREACH_BOUNDARY if self.breach_count else FENCE_BREACH_NONE,
            int(self.breach_time_s * 1000) & 0xFFFFFFFF,
            FENCE_MITIGATE_NONE,
        )
