"""What this instance knows of its position feeds, for ``GET /healthz`` and the dashboard.

A leaf module (the MQTT listener writes it, the routes read it), so that neither needs
the other.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger("skycast.feeds")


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
