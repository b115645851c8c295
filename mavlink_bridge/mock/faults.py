"""Fault injection for the mock autopilot's links.

Each direction of each link goes through a :class:`FaultyPipe`, which drops,
duplicates, reorders and delays whole MAVLink messages with the probabilities
of a :class:`FaultConfig`.  Reordering holds a message back until the next one
in the same direction has gone (or ``REORDER_FLUSH_S`` passed), so it swaps
neighbours without stalling a quiet link.
"""

from __future__ import annotations

import heapq
import itertools
import math
import random
from dataclasses import dataclass
from typing import Generic, TypeVar

from mavlink_bridge.errors import BridgeInputError

T = TypeVar("T")
REORDER_FLUSH_S = 0.05


@dataclass(frozen=True)
class FaultConfig:
    """Faults the mock injects.

    Attributes
    ----------
    drop, duplicate, reorder : float
        Probability per message, applied in each direction independently.
    delay_ms : float
        Extra latency of every message, milliseconds.
    error_ack : tuple of (int, int or None), optional
        ``(MAV_MISSION_RESULT, seq)``: answer the upload of item ``seq`` with
        that error (``seq`` None: answer MISSION_COUNT with it).  API only.
    silent_after_items : int, optional
        Go silent (send and answer nothing) once this many items of an upload
        have been received.  API only; ``MockAutopilot.resume()`` ends it.
    seed : int, optional
        Seed of the fault random generator (reproducible runs).
    """

    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    delay_ms: float = 0.0
    error_ack: tuple[int, int | None] | None = None
    silent_after_items: int | None = None
    seed: int | None = None

    def __post_init__(self) -> None:
        for name in ("drop", "duplicate", "reorder"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise BridgeInputError(name, f"must be a probability in [0, 1], got {value!r}")
        if not (math.isfinite(self.delay_ms) and self.delay_ms >= 0):
            raise BridgeInputError("delay_ms", f"must be >= 0, got {self.delay_ms!r}")

    @property
    def lossy(self) -> bool:
        """True if any per-message fault is enabled."""
        return bool(self.drop or self.duplicate or self.reorder or self.delay_ms)


@dataclass(frozen=True)
class Gust:
    """A push on the vehicle (a wind gust): ``velocity_mps`` [east, north] added to its motion.

    Applied while the vehicle is armed and airborne, for ``duration_s`` of
    vehicle time from ``start_s``, on top of whatever its position
    controller does: a gust faster than the vehicle can fly carries it along
    (``MockAutopilot.gust``; the way a test flies a fence breach on purpose).
    """

    velocity_mps: tuple[float, float]
    start_s: float
    duration_s: float

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in self.velocity_mps):
            raise BridgeInputError("velocity_mps", f"must be finite, got {self.velocity_mps!r}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise BridgeInputError("duration_s", f"must be > 0, got {self.duration_s!r}")

    def displacement_m(self, t0_s: float, dt_s: float) -> tuple[float, float]:
        """How far the gust carries the vehicle over [t0, t0 + dt] (vehicle seconds)."""
        overlap = min(t0_s + dt_s, self.start_s + self.duration_s) - max(t0_s, self.start_s)
        if overlap <= 0:
            return 0.0, 0.0
        return self.velocity_mps[0] * overlap, self.velocity_mps[1] * overlap

    def over(self, time_s: float) -> bool:
        """True once the gust has passed."""
        return time_s >= self.start_s + self.duration_s


class FaultyPipe(Generic[T]):
    """One direction of a link: messages in, (possibly) faulted messages out.

    Parameters
    ----------
    config : FaultConfig
    rng : random.Random
        Shared generator (seeded by the mock).
    """

    def __init__(self, config: FaultConfig, rng: random.Random) -> None:
        self.config = config
        self.rng = rng
        self._queue: list[tuple[float, int, T]] = []
        self._order = itertools.count()
        self._held: tuple[float, T] | None = None
        self.dropped = 0
        self.duplicated = 0
        self.reordered = 0

    def push(self, item: T, now: float) -> list[T]:
        """Offer ``item`` at time ``now``; return the items due now."""
        cfg = self.config
        if not cfg.lossy:
            return [item]
        copies = [] if self.rng.random() < cfg.drop else [item]
        self.dropped += 1 - len(copies)
        if copies and self.rng.random() < cfg.duplicate:
            copies.append(item)
            self.duplicated += 1
        due_at = now + cfg.delay_ms / 1000.0
        for copy in copies:
            if self._held is None and self.rng.random() < cfg.reorder:
                self._held = (now, copy)
                self.reordered += 1
                continue
            self._schedule(due_at, copy)
            if self._held is not None:
                self._schedule(due_at, self._held[1])
                self._held = None
        return self.due(now)

    def _schedule(self, at: float, item: T) -> None:
        heapq.heappush(self._queue, (at, next(self._order), item))

    def due(self, now: float) -> list[T]:
        """Return the items whose time has come (call this every tick)."""
        if self._held is not None and now - self._held[0] >= REORDER_FLUSH_S:
            self._schedule(now, self._held[1])
            self._held = None
        out: list[T] = []
        while self._queue and self._queue[0][0] <= now:
            out.append(heapq.heappop(self._queue)[2])
        return out
