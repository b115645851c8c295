"""The common position record every feed adapter produces, and the checks they share.

An adapter is a pure function from a message (a JSON document, query parameters,
a topic) to a :class:`Fix`, or :class:`Rejected` naming the key whose value it
cannot use.  Keys an adapter does not use are ignored: real clients send many
(``batt``, ``bearing``, ``cell``, ``wifi``, their own attributes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

#: A numeric timestamp above this is in milliseconds (2286-11-20 in seconds).
MILLISECONDS_ABOVE = 1e10
KNOT_MPS = 1852.0 / 3600.0


class Rejected(Exception):
    """A message a feed cannot use; ``field`` is the key (dotted path) and ``reason`` why."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason

    def as_json(self) -> dict[str, str]:
        """``{"field", "reason"}``, as the feed routes answer it."""
        return {"field": self.field, "reason": self.reason}


@dataclass(frozen=True)
class Fix:
    """One reported position of one user.

    Attributes
    ----------
    user : str
        The reporting user (``<user>/<device>`` for OwnTracks, the device id for
        OsmAnd and Traccar).
    source : str
        ``skycast``, ``owntracks``, ``osmand``, ``traccar-client`` or ``traccar``.
    time_s : float or None
        The fix's UNIX time (s); None: the message did not say (arrival time is used).
    lat_deg, lon_deg : float or None
        WGS-84; both None when ``position_m`` is given instead.
    alt_m : float or None
        Altitude as reported (unused by the planner, stored).
    position_m : tuple of float or None
        Local east-north metres of the session frame (skycast's own JSON only).
    accuracy_m : float or None
        Reported horizontal accuracy (m); None when not reported.
    speed_mps : float or None
    """

    user: str
    source: str
    time_s: float | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_m: float | None = None
    position_m: tuple[float, float] | None = None
    accuracy_m: float | None = None
    speed_mps: float | None = None

    def with_time(self, time_s: float) -> Fix:
        """The same fix with ``time_s`` set (arrival time for a fix that had none)."""
        return Fix(
            self.user,
            self.source,
            time_s,
            self.lat_deg,
            self.lon_deg,
            self.alt_m,
            self.position_m,
            self.accuracy_m,
            self.speed_mps,
        )


def number(value: Any, field: str, *, low: float | None = None, high: float | None = None) -> float:
    """A finite number from JSON or a query string, within ``[low, high]``."""
    if isinstance(value, bool):
        raise Rejected(field, "must be a number, not a boolean")
    if isinstance(value, str):
        try:
            out = float(value.strip())
        except ValueError:
            raise Rejected(field, f"must be a number, got {value[:40]!r}") from None
    elif isinstance(value, int | float):
        out = float(value)
    else:
        raise Rejected(field, f"must be a number, got {type(value).__name__}")
    if not math.isfinite(out):
        raise Rejected(field, "must be finite")
    if low is not None and out < low:
        raise Rejected(field, f"must be at least {low:g}, got {out:g}")
    if high is not None and out > high:
        raise Rejected(field, f"must be at most {high:g}, got {out:g}")
    return out


def optional_number(
    data: dict[str, Any], key: str, field: str | None = None, **bounds: float
) -> float | None:
    """:func:`number` of ``data[key]``; None when absent, null or an empty string."""
    value = data.get(key)
    if value is None or (isinstance(value, str) and not value.strip()):
        return None
    return number(value, field or key, **bounds)


def latitude(value: Any, field: str) -> float:
    return number(value, field, low=-90.0, high=90.0)


def longitude(value: Any, field: str) -> float:
    return number(value, field, low=-180.0, high=180.0)


def accuracy(value: float | None) -> float | None:
    """A reported accuracy of 0 means "unknown" in these protocols (Traccar stores 0)."""
    return value if value is not None and value > 0 else None


def user_id(value: Any, field: str) -> str:
    """A non-empty identifier of at most 128 characters (numbers become their text)."""
    if isinstance(value, bool) or not isinstance(value, str | int):
        raise Rejected(field, "must be a string")
    text = str(value).strip()
    if not text:
        raise Rejected(field, "must not be empty")
    if len(text) > 128:
        raise Rejected(field, "must be at most 128 characters")
    return text


_TEXT_FORMATS = ("%Y-%m-%d %H:%M:%S", "%Y-%m-%d %H:%M:%S.%f")


def unix_time(value: Any, field: str) -> float:
    """A fix time as UNIX seconds.

    Accepted: a number or digits (seconds, or milliseconds above 1e10), ISO-8601
    (``Z`` or an offset; without one UTC), or ``yyyy-MM-dd HH:mm:ss`` (UTC).
    """
    if isinstance(value, str):
        text = value.strip()
        try:
            seconds = float(text)
        except ValueError:
            return _text_time(text, field)
        return unix_time(seconds, field)
    seconds = number(value, field, low=0.0)
    return seconds / 1000.0 if seconds > MILLISECONDS_ABOVE else seconds


def _text_time(text: str, field: str) -> float:
    moment: datetime | None = None
    try:
        moment = datetime.fromisoformat(text.replace("Z", "+00:00").replace("z", "+00:00"))
    except ValueError:
        for form in _TEXT_FORMATS:
            try:
                moment = datetime.strptime(text, form)
                break
            except ValueError:
                continue
    if moment is None:
        raise Rejected(
            field,
            f"not a time: {text[:40]!r} (UNIX seconds or milliseconds, ISO-8601, or "
            "yyyy-MM-dd HH:mm:ss)",
        )
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=UTC)
    return moment.timestamp()


def json_object(value: Any, field: str) -> dict[str, Any]:
    """``value`` when it is a JSON object."""
    if not isinstance(value, dict):
        raise Rejected(field, "must be a JSON object")
    return value
