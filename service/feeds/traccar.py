"""Traccar's position forwarding (``forward.url`` with ``forward.json``): every hardware
tracker Traccar decodes, as ``{"position": {...}, "device": {...}}``.

User id: ``device.uniqueId``.  Keys used: ``position.latitude``, ``longitude``,
``altitude``, ``accuracy`` (0 = unknown), ``speed`` (knots), ``fixTime`` (ISO-8601;
else ``deviceTime``), ``valid`` (false: the tracker had no fix, rejected).
"""

from __future__ import annotations

from typing import Any

from service.feeds.record import (
    KNOT_MPS,
    Fix,
    Rejected,
    accuracy,
    json_object,
    latitude,
    longitude,
    optional_number,
    unix_time,
    user_id,
)


def parse_forward(body: Any) -> Fix:
    """One forwarded position as a :class:`Fix`."""
    data = json_object(body, "body")
    device = json_object(data.get("device"), "device")
    position = json_object(data.get("position"), "position")
    if device.get("uniqueId") in (None, ""):
        raise Rejected("device.uniqueId", "is required")
    user = user_id(device["uniqueId"], "device.uniqueId")
    if position.get("valid") is False:
        raise Rejected("position.valid", "the tracker reports no valid fix")
    for name in ("latitude", "longitude"):
        if position.get(name) is None:
            raise Rejected(f"position.{name}", "is required")
    stamp_key = "fixTime" if position.get("fixTime") else "deviceTime"
    stamp = position.get(stamp_key)
    speed_kn = optional_number(position, "speed", "position.speed", low=0.0)
    return Fix(
        user,
        "traccar",
        unix_time(stamp, f"position.{stamp_key}") if stamp else None,
        lat_deg=latitude(position["latitude"], "position.latitude"),
        lon_deg=longitude(position["longitude"], "position.longitude"),
        alt_m=optional_number(position, "altitude", "position.altitude"),
        accuracy_m=accuracy(optional_number(position, "accuracy", "position.accuracy", low=0.0)),
        speed_mps=speed_kn * KNOT_MPS if speed_kn is not None else None,
    )
