"""OsmAnd / Traccar Client: query or form parameters, and Traccar Client 9+'s JSON body.

Parameters (traccar.org/osmand): ``id`` or ``deviceid``; ``lat`` and ``lon`` or
``location=lat,lon``; ``timestamp`` (UNIX seconds or milliseconds, ISO-8601, or
``yyyy-MM-dd HH:mm:ss``); ``altitude``; ``accuracy`` (m); ``hdop``; ``speed`` (knots).
Without ``accuracy``, ``hdop`` x :data:`HDOP_UERE_M` stands for it.  Everything else
(``batt``, ``bearing``, ``heading``, ``valid``, ``cell``, ``wifi``, ...) is ignored.

The JSON body: ``{"location": {"timestamp", "coords": {"latitude", "longitude",
"accuracy", "speed" (m/s), "altitude", ...}, ...}, "device_id"}``.
"""

from __future__ import annotations

from collections.abc import Mapping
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

#: Metres of horizontal error per unit of HDOP (a typical user equivalent range error).
HDOP_UERE_M = 5.0


def parse_query(params: Mapping[str, str]) -> Fix:
    """Query or form parameters as a :class:`Fix`."""
    data = dict(params)
    key = "id" if data.get("id") else "deviceid"
    if not data.get(key):
        raise Rejected("id", "is required (id or deviceid)")
    user = user_id(data[key], key)
    if data.get("location"):
        parts = data["location"].split(",")
        if len(parts) != 2:
            raise Rejected("location", "must be lat,lon")
        lat, lon = latitude(parts[0], "location"), longitude(parts[1], "location")
    else:
        for name in ("lat", "lon"):
            if not data.get(name):
                raise Rejected(name, "is required (lat and lon, or location=lat,lon)")
        lat, lon = latitude(data["lat"], "lat"), longitude(data["lon"], "lon")
    reported = accuracy(optional_number(data, "accuracy", low=0.0))
    hdop = optional_number(data, "hdop", low=0.0)
    if reported is None and hdop is not None:
        reported = accuracy(hdop * HDOP_UERE_M)
    speed_kn = optional_number(data, "speed", low=0.0)
    return Fix(
        user,
        "osmand",
        unix_time(data["timestamp"], "timestamp") if data.get("timestamp") else None,
        lat_deg=lat,
        lon_deg=lon,
        alt_m=optional_number(data, "altitude"),
        accuracy_m=reported,
        speed_mps=speed_kn * KNOT_MPS if speed_kn is not None else None,
    )


def parse_json(body: Any) -> Fix:
    """Traccar Client 9+'s JSON body as a :class:`Fix`."""
    data = json_object(body, "body")
    if data.get("device_id") in (None, ""):
        raise Rejected("device_id", "is required")
    user = user_id(data["device_id"], "device_id")
    location = json_object(data.get("location"), "location")
    coords = json_object(location.get("coords"), "location.coords")
    for name in ("latitude", "longitude"):
        if coords.get(name) is None:
            raise Rejected(f"location.coords.{name}", "is required")
    stamp = location.get("timestamp")
    return Fix(
        user,
        "traccar-client",
        unix_time(stamp, "location.timestamp") if stamp not in (None, "") else None,
        lat_deg=latitude(coords["latitude"], "location.coords.latitude"),
        lon_deg=longitude(coords["longitude"], "location.coords.longitude"),
        alt_m=optional_number(coords, "altitude", "location.coords.altitude"),
        accuracy_m=accuracy(
            optional_number(coords, "accuracy", "location.coords.accuracy", low=0.0)
        ),
        speed_mps=_speed(coords),
    )


def _speed(coords: dict[str, Any]) -> float | None:
    # The SDK reports -1 for "unknown speed" (iOS): not an error, no speed.
    speed = optional_number(coords, "speed", "location.coords.speed")
    return speed if speed is not None and speed >= 0 else None
