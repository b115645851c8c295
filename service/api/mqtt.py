"""The OwnTracks MQTT feed (issue 23): subscribe, parse, store; reconnect when the broker
goes away.  A thin driver around :mod:`service.feeds.owntracks`.

With ``SKYCAST_MQTT_URL`` set, each replica subscribes to ``SKYCAST_MQTT_TOPICS`` (default
``owntracks/+/+``; every replica storing the same fix is harmless: the latest fix is
replaced only by one that is not older).  ``_type: "location"`` messages are stored in
batches (what arrived while the previous batch was written), other types are ignored; an
undecodable or invalid message is counted (``skycast_feed_messages_total{feed=
"owntracks_mqtt", outcome="invalid"}``) and logged once per topic, and never stops the
listener.  When the broker goes away the state (``GET /healthz``) says ``reconnecting``
and the listener retries with a doubling backoff (0.2 s to 10 s); sessions meanwhile see
their users go stale.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
import uuid
from collections.abc import Callable
from typing import Any
from urllib.parse import unquote, urlsplit

import aiomqtt

from service.api.deps import AppState
from service.api.positions import check_time
from service.feeds import Fix, Rejected, owntracks

log = logging.getLogger("skycast.mqtt")

FEED = "owntracks_mqtt"
BACKOFF_S = (0.2, 10.0)

#: ``observe(payload, received_s, stored_s)`` for each stored message (benchmarks).
Observer = Callable[[dict[str, Any], float, float], None]


def broker(url: str) -> dict[str, Any]:
    """``mqtt://user:password@host:port`` (or ``mqtts://``) as aiomqtt's arguments."""
    parts = urlsplit(url)
    if parts.scheme not in ("mqtt", "mqtts", "tcp"):
        raise ValueError(f"SKYCAST_MQTT_URL must be mqtt://host:port, got {url!r}")
    secure = parts.scheme == "mqtts"
    return {
        "hostname": parts.hostname or "127.0.0.1",
        "port": parts.port or (8883 if secure else 1883),
        "username": unquote(parts.username) if parts.username else None,
        "password": unquote(parts.password) if parts.password else None,
        "tls_params": aiomqtt.TLSParameters() if secure else None,
    }


class MqttFeed:
    """The subscriber and its batch writer (both tasks on the event loop)."""

    def __init__(
        self, state: AppState, url: str, topics: list[str], observe: Observer | None = None
    ) -> None:
        self.state = state
        self.url = url
        self.topics = topics
        self.observe = observe
        self._pending: list[tuple[Fix, float, dict[str, Any]]] = []
        self._wake = asyncio.Event()
        self._tasks: list[asyncio.Task[None]] = []
        status = state.feeds
        status.url, status.topics = urlsplit(url)._replace(netloc=_host(url)).geturl(), topics
        status.set("connecting")

    def start(self) -> MqttFeed:
        loop = asyncio.get_running_loop()
        self._tasks = [
            loop.create_task(self._listen(), name="mqtt-listen"),
            loop.create_task(self._write(), name="mqtt-write"),
        ]
        return self

    async def close(self) -> None:
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        await self._flush()

    async def _listen(self) -> None:
        status = self.state.feeds
        backoff = BACKOFF_S[0]
        identifier = f"skycast-{uuid.uuid4().hex[:12]}"
        while True:
            try:
                async with aiomqtt.Client(
                    **broker(self.url), identifier=identifier, keepalive=10, timeout=5
                ) as client:
                    for topic in self.topics:
                        await client.subscribe(topic, qos=1)
                    status.set("connected")
                    backoff = BACKOFF_S[0]
                    async for message in client.messages:
                        self.handle(str(message.topic), _bytes(message.payload))
            except aiomqtt.MqttError as exc:
                status.set("reconnecting", f"{type(exc).__name__}: {exc}")
                status.reconnects += 1
                log.warning("MQTT broker %s: %s; retrying in %.1f s", status.url, exc, backoff)
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2, BACKOFF_S[1])

    def handle(self, topic: str, payload: bytes) -> None:
        """One message: queued for the writer, ignored, or counted invalid (never raises)."""
        status, counter = self.state.feeds, self.state.metrics.feed_messages
        status.received += 1
        received_s = time.time()
        try:
            data = owntracks.decode(payload)
            fix = owntracks.parse_location(data, owntracks.user_from_topic(topic))
            if fix is not None:
                fix = check_time(fix, received_s, "tst")
        except Rejected as exc:
            counter.labels(FEED, "invalid").inc()
            status.invalid_from(topic, str(exc))
            return
        if fix is None:
            counter.labels(FEED, "ignored").inc()
            return
        self._pending.append((fix, received_s, data))
        self._wake.set()

    async def _write(self) -> None:
        while True:
            await self._wake.wait()
            self._wake.clear()
            try:
                await self._flush()
            except Exception:  # the database went away: the next batch tries again
                log.exception("storing MQTT positions failed")
                await asyncio.sleep(0.5)

    async def _flush(self) -> None:
        batch, self._pending = self._pending, []
        if not batch:
            return
        try:
            await asyncio.to_thread(
                self.state.repo.positions.add_fixes, [(fix, at) for fix, at, _ in batch]
            )
        except BaseException:  # a failure, or the listener closing mid-write
            self._pending[:0] = batch  # kept for the next attempt, in order
            raise
        stored_s = time.time()
        self.state.feeds.stored += len(batch)
        self.state.metrics.feed_messages.labels(FEED, "stored").inc(len(batch))
        if self.observe is not None:
            for _, received_s, data in batch:
                self.observe(data, received_s, stored_s)


def _host(url: str) -> str:
    """The URL's host and port without the credentials (what /healthz shows)."""
    parts = urlsplit(url)
    return f"{parts.hostname}:{parts.port}" if parts.port else str(parts.hostname)


def _bytes(payload: Any) -> bytes:
    if isinstance(payload, bytes | bytearray):
        return bytes(payload)
    if isinstance(payload, str):
        return payload.encode()
    return str(payload).encode()
