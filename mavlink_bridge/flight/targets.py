"""The targets of a live flight: their records, their speed and the checks they pass.

:class:`Target` is one row of ``targets`` in ``GET .../flight`` (and of the
controller's snapshot); :func:`required_speed_mps` is the speed a target is
flown at; :func:`reach_check` is the check every target passes before it is
sent (the service may add its own, e.g. the airspace).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

from mavlink_bridge.errors import BridgeInputError
from mavlink_bridge.flight.settings import FlightSettings

__all__ = ["Target", "iso", "point", "reach_check", "required_speed_mps"]


@dataclass
class Target:
    """What happened to one slot's target (a row of ``targets`` in the view)."""

    slot: int
    target_m: tuple[float, float]
    decided_at: float
    sent_at: float | None = None
    reached_at: float | None = None
    scheduled_at: float | None = None
    miss_m: float | None = None
    speed_mps: float | None = None
    lat_e7: int = 0
    lon_e7: int = 0
    echoed: bool = False
    _row: tuple[tuple[Any, ...], dict[str, Any]] | None = field(
        default=None, repr=False, compare=False
    )
    _touched: set[int] | None = field(default=None, repr=False, compare=False)

    def __setattr__(self, name: str, value: Any) -> None:
        # A change to what the row or the snapshot show is noted in the controller's set
        # (:meth:`track`): a save then stores only the slots that changed.
        object.__setattr__(self, name, value)
        if name in _RECORDED:
            touched = self.__dict__.get("_touched")
            if touched is not None:
                touched.add(self.slot)

    def track(self, touched: set[int]) -> None:
        """Note this slot in ``touched`` now and at every later change of its record."""
        object.__setattr__(self, "_touched", touched)
        touched.add(self.slot)

    def row(self) -> dict[str, Any]:
        """The row of ``targets`` in ``GET .../flight`` (a new dict at every call)."""
        # Formatted once per change: the view is built under the flight's lock,
        # with every target of a long session in it.
        key = (self.slot, self.target_m, self.sent_at, self.reached_at, self.scheduled_at,
               self.miss_m)  # fmt: skip
        if self._row is None or self._row[0] != key:
            late = (
                None
                if self.reached_at is None or self.scheduled_at is None
                else round(self.reached_at - self.scheduled_at, 3)
            )
            fresh: dict[str, Any] = {
                "slot": self.slot,
                "target_m": [self.target_m[0], self.target_m[1]],
                "sent_at": iso(self.sent_at),
                "reached_at": iso(self.reached_at),
                "scheduled_at": iso(self.scheduled_at),
                "late_s": late,
                "miss_m": None if self.miss_m is None else round(self.miss_m, 3),
            }
            self._row = (key, fresh)
        row = self._row[1]
        return {**row, "target_m": list(row["target_m"])}

    def snapshot(self) -> dict[str, Any]:
        """This record as JSON-able data (:meth:`FlightController.snapshot`)."""
        return {
            "slot": self.slot,
            "target_m": list(self.target_m),
            "decided_at": self.decided_at,
            "sent_at": self.sent_at,
            "reached_at": self.reached_at,
            "scheduled_at": self.scheduled_at,
            "miss_m": self.miss_m,
            "speed_mps": self.speed_mps,
            "lat_e7": self.lat_e7,
            "lon_e7": self.lon_e7,
        }

    @classmethod
    def from_snapshot(cls, row: dict[str, Any]) -> Target:
        """The record :meth:`snapshot` gave (a restored target counts as echoed)."""
        return cls(
            row["slot"],
            (row["target_m"][0], row["target_m"][1]),
            row["decided_at"],
            row["sent_at"],
            row["reached_at"],
            row["scheduled_at"],
            row["miss_m"],
            row["speed_mps"],
            row["lat_e7"],
            row["lon_e7"],
            echoed=True,
        )


#: The fields :meth:`Target.row` and :meth:`Target.snapshot` show.
_RECORDED = frozenset(
    {"slot", "target_m", "decided_at", "sent_at", "reached_at", "scheduled_at", "miss_m",
     "speed_mps", "lat_e7", "lon_e7"}
)  # fmt: skip


def iso(t: float | None) -> str | None:
    """Wall seconds -> ISO 8601 UTC with milliseconds (``...Z``), None stays None."""
    if t is None:
        return None
    return datetime.fromtimestamp(t, UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def required_speed_mps(
    distance_m: float,
    time_s: float,
    acceleration_mps2: float,
    max_speed_mps: float,
    *,
    along_mps: float = 0.0,
    across_mps: float = 0.0,
) -> float:
    """Speed v that flies ``distance_m`` to a standstill at the target in ``time_s``.

    A vehicle that accelerates and brakes at a and cruises at v needs
    d/v + v/a from a standstill; the smaller root of v^2 - a T v + a d = 0 is
    returned, capped at ``max_speed_mps``.  A vehicle already moving at u
    towards the target (``along_mps``, < 0 away from it) needs
    v/a - u/a + (d + u^2/(2a))/v, whose smaller root is taken the same way
    (and, when it is below u, the speed it must slow down to); its sideways
    speed (``across_mps``) is taken to cost |w|/a first (the vehicle's
    acceleration is shared, so this errs towards a faster, earlier arrival).
    When no v makes it in time, the fastest useful speed sqrt(a d + u^2/2)
    (a triangle profile), capped, is returned.

    .. math:: v = \\frac{aT + u - \\sqrt{(aT + u)^2 - 4ad - 2u^2}}{2}
    """
    a, d = acceleration_mps2, max(distance_m, 0.0)
    u = min(along_mps, max_speed_mps)
    t = time_s - abs(across_mps) / a
    b = a * t + u
    disc = b * b - 4.0 * a * d - 2.0 * u * u
    if t > 0 and disc >= 0:
        v = (b - math.sqrt(disc)) / 2.0
        if v < u:  # faster than needed already: slow down to v on the way
            cruise_m = d - u * u / (2.0 * a)
            v = cruise_m / (t - u / a) if cruise_m > 0 and t > u / a else u
    else:
        v = math.sqrt(max(a * d + u * u / 2.0, 0.0))
    return min(v, max_speed_mps)


def reach_check(
    settings: FlightSettings,
    decisions: dict[int, tuple[float, float]],
    start_enu_m: tuple[float, float],
    slot: int,
    target_m: tuple[float, float],
) -> tuple[str | None, tuple[float, float]]:
    """Whether slot ``slot``'s target is within reach of the previous decision.

    Reach: ``max_speed_mps`` * ``slot_duration_s`` per slot since the
    previous decided slot (q[0] before slot 1), plus the acceptance radius.

    Returns
    -------
    (reason or None, the previous decided point)
    """
    s = settings
    known = [n for n in decisions if n < slot]
    prev_slot = max(known, default=0)
    prev_m = decisions[prev_slot] if prev_slot else start_enu_m
    gap = slot - prev_slot
    limit = s.max_speed_mps * s.slot_duration_s * gap + s.acceptance_radius_m
    leg = math.dist(prev_m, target_m)
    if leg > limit + 1e-9:
        return (
            f"slot {slot} target {list(target_m)} is {leg:.2f} m from slot {prev_slot}'s,"
            f" more than max_speed_mps * slot_duration_s (+ acceptance radius) = {limit:.2f} m"
        ), prev_m
    return None, prev_m


def point(value: Any, name: str) -> tuple[float, float]:
    """``value`` as a finite (east, north) pair in metres.

    Raises
    ------
    BridgeInputError
        Anything else (named ``name``).
    """
    if (
        not isinstance(value, (tuple, list))
        or len(value) != 2
        or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in value
        )
    ):
        raise BridgeInputError(
            name, f"must be a finite [east, north] pair in metres, got {value!r}"
        )
    return float(value[0]), float(value[1])
