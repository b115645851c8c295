"""What this instance knows of its position feeds, for ``GET /healthz`` and the dashboard.

A leaf module (the MQTT listener writes it, the routes read it), so that neither needs
the other.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger("skycast.feeds")


#: The longest the fix writer holds off for a deadline being decided (s).
HOLD_MAX_S = 0.05


class DeadlineGate:
    """The wall deadlines being decided in this process, from their read to their commit.

    The MQTT fix writer holds off its next batch while one is (at most ``hold_max_s``):
    a deadline's few milliseconds of work then neither share the interpreter with the
    writer's parsing nor wait for SQLite's write lock behind its transaction.  The fixes
    the decision uses are those stored by its read, as without the gate; the messages
    that arrive meanwhile are stored right after it.
    """

    def __init__(self, hold_max_s: float = HOLD_MAX_S) -> None:
        self.hold_max_s = hold_max_s
        self._deciding = 0
        self._idle = threading.Condition()

    @contextmanager
    def deciding(self) -> Iterator[None]:
        with self._idle:
            self._deciding += 1
        try:
            yield
        finally:
            with self._idle:
                self._deciding -= 1
                self._idle.notify_all()

    def wait(self, max_s: float | None = None) -> None:
        """Return when no deadline is being decided, or after ``max_s`` (default: the
        gate's ``hold_max_s``)."""
        with self._idle:
            if self._deciding:
                limit = self.hold_max_s if max_s is None else max_s
                self._idle.wait_for(lambda: self._deciding == 0, limit)


@dataclass
class FeedStatus:
    """The MQTT feed's state and the sources already logged for an invalid message.

    ``mqtt`` is ``disabled`` (no ``SKYCAST_MQTT_URL``), ``connecting``, ``connected`` or
    ``reconnecting`` (the broker went away; retried with backoff).
    """

    mqtt: str = "disabled"
    url: str | None = None
    topics: list[str] = field(default_factory=list)
    since_s: float = field(default_factory=time.time)
    last_error: str | None = None
    reconnects: int = 0
    received: int = 0
    stored: int = 0
    invalid: int = 0
    #: issue 23: the wall deadlines being decided here (the fix writer holds off)
    gate: DeadlineGate = field(default_factory=DeadlineGate)
    _logged: set[str] = field(default_factory=set)

    def set(self, state: str, error: str | None = None) -> None:
        if state != self.mqtt:
            self.mqtt, self.since_s = state, time.time()
        if error is not None:
            self.last_error = error

    def invalid_from(self, source: str, reason: str) -> None:
        """Count an invalid message; log it the first time ``source`` sends one."""
        self.invalid += 1
        if source not in self._logged and len(self._logged) < 10_000:
            self._logged.add(source)
            log.warning(
                "invalid position message from %s: %s (logged once per source)", source, reason
            )

    def as_json(self) -> dict[str, Any]:
        return {
            "mqtt": self.mqtt,
            "url": self.url,
            "topics": self.topics,
            "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(self.since_s)),
            "last_error": self.last_error,
            "reconnects": self.reconnects,
            "received": self.received,
            "stored": self.stored,
            "invalid": self.invalid,
        }
