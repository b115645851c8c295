"""Mission exports: QGroundControl ``.plan`` JSON and the ``QGC WPL 110`` text.

Both describe the same items as :func:`~mavlink_bridge.encoding.build_mission`.
The ``.plan`` keeps home out of the item list (it is ``plannedHomePosition``)
and writes positions in degrees with the non-INT frame, as QGroundControl
does; the WPL file lists every item, home first, one tab-separated line each.

The ``.plan`` also carries the plan's geofence (:class:`~mavlink_bridge.fence.items.Fence`)
in its ``geoFence`` section, version 2, as QGroundControl writes it: each
polygon ``{"inclusion": bool, "polygon": [[lat, lon], ...], "version": 1}``,
each circle ``{"circle": {"center": [lat, lon], "radius": r}, "inclusion":
false, "version": 1}``, with the same rounded coordinates as the uploaded
fence items.  The WPL format has no place for a fence: :func:`to_wpl` writes
the mission only (the CLI says so on standard error).
"""

from __future__ import annotations

import math
from typing import Any

from mavlink_bridge.encoding import (
    MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_INT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    Mission,
    MissionItem,
    home_item,
)
from mavlink_bridge.fence.items import Fence

# The plan files carry float degrees, so the *_INT frames become their float twins.
_FLOAT_FRAME = {
    MAV_FRAME_GLOBAL_INT: MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: MAV_FRAME_GLOBAL_RELATIVE_ALT,
    11: 10,  # MAV_FRAME_GLOBAL_TERRAIN_ALT_INT -> MAV_FRAME_GLOBAL_TERRAIN_ALT
}
_GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_QUADROTOR = 2
DEFAULT_HOVER_SPEED_M_S = 5.0
DEFAULT_CRUISE_SPEED_M_S = 15.0


def _degrees(item: MissionItem) -> tuple[float, float]:
    if item.frame in _GLOBAL_FRAMES:
        return item.x / 1e7, item.y / 1e7
    return float(item.x), float(item.y)


def _json_number(value: float) -> float | None:
    return None if math.isnan(value) else value


def _home_item(mission: Mission) -> MissionItem | None:
    if mission.include_home and mission.items:
        return mission.items[0]
    return None


def qgc_geofence(fence: Fence | None) -> dict[str, Any]:
    """The ``geoFence`` section (version 2) of a ``.plan`` for ``fence`` (empty for None)."""
    if fence is None:
        return {"circles": [], "polygons": [], "version": 2}
    return {
        "circles": [
            {
                "circle": {"center": [c.center_deg[0], c.center_deg[1]], "radius": c.radius_m},
                "inclusion": c.inclusion,
                "version": 1,
            }
            for c in fence.circles
        ],
        "polygons": [
            {
                "inclusion": p.inclusion,
                "polygon": [[lat, lon] for lat, lon in p.vertices_deg],
                "version": 1,
            }
            for p in fence.polygons
        ],
        "version": 2,
    }


def to_qgc_plan(mission: Mission, fence: Fence | None = None) -> dict[str, Any]:
    """Return the mission (and its geofence) as a QGroundControl ``.plan`` document.

    Parameters
    ----------
    mission : Mission
    fence : Fence, optional
        Written to ``geoFence``; without it the section is empty.

    Returns
    -------
    dict
        ``fileType`` "Plan", ``version`` 1, a ``mission`` of version 2 with
        ``SimpleItem`` items, ``plannedHomePosition`` [lat, lon, alt],
        ``cruiseSpeed`` (the plan's top commanded segment speed: QGroundControl
        shows it as the mission's speed and uses it for time estimates),
        ``hoverSpeed`` (the first commanded segment speed),
        the ``geoFence`` and an empty ``rallyPoints``.  Serialise with ``json.dump``.
    """
    home = _home_item(mission)
    body = mission.items[1:] if home is not None else mission.items
    hover_speed = mission.speeds_m_s[0] if mission.speeds_m_s else DEFAULT_HOVER_SPEED_M_S
    cruise_speed = max(mission.speeds_m_s) if mission.speeds_m_s else DEFAULT_CRUISE_SPEED_M_S
    items: list[dict[str, Any]] = []
    for jump_id, item in enumerate(body, start=1):
        lat, lon = _degrees(item)
        frame = _FLOAT_FRAME.get(item.frame, item.frame)
        entry: dict[str, Any] = {
            "autoContinue": bool(item.autocontinue),
            "command": item.command,
            "doJumpId": jump_id,
            "frame": frame,
            "params": [
                _json_number(item.param1),
                _json_number(item.param2),
                _json_number(item.param3),
                _json_number(item.param4),
                lat,
                lon,
                _json_number(item.z),
            ],
            "type": "SimpleItem",
        }
        if frame in (MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_RELATIVE_ALT):
            entry["AMSLAltAboveTerrain"] = None
            entry["Altitude"] = item.z
            entry["AltitudeMode"] = 1 if frame == MAV_FRAME_GLOBAL_RELATIVE_ALT else 2
        items.append(entry)
    origin = mission.origin
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "skycast",
        "geoFence": qgc_geofence(fence),
        "rallyPoints": {"points": [], "version": 2},
        "mission": {
            "version": 2,
            "firmwareType": MAV_AUTOPILOT_ARDUPILOTMEGA
            if mission.include_home
            else MAV_AUTOPILOT_PX4,
            "vehicleType": MAV_TYPE_QUADROTOR,
            "globalPlanAltitudeMode": 1,
            "cruiseSpeed": cruise_speed,
            "hoverSpeed": hover_speed,
            "plannedHomePosition": [origin.lat_deg, origin.lon_deg, origin.alt_m],
            "items": items,
        },
    }


def _wpl_number(value: float) -> str:
    if math.isnan(value):
        return "nan"
    text = f"{value:.8f}".rstrip("0").rstrip(".")
    return text if text not in ("", "-0") else "0"


def to_wpl(mission: Mission) -> str:
    """Return the mission in the ``QGC WPL 110`` text format.

    Parameters
    ----------
    mission : Mission

    Returns
    -------
    str
        Header line then one line per item: index, current, frame, command,
        param1-4, latitude, longitude, altitude (degrees and metres, 8
        decimals), autocontinue, tab-separated, ending with a newline.  Seq 0
        is home when the mission has one; otherwise a home line at the origin
        is written first, since WPL readers take line 0 as home.
    """
    lines = ["QGC WPL 110"]
    rows = list(mission.items)
    if not mission.include_home:
        rows = [home_item(mission.origin), *rows]
    for index, item in enumerate(rows):
        lat, lon = _degrees(item)
        fields = [
            str(index),
            str(int(index == 0)),
            str(_FLOAT_FRAME.get(item.frame, item.frame)),
            str(item.command),
            *(_wpl_number(p) for p in (item.param1, item.param2, item.param3, item.param4)),
            _wpl_number(lat),
            _wpl_number(lon),
            _wpl_number(item.z),
            str(item.autocontinue),
        ]
        lines.append("\t".join(fields))
    return "\n".join(lines) + "\n"
