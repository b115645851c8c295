"""Airspace -> the autopilot's geofence (``mission_type`` = MAV_MISSION_TYPE_FENCE).

The plan request's ``airspace`` (echoed in the plan result) lives in the same
local east-north frame as the breaking points; :func:`build_fence` converts it
with pymap3d's ``enu2geodetic`` about the same :class:`Origin` as the mission
and lays it out as the MAVLink mission protocol carries a fence:

==========================================  ===================================
airspace                                    fence items (``MISSION_ITEM_INT``)
==========================================  ===================================
``boundary_m`` (one polygon, V vertices)    V x ``MAV_CMD_NAV_FENCE_POLYGON_
                                            VERTEX_INCLUSION`` (5001),
                                            param1 = V on every vertex
``no_fly[i].polygon_m`` (V vertices)        V x ``..._VERTEX_EXCLUSION`` (5002),
                                            param1 = V on every vertex
``no_fly[i].center_m`` + ``radius_m``       1 x ``MAV_CMD_NAV_FENCE_CIRCLE_
                                            EXCLUSION`` (5004), param1 = radius
==========================================  ===================================

Every item is in ``MAV_FRAME_GLOBAL`` (0) with x/y = latitude/longitude *
1e7, z = 0, ``current`` = ``autocontinue`` = 0 and ``mission_type`` = 1 --
exactly what ArduPilot reports back, so a read-back compares field for field.
Items follow the request's order: the boundary first, then ``no_fly`` in order.

The fence is the zones **as given**: nothing is approximated (a circle stays a
circle; no polygon is simplified) and ``margin_m`` is *not* applied.  The
margin is the planner's: the path keeps ``margin_m`` from every zone, so the
vehicle's fence -- the zones themselves -- is only breached if the vehicle
strays at least that far from its plan.  A polygon whose last vertex repeats
the first is the same polygon closed explicitly; the repeat is dropped
(autopilots close polygons themselves).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import pymap3d
import shapely

from mavlink_bridge.encoding import MAV_FRAME_GLOBAL, MissionItem, Origin
from mavlink_bridge.errors import BridgeInputError

MAV_MISSION_TYPE_FENCE = 1
MAV_MISSION_TYPE_RALLY = 2
MAV_CMD_NAV_FENCE_RETURN_POINT = 5000
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION = 5001
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION = 5002
MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION = 5003
MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION = 5004
MAV_CMD_NAV_RALLY_POINT = 5100
FENCE_POLYGON_COMMANDS = frozenset(
    {MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION}
)
FENCE_CIRCLE_COMMANDS = frozenset(
    {MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION}
)
FENCE_COMMANDS = FENCE_POLYGON_COMMANDS | FENCE_CIRCLE_COMMANDS | {MAV_CMD_NAV_FENCE_RETURN_POINT}
# Vehicle limits quoted in errors: ArduPilot keeps a polygon's vertex count in
# a uint8 (and far fewer items fit in a small board's fence storage); PX4's
# dataman stores 64 fence items.
ARDUPILOT_MAX_POLYGON_VERTICES = 255
PX4_MAX_FENCE_ITEMS = 64


@dataclass(frozen=True)
class FencePolygon:
    """One fence polygon.

    Attributes
    ----------
    name : str
        ``"boundary"`` or the no-fly zone's name.
    inclusion : bool
        True for the boundary (stay inside), False for a no-fly zone.
    vertices_m : tuple of (east, north)
        As in the request (a closing repeat of the first vertex dropped).
    vertices_deg : tuple of (lat, lon)
        The vertices as uploaded (rounded to 1e-7 degree).
    """

    name: str
    inclusion: bool
    vertices_m: tuple[tuple[float, float], ...]
    vertices_deg: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class FenceCircle:
    """One fence circle (a no-fly circle: ``inclusion`` False).

    Attributes
    ----------
    name : str
    inclusion : bool
    center_m : (east, north)
    center_deg : (lat, lon)
        As uploaded (rounded to 1e-7 degree).
    radius_m : float
    """

    name: str
    inclusion: bool
    center_m: tuple[float, float]
    center_deg: tuple[float, float]
    radius_m: float


@dataclass(frozen=True)
class Fence:
    """A geofence ready to upload (``items``) or export (``polygons``, ``circles``).

    Attributes
    ----------
    origin : Origin
    polygons : tuple of FencePolygon
        The boundary (if any) first, then the no-fly polygons in request order.
    circles : tuple of FenceCircle
    margin_m : float
        The request's margin, recorded only: the fence is the zones as given.
    items : tuple of MissionItem
        The ``MISSION_ITEM_INT`` items, seq == index, ``mission_type`` 1.
    """

    origin: Origin
    polygons: tuple[FencePolygon, ...]
    circles: tuple[FenceCircle, ...]
    margin_m: float
    items: tuple[MissionItem, ...]

    def summary(self) -> str:
        """One line: what the fence holds, e.g. ``"inclusion polygon of 4 vertices, ..."``."""
        return describe_fence_items(self.items)


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise BridgeInputError(name, f"must be a number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise BridgeInputError(name, f"must be finite, got {value!r}")
    return float(value)


def _point(value: Any, name: str) -> tuple[float, float]:
    if not isinstance(value, Sequence) or isinstance(value, (str, bytes)) or len(value) != 2:
        raise BridgeInputError(name, "must be an [east, north] pair in metres")
    return _number(value[0], name + "[0]"), _number(value[1], name + "[1]")


def _polygon(value: Any, name: str) -> tuple[tuple[float, float], ...]:
    if not isinstance(value, Sequence) or isinstance(value, (str, bytes)):
        raise BridgeInputError(name, "must be a list of [east, north] vertices")
    vertices = [_point(v, f"{name}[{i}]") for i, v in enumerate(value)]
    if len(vertices) > 1 and vertices[-1] == vertices[0]:
        vertices.pop()
    if len(set(vertices)) < 3:
        raise BridgeInputError(
            name, f"needs at least 3 distinct vertices, got {len(set(vertices))}"
        )
    ring = shapely.LinearRing(vertices)
    if not ring.is_simple or shapely.Polygon(ring).area <= 0.0:
        raise BridgeInputError(name, "must be a simple polygon (edges may not cross)")
    return tuple(vertices)


def _lat_lon_e7(origin: Origin, point_m: tuple[float, float]) -> tuple[int, int]:
    lat, lon, _ = pymap3d.enu2geodetic(
        point_m[0], point_m[1], 0.0, origin.lat_deg, origin.lon_deg, 0.0
    )
    return round(float(lat) * 1e7), round(float(lon) * 1e7)


def _item(seq: int, command: int, param1: float, lat_lon_e7: tuple[int, int]) -> MissionItem:
    return MissionItem(
        seq,
        MAV_FRAME_GLOBAL,
        command,
        0,
        0,
        param1,
        0.0,
        0.0,
        0.0,
        lat_lon_e7[0],
        lat_lon_e7[1],
        0.0,
        MAV_MISSION_TYPE_FENCE,
    )


def build_fence(airspace: Mapping[str, Any], origin: Origin) -> Fence:
    """Turn an ``airspace`` object into a geofence anchored at ``origin``.

    Parameters
    ----------
    airspace : Mapping
        ``{"boundary_m": [[x, y], ...], "no_fly": [{"name", "polygon_m"} |
        {"name", "center_m", "radius_m"}, ...], "margin_m": m}``, metres in the
        plan's east-north frame; every key optional.
    origin : Origin
        Geodetic position of the frame's (0, 0) -- the mission's origin.

    Returns
    -------
    Fence

    Raises
    ------
    BridgeInputError
        Naming the malformed field, e.g. ``airspace.no_fly[1].radius_m``.
    """
    if not isinstance(airspace, Mapping):
        raise BridgeInputError("airspace", "must be a JSON object")
    if not isinstance(origin, Origin):
        raise BridgeInputError("origin", "must be an Origin(lat_deg, lon_deg, alt_m)")
    margin_m = _number(airspace.get("margin_m", 0.0), "airspace.margin_m")
    if margin_m < 0:
        raise BridgeInputError("airspace.margin_m", f"must be >= 0, got {margin_m!r}")
    polygons: list[FencePolygon] = []
    circles: list[FenceCircle] = []
    items: list[MissionItem] = []

    def add_polygon(name: str, inclusion: bool, vertices: tuple[tuple[float, float], ...]) -> None:
        command = (
            MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
            if inclusion
            else MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
        )
        deg: list[tuple[float, float]] = []
        for vertex in vertices:
            e7 = _lat_lon_e7(origin, vertex)
            items.append(_item(len(items), command, float(len(vertices)), e7))
            deg.append((e7[0] / 1e7, e7[1] / 1e7))
        polygons.append(FencePolygon(name, inclusion, vertices, tuple(deg)))

    boundary = airspace.get("boundary_m")
    if boundary is not None:
        add_polygon("boundary", True, _polygon(boundary, "airspace.boundary_m"))
    no_fly = airspace.get("no_fly", [])
    if not isinstance(no_fly, Sequence) or isinstance(no_fly, (str, bytes)):
        raise BridgeInputError("airspace.no_fly", "must be a list of zones")
    for index, zone in enumerate(no_fly):
        where = f"airspace.no_fly[{index}]"
        if not isinstance(zone, Mapping):
            raise BridgeInputError(where, "must be a JSON object")
        name = zone.get("name", f"no_fly[{index}]")
        if not isinstance(name, str) or not name:
            raise BridgeInputError(where + ".name", "must be a non-empty string")
        if "polygon_m" in zone:
            if "center_m" in zone or "radius_m" in zone:
                raise BridgeInputError(where, "give polygon_m or center_m + radius_m, not both")
            add_polygon(name, False, _polygon(zone["polygon_m"], where + ".polygon_m"))
            continue
        if "center_m" not in zone or "radius_m" not in zone:
            raise BridgeInputError(where, "needs polygon_m, or center_m and radius_m")
        center = _point(zone["center_m"], where + ".center_m")
        radius = _number(zone["radius_m"], where + ".radius_m")
        if radius <= 0:
            raise BridgeInputError(where + ".radius_m", f"must be > 0, got {radius!r}")
        e7 = _lat_lon_e7(origin, center)
        items.append(_item(len(items), MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, radius, e7))
        circles.append(FenceCircle(name, False, center, (e7[0] / 1e7, e7[1] / 1e7), radius))
    return Fence(origin, tuple(polygons), tuple(circles), margin_m, tuple(items))


def fence_for_result(result: Mapping[str, Any], origin: Origin) -> Fence | None:
    """The fence of a plan result's ``airspace`` echo, or None when it has none.

    An ``airspace`` with neither a boundary nor a no-fly zone is no fence
    (None), so nothing is uploaded for it.
    """
    airspace = result.get("airspace") if isinstance(result, Mapping) else None
    if airspace is None:
        return None
    fence = build_fence(airspace, origin)
    return fence if fence.items else None


def describe_fence_items(items: Sequence[MissionItem]) -> str:
    """Say what a list of fence items holds (for reports and errors).

    Returns
    -------
    str
        e.g. ``"9 fence items: inclusion polygon of 4 vertices, exclusion
        polygon of 4 vertices, 1 circle"``.
    """
    parts: list[str] = []
    circles = 0
    index = 0
    while index < len(items):
        item = items[index]
        if item.command in FENCE_POLYGON_COMMANDS:
            count = max(int(item.param1), 1)
            inclusion = item.command == MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
            kind = "inclusion" if inclusion else "exclusion"
            parts.append(f"{kind} polygon of {count} vertices")
            index += count
            continue
        if item.command in FENCE_CIRCLE_COMMANDS:
            circles += 1
        index += 1
    if circles:
        parts.append(f"{circles} circle{'s' if circles > 1 else ''}")
    return f"{len(items)} fence items" + (": " + ", ".join(parts) if parts else "")


def fence_limits_hint(items: Sequence[MissionItem]) -> str:
    """The vertex limits named when a vehicle answers NO_SPACE to a fence upload."""
    return (
        f"the fence ({describe_fence_items(items)}) does not fit on the vehicle: ArduPilot "
        f"takes at most {ARDUPILOT_MAX_POLYGON_VERTICES} vertices per polygon and small boards "
        f"store far fewer fence items in all; PX4 stores {PX4_MAX_FENCE_ITEMS} fence items; "
        "simplify or split the zones in the plan request"
    )


def fence_items_result(items: Sequence[MissionItem]) -> str | None:
    """Check that polygon vertex runs are consistent (param1 = run length, >= 3).

    Returns
    -------
    str or None
        What is wrong, or None for a consistent fence.  The mock autopilot
        refuses an inconsistent fence as ArduPilot's ``write_fence`` does.
    """
    index = 0
    while index < len(items):
        item = items[index]
        if item.command not in FENCE_POLYGON_COMMANDS:
            index += 1
            continue
        count = int(item.param1)
        if count < 3:
            return f"seq {item.seq}: polygon of {count} vertices"
        run = items[index : index + count]
        if len(run) < count or any(
            i.command != item.command or int(i.param1) != count for i in run
        ):
            return f"seq {item.seq}: polygon announces {count} vertices, the items disagree"
        index += count
    return None
