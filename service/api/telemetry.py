"""Vehicle telemetry fanned out to WebSocket clients (``WS /v1/vehicles/{name}/telemetry``).

One :class:`TelemetryHub` per instance.  The first subscriber of a vehicle
adds a listener to its :class:`~mavlink_bridge.VehicleLink` (the Fleet's one
link: no second connection), which turns every GLOBAL_POSITION_INT into a
``position`` message and every STATUSTEXT into a ``status`` message, with
or without a flight.  A live flight on this instance publishes its own
events (``flight``, ``target``, ``reached``) through :meth:`publish`, and
its origin lets the position messages carry ``position_m`` too.

Listeners and flights run in threads; each subscriber belongs to one event
loop and gets messages through ``call_soon_threadsafe``.  Positions are
thinned to at most ``max_position_hz`` per client; a client that does not
keep up loses messages (its queue is bounded) rather than slowing the link.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime
from typing import Any

from mavlink_bridge import Origin, VehicleLink
from mavlink_bridge.codec import Message

QUEUE_SIZE = 1000


def iso_now() -> str:
    """The current UTC time, ISO 8601 with milliseconds."""
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


class Subscriber:
    """One WebSocket client: a bounded queue on its event loop."""

    def __init__(self, vehicle: str, loop: asyncio.AbstractEventLoop, max_position_hz: float):
        self.vehicle = vehicle
        self.loop = loop
        self.queue: asyncio.Queue[dict[str, Any]] = asyncio.Queue(QUEUE_SIZE)
        self.min_position_gap_s = 1.0 / max_position_hz
        self._last_position = -1e9
        self.dropped = 0

    def offer(self, message: dict[str, Any]) -> None:
        """Queue ``message`` (on the subscriber's loop); positions are rate-limited."""
        if message.get("type") == "position":
            now = time.monotonic()
            if now - self._last_position < self.min_position_gap_s:
                return
            self._last_position = now
        try:
            self.queue.put_nowait(message)
        except asyncio.QueueFull:
            self.dropped += 1


def position_message(msg: Message, origin: Origin | None) -> dict[str, Any]:
    """A GLOBAL_POSITION_INT as a telemetry message (``position_m`` when an origin is known)."""
    lat_deg, lon_deg = msg.lat / 1e7, msg.lon / 1e7
    out: dict[str, Any] = {
        "type": "position",
        "time": iso_now(),
        "position": {"lat_deg": lat_deg, "lon_deg": lon_deg, "alt_m": msg.alt / 1e3},
        "relative_alt_m": msg.relative_alt / 1e3,
        "velocity_mps": [msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0],
        "heading_deg": None if msg.hdg == 65535 else msg.hdg / 100.0,
    }
    if origin is not None:
        import pymap3d

        east, north, _ = pymap3d.geodetic2enu(
            lat_deg, lon_deg, msg.alt / 1e3, origin.lat_deg, origin.lon_deg, origin.alt_m
        )
        out["position_m"] = [float(east), float(north)]
    return out


def status_message(msg: Message) -> dict[str, Any]:
    """A STATUSTEXT as a telemetry message."""
    text = msg.text
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    return {
        "type": "status",
        "time": iso_now(),
        "severity": int(msg.severity),
        "text": str(text).rstrip("\x00"),
    }


class TelemetryHub:
    """Subscribers per vehicle, and the link listeners that feed them.

    Parameters
    ----------
    link_of : callable
        Vehicle name to its open :class:`VehicleLink` (blocking; may raise a
        :class:`~mavlink_bridge.errors.BridgeError`).
    max_position_hz : float
        Position messages per second per client, at most.
    """

    def __init__(self, link_of: Callable[[str], VehicleLink], max_position_hz: float = 10.0):
        self._link_of = link_of
        self.max_position_hz = max_position_hz
        self._lock = threading.Lock()
        self._subscribers: dict[str, list[Subscriber]] = {}
        self._listeners: dict[str, tuple[VehicleLink, Callable[[Message], None]]] = {}
        self._origins: dict[str, Origin] = {}

    def set_origin(self, vehicle: str, origin: Origin | None) -> None:
        """The origin of the flight flying ``vehicle`` here (None: no flight)."""
        with self._lock:
            if origin is None:
                self._origins.pop(vehicle, None)
            else:
                self._origins[vehicle] = origin

    def subscribe(self, vehicle: str, loop: asyncio.AbstractEventLoop) -> Subscriber:
        """A new subscriber of ``vehicle`` (blocking: may open the vehicle's link)."""
        link = self._link_of(vehicle)
        subscriber = Subscriber(vehicle, loop, self.max_position_hz)
        with self._lock:
            self._subscribers[vehicle] = [*self._subscribers.get(vehicle, []), subscriber]
            current = self._listeners.get(vehicle)
            if current is None or current[0] is not link:
                if current is not None:
                    current[0].remove_listener(current[1])
                listener = self._make_listener(vehicle)
                link.add_listener(listener)
                self._listeners[vehicle] = (link, listener)
        return subscriber

    def unsubscribe(self, subscriber: Subscriber) -> None:
        """Forget ``subscriber``; the last one of a vehicle removes the link listener."""
        with self._lock:
            vehicle = subscriber.vehicle
            rest = [s for s in self._subscribers.get(vehicle, []) if s is not subscriber]
            if rest:
                self._subscribers[vehicle] = rest
                return
            self._subscribers.pop(vehicle, None)
            current = self._listeners.pop(vehicle, None)
        if current is not None:
            current[0].remove_listener(current[1])

    def publish(self, vehicle: str, message: dict[str, Any]) -> None:
        """Send ``message`` to every subscriber of ``vehicle`` (thread-safe, never blocks)."""
        with self._lock:
            subscribers = list(self._subscribers.get(vehicle, ()))
        for subscriber in subscribers:
            try:
                subscriber.loop.call_soon_threadsafe(subscriber.offer, message)
            except RuntimeError:  # the subscriber's loop has closed
                self.unsubscribe(subscriber)

    def subscribers(self, vehicle: str) -> int:
        """How many clients follow ``vehicle``."""
        with self._lock:
            return len(self._subscribers.get(vehicle, ()))

    def followed(self) -> list[str]:
        """The vehicles that have at least one subscriber."""
        with self._lock:
            return [v for v, subs in self._subscribers.items() if subs]

    def close(self) -> None:
        """Remove every link listener."""
        with self._lock:
            listeners, self._listeners = list(self._listeners.values()), {}
            self._subscribers.clear()
        for link, listener in listeners:
            link.remove_listener(listener)

    def _make_listener(self, vehicle: str) -> Callable[[Message], None]:
        def listener(msg: Message) -> None:
            kind = msg.get_type()
            if kind == "GLOBAL_POSITION_INT":
                message = position_message(msg, self._origins.get(vehicle))
            elif kind == "STATUSTEXT":
                message = status_message(msg)
            else:
                return
            message["vehicle"] = vehicle
            self.publish(vehicle, message)

        return listener
