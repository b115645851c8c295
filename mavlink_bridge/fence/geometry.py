"""Is a straight segment inside a geofence?  (shapely; circles exactly.)

One check serves two sides: the mock autopilot's breach detection (built from
the fence items it stores, in its own east-north frame) and a live flight's
check of each target before it is sent (built from the plan's ``airspace`` in
the plan's frame, see :func:`airspace_target_check`).  Both use the fence as
uploaded -- the zones as given, without the planner's margin: a segment may
touch a zone's edge, it may not enter a zone's interior or leave an inclusion.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import shapely
from shapely.geometry.base import BaseGeometry

from mavlink_bridge.encoding import MissionItem, Origin
from mavlink_bridge.fence.items import (
    FENCE_POLYGON_COMMANDS,
    MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
    MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
    Fence,
    build_fence,
)

Point2 = tuple[float, float]


@dataclass(frozen=True)
class _Zone:
    label: str
    inclusion: bool
    polygon: BaseGeometry | None = None
    center_m: Point2 | None = None
    radius_m: float = 0.0


def _label(name: str, inclusion: bool) -> str:
    return "airspace.boundary_m" if inclusion and name == "boundary" else f"no-fly zone {name!r}"


class FenceGeometry:
    """The allowed region of a fence in a local east-north frame (metres).

    Parameters
    ----------
    zones : sequence
        Built by :meth:`from_fence` or :meth:`from_items`.
    """

    def __init__(self, zones: Sequence[_Zone]) -> None:
        self._zones = tuple(zones)
        for zone in self._zones:
            if zone.polygon is not None:
                shapely.prepare(zone.polygon)

    @property
    def empty(self) -> bool:
        """True when the fence has no zone (everything is allowed)."""
        return not self._zones

    @classmethod
    def from_fence(cls, fence: Fence) -> FenceGeometry:
        """The fence's zones in the plan's frame (the request's metres, as given)."""
        zones = [
            _Zone(_label(p.name, p.inclusion), p.inclusion, polygon=shapely.Polygon(p.vertices_m))
            for p in fence.polygons
        ]
        zones += [
            _Zone(
                _label(c.name, c.inclusion), c.inclusion, center_m=c.center_m, radius_m=c.radius_m
            )
            for c in fence.circles
        ]
        return cls(zones)

    @classmethod
    def from_items(
        cls, items: Sequence[MissionItem], to_enu_m: Callable[[MissionItem], Point2]
    ) -> FenceGeometry:
        """The zones of stored fence items, each position mapped by ``to_enu_m``."""
        zones: list[_Zone] = []
        index = 0
        while index < len(items):
            item = items[index]
            if item.command in FENCE_POLYGON_COMMANDS:
                count = max(int(item.param1), 1)
                inclusion = item.command == MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
                kind = "inclusion" if inclusion else "exclusion"
                polygon = shapely.Polygon([to_enu_m(i) for i in items[index : index + count]])
                zones.append(_Zone(f"{kind} polygon at seq {item.seq}", inclusion, polygon))
                index += count
                continue
            if item.command in (
                MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
                MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
            ):
                inclusion = item.command == MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
                kind = "inclusion" if inclusion else "exclusion"
                zones.append(
                    _Zone(
                        f"{kind} circle at seq {item.seq}",
                        inclusion,
                        center_m=to_enu_m(item),
                        radius_m=float(item.param1),
                    )
                )
            index += 1
        return cls(zones)

    def violation(self, start_m: Point2, end_m: Point2) -> str | None:
        """Why the segment ``start_m`` -> ``end_m`` breaks the fence (None: it does not)."""
        path = shapely.Point(end_m) if start_m == end_m else shapely.LineString([start_m, end_m])
        for zone in self._zones:
            if zone.polygon is not None:
                if zone.inclusion and not zone.polygon.covers(path):
                    return f"leaves {zone.label}"
                if (
                    not zone.inclusion
                    and zone.polygon.intersects(path)
                    and not zone.polygon.touches(path)
                ):
                    return f"enters {zone.label}"
                continue
            assert zone.center_m is not None
            if zone.inclusion:
                # The farthest point of a segment from a centre is one of its ends.
                far = max(math.dist(start_m, zone.center_m), math.dist(end_m, zone.center_m))
                if far > zone.radius_m:
                    return f"leaves {zone.label}"
            elif path.distance(shapely.Point(zone.center_m)) < zone.radius_m:
                return f"enters {zone.label}"
        return None

    def outside(self, start_m: Point2, end_m: Point2) -> bool:
        """True when the segment leaves the allowed region."""
        return self.violation(start_m, end_m) is not None


def airspace_target_check(
    airspace: Mapping[str, Any] | None,
) -> Callable[[Point2, Point2], str | None] | None:
    """A live flight's target check for a plan's ``airspace`` (None without one).

    The returned function takes the previous and next target in the plan's
    east-north metres and returns a reason (``"segment (x, y) -> (x, y) enters
    no-fly zone 'school'"``) when the straight segment between them breaks
    the fence as uploaded, else None.  It raises
    :class:`~mavlink_bridge.errors.BridgeInputError` at once for a malformed
    airspace.
    """
    if airspace is None:
        return None
    # Any origin: only the metres are used; build_fence validates the airspace.
    fence = build_fence(airspace, Origin(0.0, 0.0, 0.0))
    if not fence.items:
        return None
    geometry = FenceGeometry.from_fence(fence)

    def check(prev_m: Point2, next_m: Point2) -> str | None:
        reason = geometry.violation(prev_m, next_m)
        if reason is None:
            return None
        return (
            f"segment ({prev_m[0]:.1f}, {prev_m[1]:.1f}) -> ({next_m[0]:.1f}, {next_m[1]:.1f}) "
            f"{reason}"
        )

    return check
