"""Plan result -> MAVLink waypoint mission.

The plan's breaking points live in a local east-north frame anchored at a
geodetic :class:`Origin`; :func:`build_mission` converts them with pymap3d's
``enu2geodetic`` (WGS-84) and lays out the items as ArduPilot expects:

====  =====================================================================
seq   item
====  =====================================================================
0     home (``MAV_CMD_NAV_WAYPOINT``, frame ``MAV_FRAME_GLOBAL``, the origin);
      omitted with ``include_home=False`` (PX4)
1     ``MAV_CMD_NAV_TAKEOFF`` to ``altitude_m`` (``takeoff=True``)
...   ``MAV_CMD_NAV_WAYPOINT`` for q[0]; then for every later distinct point
      a ``MAV_CMD_DO_CHANGE_SPEED`` (param1 = 1 ground speed, param2 =
      segment length / slot duration in m/s) followed by its waypoint
last  finish: nothing for ``"hover"``, ``MAV_CMD_NAV_LAND`` at the last point
      for ``"land"``, ``MAV_CMD_NAV_RETURN_TO_LAUNCH`` for ``"rtl"``
====  =====================================================================

Waypoints use ``MAV_FRAME_GLOBAL_RELATIVE_ALT_INT`` at the plan altitude (issue 12: at
the plan's ``altitudes_m[n]`` when it has them, the speed then from the 3D segment), so
the vehicle reaches q[n] at ``n * slot_duration_s`` after q[0].  A run of
consecutive coincident points (closer than ``merge_tolerance_m``) becomes one
waypoint whose param1 holds for the run's duration; ArduCopter stores that
hold in whole seconds, so it is rounded and the rounding is reported in
:attr:`Mission.holds`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import pymap3d

from mavlink_bridge.errors import BridgeInputError

MAV_FRAME_GLOBAL = 0
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_FRAME_GLOBAL_INT = 5
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_MISSION_TYPE_MISSION = 0

FINISH_ACTIONS = ("hover", "land", "rtl")


@dataclass(frozen=True)
class Origin:
    """Geodetic anchor of the plan's local east-north frame.

    Parameters
    ----------
    lat_deg, lon_deg : float
        WGS-84 latitude and longitude in degrees.
    alt_m : float
        Altitude of the origin in metres (AMSL); used for the home item.
    """

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        for name, value, limit in (
            ("origin.lat_deg", self.lat_deg, 90.0),
            ("origin.lon_deg", self.lon_deg, 180.0),
            ("origin.alt_m", self.alt_m, 1e5),
        ):
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise BridgeInputError(name, f"must be a finite number, got {value!r}")
            if abs(value) > limit:
                raise BridgeInputError(name, f"must be within ±{limit:g}, got {value!r}")


@dataclass(frozen=True)
class MissionItem:
    """One ``MISSION_ITEM_INT``, field for field (x, y are degrees * 1e7)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MAV_MISSION_TYPE_MISSION

    def to_dict(self) -> dict[str, Any]:
        """Return the item as a JSON-safe dict (NaN params become ``None``)."""
        out: dict[str, Any] = {}
        for name in ITEM_FIELDS:
            value = getattr(self, name)
            out[name] = None if isinstance(value, float) and math.isnan(value) else value
        return out


ITEM_FIELDS = ("seq", "frame", "command", "current", "autocontinue", "param1", "param2",
               "param3", "param4", "x", "y", "z", "mission_type")  # fmt: skip


@dataclass(frozen=True)
class HoldRounding:
    """How one hover hold was rounded to the vehicle's resolution.

    Attributes
    ----------
    seq : int
        Seq of the waypoint carrying the hold.
    first_point, last_point : int
        Indices of the coincident breaking points merged into it.
    requested_s, commanded_s, error_s : float
        Hold the plan asks for, hold put in param1, and ``commanded - requested``.
    """

    seq: int
    first_point: int
    last_point: int
    requested_s: float
    commanded_s: float
    error_s: float


@dataclass(frozen=True)
class Mission:
    """A mission ready to upload or export.

    Attributes
    ----------
    items : tuple of MissionItem
        In seq order, seq == index.
    origin : Origin
    include_home : bool
        Whether seq 0 is a home placeholder (ArduPilot rewrites it).
    finish : str
        ``"hover"``, ``"land"`` or ``"rtl"``.
    holds : tuple of HoldRounding
        The hold-time rounding report (empty when nothing hovers).
    waypoint_seq : tuple of int
        For each breaking point q[n], the seq of the waypoint that flies it.
    scheduled_s : tuple of float
        For each breaking point, the planned time ``n * slot_duration_s``.
    altitude_m, slot_duration_s : float
        Copied from the plan result.
    """

    items: tuple[MissionItem, ...]
    origin: Origin
    include_home: bool
    finish: str
    holds: tuple[HoldRounding, ...]
    waypoint_seq: tuple[int, ...]
    scheduled_s: tuple[float, ...]
    altitude_m: float
    slot_duration_s: float
    speeds_m_s: tuple[float, ...] = field(default=())
    #: Issue 12: the plan's per-point altitudes (empty for a constant-altitude plan).
    altitudes_m: tuple[float, ...] = field(default=())

    @property
    def max_hold_error_s(self) -> float:
        """Largest absolute hold rounding error, seconds (0 when none)."""
        return max((abs(h.error_s) for h in self.holds), default=0.0)


def home_item(origin: Origin, seq: int = 0) -> MissionItem:
    """The home item: ``MAV_CMD_NAV_WAYPOINT`` at ``origin`` in ``MAV_FRAME_GLOBAL``."""
    return MissionItem(
        seq,
        MAV_FRAME_GLOBAL,
        MAV_CMD_NAV_WAYPOINT,
        int(seq == 0),
        1,
        0.0,
        0.0,
        0.0,
        0.0,
        round(origin.lat_deg * 1e7),
        round(origin.lon_deg * 1e7),
        origin.alt_m,
    )


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise BridgeInputError(name, f"must be a number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise BridgeInputError(name, f"must be finite, got {value!r}")
    return float(value)


def parse_plan_result(result: Mapping[str, Any]) -> tuple[list[tuple[float, float]], float, float]:
    """Validate the fields of a plan result that the bridge uses.

    Parameters
    ----------
    result : Mapping
        Plan result JSON object; only ``breaking_points_m``,
        ``slot_duration_s`` and ``altitude_m`` are read.

    Returns
    -------
    points_m : list of (east, north)
    slot_duration_s, altitude_m : float

    Raises
    ------
    BridgeInputError
        Naming the missing or malformed field.
    """
    if not isinstance(result, Mapping):
        raise BridgeInputError("result", "must be a JSON object")
    for key in ("breaking_points_m", "slot_duration_s", "altitude_m"):
        if key not in result:
            raise BridgeInputError(key, "missing")
    raw = result["breaking_points_m"]
    if not isinstance(raw, Sequence) or isinstance(raw, (str, bytes)):
        raise BridgeInputError("breaking_points_m", "must be a list of [east, north] pairs")
    if len(raw) < 2:
        raise BridgeInputError("breaking_points_m", f"needs at least 2 points, got {len(raw)}")
    points: list[tuple[float, float]] = []
    for i, point in enumerate(raw):
        name = f"breaking_points_m[{i}]"
        if not isinstance(point, Sequence) or isinstance(point, (str, bytes)) or len(point) != 2:
            raise BridgeInputError(name, "must be an [east, north] pair in metres")
        points.append((_number(point[0], name + "[0]"), _number(point[1], name + "[1]")))
    slot_s = _number(result["slot_duration_s"], "slot_duration_s")
    if slot_s <= 0:
        raise BridgeInputError("slot_duration_s", f"must be > 0, got {slot_s!r}")
    altitude_m = _number(result["altitude_m"], "altitude_m")
    if altitude_m <= 0:
        raise BridgeInputError("altitude_m", f"must be > 0, got {altitude_m!r}")
    return points, slot_s, altitude_m


def parse_altitudes(result: Mapping[str, Any], points: int) -> list[float] | None:
    """Issue 12: the optional ``altitudes_m`` of a plan result (one per breaking point, > 0 m)."""
    if "altitudes_m" not in result or result["altitudes_m"] is None:
        return None
    raw = result["altitudes_m"]
    if not isinstance(raw, Sequence) or isinstance(raw, (str, bytes)) or len(raw) != points:
        raise BridgeInputError("altitudes_m", f"must be a list of {points} altitudes (m)")
    out = [_number(v, f"altitudes_m[{i}]") for i, v in enumerate(raw)]
    for i, v in enumerate(out):
        if v <= 0:
            raise BridgeInputError(f"altitudes_m[{i}]", f"must be > 0, got {v!r}")
    return out


def _lat_lon_e7(origin: Origin, east_m: float, north_m: float) -> tuple[int, int]:
    lat, lon, _ = pymap3d.enu2geodetic(east_m, north_m, 0.0, origin.lat_deg, origin.lon_deg, 0.0)
    return round(float(lat) * 1e7), round(float(lon) * 1e7)


def build_mission(
    result: Mapping[str, Any],
    origin: Origin,
    *,
    takeoff: bool = True,
    finish: str = "hover",
    include_home: bool = True,
    whole_second_holds: bool = True,
    merge_tolerance_m: float = 0.05,
) -> Mission:
    """Turn a plan result into a waypoint mission.

    Parameters
    ----------
    result : Mapping
        Plan result with ``breaking_points_m`` (N+1 [east, north] points, m),
        ``slot_duration_s`` (T/N, s) and ``altitude_m`` (m above home).
    origin : Origin
        Geodetic position of the local frame's (0, 0); also the home item.
    takeoff : bool, optional
        Insert ``MAV_CMD_NAV_TAKEOFF`` to the plan altitude (default True).
    finish : {"hover", "land", "rtl"}, optional
        What the vehicle does after the last breaking point.
    include_home : bool, optional
        Put a home placeholder at seq 0 (ArduPilot); False for PX4.
    whole_second_holds : bool, optional
        Round hover holds to whole seconds (ArduCopter stores them so).
    merge_tolerance_m : float, optional
        Consecutive points closer than this are one hover waypoint.

    Returns
    -------
    Mission

    Raises
    ------
    BridgeInputError
        On a malformed result or argument, naming the field.
    """
    points, slot_s, altitude_m = parse_plan_result(result)
    # --- issue 12: per-point altitudes (frame 6, relative to home) and 3D segment speeds
    altitudes = parse_altitudes(result, len(points))
    if altitudes is not None:
        altitude_m = altitudes[0]

    def alt(n: int) -> float:
        return altitude_m if altitudes is None else altitudes[n]

    def segment_m(a: int, b: int) -> float:
        flat = math.dist(points[a], points[b])
        return flat if altitudes is None else math.hypot(flat, altitudes[a] - altitudes[b])

    # --- end issue 12
    if finish not in FINISH_ACTIONS:
        raise BridgeInputError("finish", f"must be one of {', '.join(FINISH_ACTIONS)}")
    if not isinstance(origin, Origin):
        raise BridgeInputError("origin", "must be an Origin(lat_deg, lon_deg, alt_m)")

    items: list[MissionItem] = []

    def add(
        frame: int,
        command: int,
        params: tuple[float, float, float, float],
        *,
        x: int = 0,
        y: int = 0,
        z: float = 0.0,
    ) -> int:
        seq = len(items)
        items.append(MissionItem(seq, frame, command, int(seq == 0), 1, *params, x, y, z))
        return seq

    if include_home:
        items.append(home_item(origin))
    if takeoff:
        add(
            MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            MAV_CMD_NAV_TAKEOFF,
            (0.0, 0.0, 0.0, math.nan),
            z=altitude_m,
        )

    # Group consecutive coincident points: groups[g] = (first, last) indices.
    groups: list[list[int]] = [[0, 0]]
    for n in range(1, len(points)):
        prev = points[groups[-1][0]]
        if math.dist(points[n], prev) < merge_tolerance_m and (
            altitudes is None or abs(altitudes[n] - altitudes[groups[-1][0]]) < merge_tolerance_m
        ):
            groups[-1][1] = n
        else:
            groups.append([n, n])

    waypoint_seq = [0] * len(points)
    holds: list[HoldRounding] = []
    speeds: list[float] = []
    for g, (first, last) in enumerate(groups):
        if g > 0:
            prev_last = groups[g - 1][1]
            speed = segment_m(first, prev_last) / slot_s
            speeds.append(speed)
            add(MAV_FRAME_MISSION, MAV_CMD_DO_CHANGE_SPEED, (1.0, speed, -1.0, 0.0))
        requested = (last - first) * slot_s
        commanded = float(round(requested)) if whole_second_holds else requested
        lat_e7, lon_e7 = _lat_lon_e7(origin, *points[first])
        seq = add(
            MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            MAV_CMD_NAV_WAYPOINT,
            (commanded, 0.0, 0.0, math.nan),
            x=lat_e7,
            y=lon_e7,
            z=alt(first),
        )
        if last > first:
            holds.append(
                HoldRounding(seq, first, last, requested, commanded, commanded - requested)
            )
        for n in range(first, last + 1):
            waypoint_seq[n] = seq

    if finish == "land":
        lat_e7, lon_e7 = _lat_lon_e7(origin, *points[-1])
        add(
            MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            MAV_CMD_NAV_LAND,
            (0.0, 0.0, 0.0, math.nan),
            x=lat_e7,
            y=lon_e7,
            z=0.0,
        )
    elif finish == "rtl":
        add(MAV_FRAME_MISSION, MAV_CMD_NAV_RETURN_TO_LAUNCH, (0.0, 0.0, 0.0, 0.0))

    return Mission(
        items=tuple(items),
        origin=origin,
        include_home=include_home,
        finish=finish,
        holds=tuple(holds),
        waypoint_seq=tuple(waypoint_seq),
        scheduled_s=tuple(n * slot_s for n in range(len(points))),
        altitude_m=altitude_m,
        slot_duration_s=slot_s,
        speeds_m_s=tuple(speeds),
        altitudes_m=() if altitudes is None else tuple(altitudes),
    )


def mission_items_json(mission: Mission) -> list[dict[str, Any]]:
    """Return the mission's items as JSON-safe dicts (the ``format=items`` preview).

    Parameters
    ----------
    mission : Mission

    Returns
    -------
    list of dict
        One dict per item with the ``MISSION_ITEM_INT`` field names; NaN
        params are ``None``.
    """
    return [item.to_dict() for item in mission.items]
