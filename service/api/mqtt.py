"""The OwnTracks MQTT feed (issue 23): subscribe, parse, store; reconnect when the broker
goes away.  A thin driver around :mod:`service.feeds.owntracks`.

With ``SKYCAST_MQTT_URL`` set, each replica subscribes to ``SKYCAST_MQTT_TOPICS`` (default
``owntracks/+/+``; every replica storing the same fix is harmless: the latest fix is
replaced only by one that is not older).  The listener runs on an event loop of its own,
in a thread of its own (the service's loop, its deadlines and requests never delay a
message), and only receives; a writer thread (:class:`FixWriter`) parses and stores
``_type: "location"`` messages in batches (what arrived while the previous batch was
written, in arrival order), other types are ignored; an
undecodable or invalid message is counted (``skycast_feed_messages_total{feed=
"owntracks_mqtt", outcome="invalid"}``) and logged once per topic, and never stops the
listener.  When the broker goes away the state (``GET /healthz``) says ``reconnecting``
and the listener retries with a doubling backoff (0.2 s to 10 s); sessions meanwhile see
their users go stale.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any
from urllib.parse import unquote, urlsplit

import aiomqtt
from paho.mqtt import client as mqtt_client

from service.api.deps import AppState
from service.api.positions import check_time
from service.feeds import Fix, Rejected, owntracks

log = logging.getLogger("skycast.mqtt")

FEED = "owntracks_mqtt"
#: The subscriptions' QoS.
SUBSCRIBE_QOS = 1
BACKOFF_S = (0.2, 10.0)
#: The writer lingers this long after the first message of an idle spell (s) ...
FLUSH_S = 0.005
#: ... and writes at most this many messages per transaction.
BATCH_MAX = 2000
#: At most this many received messages wait for the writer; the listener then waits for
#: room (the socket is not read: the broker holds the messages), counted in
#: ``skycast_feed_queue_full_seconds_total``.
QUEUE_MAX = 50_000
#: A failed write is retried after this long (s), until it succeeds; once the feed is
#: closing, at most this many times.
RETRY_S = 0.5
CLOSING_ATTEMPTS = 5


@dataclass(frozen=True)
class Batch:
    """One stored batch, for benchmarks: its messages ``(payload, received_s)`` and when
    it was taken off the queue, parsed, and committed (UNIX s)."""

    messages: list[tuple[dict[str, Any], float]]
    taken_s: float
    parsed_s: float
    stored_s: float


#: ``observe(batch)`` for each stored batch (benchmarks; called in the writer's thread).
Observer = Callable[[Batch], None]
#: A received message: topic, payload, arrival (UNIX s).
Received = tuple[str, bytes, float]
#: A parsed one: the fix, its arrival, the decoded payload.
Parsed = tuple[Fix, float, dict[str, Any]]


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
    """The subscriber (an event loop in a thread of its own) and its writer (another).

    The listener's loop only receives: each message aiomqtt reads is handed over as it is
    read (its ``queue_type`` hook, no task or ``await`` per message) to the
    :class:`FixWriter`, which parses and stores them in batches.  Neither runs on the
    service's loop, so a deadline's decision or a burst of requests there never holds a
    message back (only the interpreter's lock is shared, given up every few ms).
    """

    def __init__(
        self,
        state: AppState,
        url: str,
        topics: list[str],
        observe: Observer | None = None,
        *,
        flush_s: float = FLUSH_S,
        batch_max: int = BATCH_MAX,
        queue_max: int = QUEUE_MAX,
    ) -> None:
        self.state = state
        self.url = url
        self.topics = topics
        self.writer = FixWriter(state, flush_s=flush_s, batch_max=batch_max, queue_max=queue_max)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Task[None] | None = None
        self._started = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="mqtt-listen", daemon=True)
        status = state.feeds
        status.url, status.topics = urlsplit(url)._replace(netloc=_host(url)).geturl(), topics
        status.set("connecting")
        self.observe = observe

    @property
    def observe(self) -> Observer | None:
        return self.writer.observe

    @observe.setter
    def observe(self, value: Observer | None) -> None:
        self.writer.observe = value

    def start(self) -> MqttFeed:
        self.writer.start()
        self._thread.start()
        self._started.wait(10.0)
        return self

    async def close(self) -> None:
        loop, task = self._loop, self._task
        if loop is not None and task is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # its loop stopped meanwhile
                loop.call_soon_threadsafe(task.cancel)
        await asyncio.to_thread(self._thread.join, 30.0)
        await asyncio.to_thread(self.writer.close)  # what was received is stored first

    def _serve(self) -> None:
        """The listener thread: its own loop, until :meth:`close` cancels the listener."""
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            self._task = loop.create_task(self._listen(), name="mqtt-listen")
            self._started.set()
            with contextlib.suppress(asyncio.CancelledError):
                loop.run_until_complete(self._task)
        finally:
            self._started.set()
            loop.run_until_complete(loop.shutdown_asyncgens())
            loop.run_until_complete(loop.shutdown_default_executor())
            loop.close()

    async def _listen(self) -> None:
        status = self.state.feeds
        backoff = BACKOFF_S[0]
        identifier = f"skycast-{uuid.uuid4().hex[:12]}"
        inbox = _inbox(self.handle)
        while True:
            try:
                async with aiomqtt.Client(
                    **broker(self.url),
                    identifier=identifier,
                    keepalive=10,
                    timeout=5,
                    queue_type=inbox,
                ) as client:
                    for topic in self.topics:
                        await client.subscribe(topic, qos=SUBSCRIBE_QOS)
                    if SUBSCRIBE_QOS > 0:
                        _acknowledge_at_once(client)
                    status.set("connected")
                    backoff = BACKOFF_S[0]
                    # The messages never reach aiomqtt's queue (the inbox hands them to
                    # the writer); iterating only waits for the disconnection.
                    async for _ in client.messages:
                        pass
            except aiomqtt.MqttError as exc:
                status.set("reconnecting", f"{type(exc).__name__}: {exc}")
                status.reconnects += 1
                log.warning("MQTT broker %s: %s; retrying in %.1f s", status.url, exc, backoff)
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2, BACKOFF_S[1])

    def handle(self, topic: str, payload: bytes) -> None:
        """One received message, queued for the writer as it is (never raises)."""
        self.state.feeds.received += 1
        self.writer.put(topic, payload, time.time())


class FixWriter:
    """Parses and stores received messages in batches, in a thread of its own.

    A batch is what arrived during the previous write, plus ``flush_s`` of lingering after
    the first message of an idle spell, at most ``batch_max`` messages: one transaction
    (history insert and latest-fix upsert, :meth:`PositionStore.add_fixes`).  Batches are
    written one after the other in arrival order, and a failed one (the database went
    away) is retried before any later message, so no user's fixes are lost or reordered.
    """

    def __init__(
        self, state: AppState, *, flush_s: float, batch_max: int, queue_max: int = QUEUE_MAX
    ) -> None:
        self.state = state
        self.flush_s = flush_s
        self.batch_max = batch_max
        self.queue_max = max(queue_max, batch_max)
        self.observe: Observer | None = None
        self.batches = 0
        self._pending: collections.deque[Received] = collections.deque()
        lock = threading.Lock()
        self._ready = threading.Condition(lock)  # messages pending (the writer waits)
        self._room = threading.Condition(lock)  # room in the queue (the listener waits)
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name="mqtt-writer", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def put(self, topic: str, payload: bytes, received_s: float) -> None:
        """A received message (any thread; the loop's in the service)."""
        with self._ready:
            if len(self._pending) >= self.queue_max and not self._stopping:
                self._wait_for_room()
            self._pending.append((topic, payload, received_s))
            if len(self._pending) == 1 or len(self._pending) >= self.batch_max:
                self._ready.notify()

    def _wait_for_room(self) -> None:
        """Block the listener (the lock held) until the writer has room; counted."""
        started = time.monotonic()
        while len(self._pending) >= self.queue_max and not self._stopping:
            self._room.wait(1.0)
        self.state.metrics.feed_queue_full_seconds.inc(time.monotonic() - started)

    def close(self, timeout_s: float = 30.0) -> None:
        """Store what is pending, then stop the thread (blocking)."""
        with self._ready:
            self._stopping = True
            self._ready.notify()
            self._room.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        else:  # never started: store here
            self._drain()

    def _run(self) -> None:
        idle = True  # the previous write left nothing pending
        while True:
            with self._ready:
                while not self._pending and not self._stopping:
                    self._ready.wait()
                if not self._pending:
                    return
                linger = idle and len(self._pending) < self.batch_max and not self._stopping
            if linger and self.flush_s > 0:
                time.sleep(self.flush_s)  # gather the messages of the next few ms
            idle = not self._write_one()

    def _drain(self) -> None:
        while self._write_one():
            pass

    def _write_one(self) -> bool:
        """Parse and store the oldest batch pending; whether more is pending after it."""
        self.state.feeds.gate.wait()  # a wall deadline being decided goes first
        with self._ready:
            count = min(len(self._pending), self.batch_max)
            batch = [self._pending.popleft() for _ in range(count)]
            self._room.notify()
        if batch:
            taken_s = time.time()
            self._store(self.parse(batch), batch[0][2], taken_s)
        with self._ready:
            self.state.metrics.feed_queue.set(len(self._pending))
            return bool(self._pending)

    def parse(self, batch: list[Received]) -> list[Parsed]:
        """The location fixes of ``batch``; the others counted (ignored or invalid)."""
        status, counter = self.state.feeds, self.state.metrics.feed_messages
        fixes: list[Parsed] = []
        ignored = 0
        for topic, payload, received_s in batch:
            try:
                data = owntracks.decode(payload)
                fix = owntracks.parse_location(data, owntracks.user_from_topic(topic))
                if fix is not None:
                    fix = check_time(fix, received_s, "tst")
            except Rejected as exc:
                counter.labels(FEED, "invalid").inc()
                status.invalid_from(topic, str(exc))
                continue
            if fix is None:
                ignored += 1
                continue
            fixes.append((fix, received_s, data))
        if ignored:
            counter.labels(FEED, "ignored").inc(ignored)
        return fixes

    def _store(self, fixes: list[Parsed], oldest_s: float, taken_s: float) -> None:
        parsed_s = time.time()
        pairs = [(fix, at) for fix, at, _ in fixes]
        attempts = 0
        while pairs:
            try:
                self.state.repo.positions.add_fixes(pairs)
                break
            except Exception:  # the database went away: this batch again, before any other
                attempts += 1
                log.exception("storing %d MQTT positions failed (attempt %d)", len(pairs), attempts)
                with self._ready:
                    if self._stopping and attempts >= CLOSING_ATTEMPTS:
                        log.error("closing: %d MQTT positions not stored", len(pairs))
                        return
                time.sleep(RETRY_S)
        stored_s = time.time()
        self.batches += 1
        self.state.feeds.stored += len(fixes)
        metrics = self.state.metrics
        metrics.feed_messages.labels(FEED, "stored").inc(len(fixes))
        metrics.feed_store_seconds.observe(max(0.0, stored_s - oldest_s))
        if self.observe is not None:
            messages = [(data, received_s) for _, received_s, data in fixes]
            self.observe(Batch(messages, taken_s, parsed_s, stored_s))


def _acknowledge_at_once(client: aiomqtt.Client) -> None:
    """Send each QoS 1 acknowledgement as it is made, from the loop's own read callback.

    aiomqtt has paho ask the loop to watch the socket for writing for every PUBACK
    (a thread-safe wake-up, two ``epoll_ctl`` and a loop pass each: a third of the
    listener's time at 1,000 messages a second).  Once connected every paho call is on
    the loop's thread, so the acknowledgement is written there and then; only when the
    socket would block is aiomqtt's way (wait until writable) taken.

    The one use of aiomqtt's private ``Client._client`` (its paho client), kept here: aiomqtt
    offers no public way to it (2.5.1, the locked version; its maintainers decline to expose
    the paho client, empicano/aiomqtt issue 191, since changing its callbacks can break
    aiomqtt) and no option for how acknowledgements are written.  Should a later aiomqtt
    rename it, this is skipped (the ``isinstance`` check) and only the speed-up is lost:
    aiomqtt's own write path still acknowledges every message.
    """
    paho = getattr(client, "_client", None)  # private: see above
    if not isinstance(paho, mqtt_client.Client):
        return
    wait_writable = paho.on_socket_register_write
    if wait_writable is None:
        return

    def write_now(c: mqtt_client.Client, userdata: Any, sock: Any) -> None:
        c.loop_write()
        if c.want_write():  # the socket's buffer is full: write when it drains
            wait_writable(c, userdata, sock)

    paho.on_socket_register_write = write_now


def _inbox(take: Callable[[str, bytes], None]) -> Any:
    """aiomqtt's ``queue_type``: a queue whose ``put_nowait`` hands the message to ``take``."""

    class Inbox(asyncio.Queue):  # type: ignore[type-arg]
        def put_nowait(self, item: Any) -> None:
            take(str(item.topic), _bytes(item.payload))

    return Inbox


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
