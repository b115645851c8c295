"""OwnTracks (the self-hosted phone app, Android and iOS): ``_type: "location"`` messages.

Over MQTT the user is the topic's ``owntracks/<user>/<device>``; over HTTP the app sends
``X-Limit-U`` / ``X-Limit-D`` (or the route takes ``?u=&d=``), and its body may carry a
``topic`` too.  Keys used: ``lat``, ``lon``, ``alt``, ``acc``, ``tst``, ``vel`` (km/h).
Other ``_type`` values (``lwt``, ``transition``, ``waypoint``, ``status``, ...) are not
positions: :func:`parse_location` answers None for them.
"""

from __future__ import annotations

import json
from typing import Any

from service.feeds.record import (
    Fix,
    Rejected,
    accuracy,
    json_object,
    latitude,
    longitude,
    optional_number,
    unix_time,
)

SOURCE = "owntracks"


def user_from_topic(topic: str) -> str:
    """``owntracks/<user>/<device>`` (any prefix) to ``<user>/<device>``."""
    parts = [p for p in topic.split("/") if p]
    if len(parts) < 3:
        raise Rejected("topic", f"expected <prefix>/<user>/<device>, got {topic[:80]!r}")
    return f"{parts[-2]}/{parts[-1]}"


def decode(payload: bytes) -> dict[str, Any]:
    """An MQTT payload as a JSON object (UTF-8)."""
    try:
        data = json.loads(payload.decode("utf-8"))
    except UnicodeDecodeError:
        raise Rejected("payload", "not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise Rejected("payload", f"not JSON: {exc.msg} at column {exc.colno}") from None
    return json_object(data, "payload")


def parse_location(data: dict[str, Any], user: str) -> Fix | None:
    """A ``location`` message as a :class:`Fix`; None for another ``_type``."""
    kind = data.get("_type")
    if kind is None:
        raise Rejected("_type", "is required")
    if kind == "encrypted":
        raise Rejected("_type", "encrypted payloads are not supported (the app's secret key)")
    if kind != "location":
        return None
    for key in ("lat", "lon"):
        if key not in data:
            raise Rejected(key, "is required")
    velocity_kmh = optional_number(data, "vel", low=0.0)
    return Fix(
        user,
        SOURCE,
        unix_time(data["tst"], "tst") if data.get("tst") is not None else None,
        lat_deg=latitude(data["lat"], "lat"),
        lon_deg=longitude(data["lon"], "lon"),
        alt_m=optional_number(data, "alt"),
        accuracy_m=accuracy(optional_number(data, "acc", low=0.0)),
        speed_mps=velocity_kmh / 3.6 if velocity_kmh is not None else None,
    )


def parse_mqtt(topic: str, payload: bytes) -> Fix | None:
    """One MQTT message (topic and bytes): a fix, None (not a location), or :class:`Rejected`."""
    return parse_location(decode(payload), user_from_topic(topic))


def parse_http(body: Any, user: str | None, device: str | None) -> Fix | None:
    """The HTTP mode's body; ``user``/``device`` from the headers or the query.

    Without them, the body's ``topic`` names the user (Android sends it).
    """
    data = json_object(body, "body")
    if user and device:
        who = f"{user.strip()}/{device.strip()}"
    elif user or device:
        missing = "X-Limit-D" if user else "X-Limit-U"
        raise Rejected(missing, "user and device go together (X-Limit-U / X-Limit-D or ?u=&d=)")
    elif isinstance(data.get("topic"), str):
        who = user_from_topic(data["topic"])
    else:
        raise Rejected(
            "X-Limit-U", "the user is required (X-Limit-U / X-Limit-D, ?u=&d=, or topic)"
        )
    return parse_location(data, who)
