"""skycast's own positions: ``{"user", "lat", "lon", "alt"?, "time"?, "accuracy_m"?}`` or
``{"user", "position_m": [e, n], "time"?}`` (``POST /v1/sessions/{id}/positions``).

This is the API's own shape, so it is strict like the other routes: an unknown key is
rejected naming it.
"""

from __future__ import annotations

from typing import Any

from service.feeds.record import (
    Fix,
    Rejected,
    json_object,
    latitude,
    longitude,
    number,
    optional_number,
    unix_time,
    user_id,
)

GEODETIC_KEYS = frozenset({"user", "lat", "lon", "alt", "time", "accuracy_m"})
LOCAL_KEYS = frozenset({"user", "position_m", "time", "accuracy_m"})


def parse_position(item: Any, field: str = "position") -> Fix:
    """One entry of ``positions`` as a :class:`Fix` (``field`` prefixes the key named)."""
    data = json_object(item, field)
    local = "position_m" in data
    allowed = LOCAL_KEYS if local else GEODETIC_KEYS
    for key in data:
        if key not in allowed:
            hint = " (position_m and lat/lon exclude each other)" if key in GEODETIC_KEYS else ""
            raise Rejected(f"{field}.{key}", f"unknown field{hint}")
    if "user" not in data:
        raise Rejected(f"{field}.user", "is required")
    user = user_id(data["user"], f"{field}.user")
    time_s = unix_time(data["time"], f"{field}.time") if data.get("time") is not None else None
    accuracy_m = optional_number(data, "accuracy_m", f"{field}.accuracy_m", low=0.0)
    if local:
        point = data["position_m"]
        if not isinstance(point, list) or len(point) != 2:
            raise Rejected(f"{field}.position_m", "must be [east_m, north_m]")
        east = number(point[0], f"{field}.position_m[0]")
        north = number(point[1], f"{field}.position_m[1]")
        return Fix(user, "skycast", time_s, position_m=(east, north), accuracy_m=accuracy_m)
    for key in ("lat", "lon"):
        if key not in data:
            raise Rejected(f"{field}.{key}", "is required (or give position_m)")
    return Fix(
        user,
        "skycast",
        time_s,
        lat_deg=latitude(data["lat"], f"{field}.lat"),
        lon_deg=longitude(data["lon"], f"{field}.lon"),
        alt_m=optional_number(data, "alt", f"{field}.alt"),
        accuracy_m=accuracy_m,
    )


def parse_positions(body: Any) -> tuple[list[tuple[int, Fix]], list[tuple[int, Rejected]]]:
    """The ``positions`` list: the fixes and the rejections, each with its index."""
    data = json_object(body, "body")
    for key in data:
        if key != "positions":
            raise Rejected(key, "unknown field")
    items = data.get("positions")
    if not isinstance(items, list):
        raise Rejected("positions", "must be a list")
    fixes: list[tuple[int, Fix]] = []
    rejected: list[tuple[int, Rejected]] = []
    for i, item in enumerate(items):
        try:
            fixes.append((i, parse_position(item, f"positions[{i}]")))
        except Rejected as exc:
            rejected.append((i, exc))
    return fixes, rejected
