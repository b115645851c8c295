"""The mock autopilot's geofence check and its ``FENCE_STATUS``.

:class:`FenceMonitor` turns the stored fence items (``mission_type`` 1) into
a :class:`~mavlink_bridge.fence.geometry.FenceGeometry` in the vehicle's
east-north frame at home (pymap3d, as the vehicle simulation does) and
checks every piece of the flown path against
it: the straight chord between two consecutive position samples of the
vehicle clock (the autopilot samples every ``SIM_STEP_S`` = 10 ms of vehicle
time) must stay inside every inclusion polygon / circle and out of the
interior of every exclusion polygon / circle.  Touching a zone's edge is not a
breach.  Circles are checked exactly (distance to the centre), never as
polygons.  The check only runs while the vehicle is armed, as ArduPilot's
does.

Breaches are counted on each transition from inside to outside, with the
vehicle time of the latest one, and reported as ArduPilot does in
``FENCE_STATUS`` (``breach_type`` ``FENCE_BREACH_BOUNDARY``); the mock takes
no action on a breach (``breach_mitigation`` = ``FENCE_MITIGATE_NONE``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import pymap3d

from mavlink_bridge.codec import Message, mavlink
from mavlink_bridge.encoding import MissionItem, Origin
from mavlink_bridge.fence.geometry import FenceGeometry

FENCE_BREACH_NONE = 0
FENCE_BREACH_BOUNDARY = 3
FENCE_MITIGATE_NONE = 1


@dataclass(frozen=True)
class Breach:
    """One breach: when (vehicle clock) and where (east, north at home) it began."""

    time_s: float
    east_m: float
    north_m: float


class FenceMonitor:
    """Checks the vehicle's path against its stored fence.

    Parameters
    ----------
    home : Origin
        Origin of the vehicle's east-north frame.
    """

    def __init__(self, home: Origin) -> None:
        self.home = home
        self._geometry = FenceGeometry(())
        self.breached = False
        self.breach_count = 0
        self.breach_time_s = 0.0
        self.breaches: list[Breach] = []
        self.changed = False

    @property
    def active(self) -> bool:
        """True when a fence is stored."""
        return not self._geometry.empty

    def _enu(self, item: MissionItem) -> tuple[float, float]:
        east, north, _ = pymap3d.geodetic2enu(
            item.x / 1e7, item.y / 1e7, 0.0, self.home.lat_deg, self.home.lon_deg, 0.0
        )
        return float(east), float(north)

    def load(self, items: Sequence[MissionItem]) -> None:
        """Replace the fence with ``items`` (as the fence server committed them)."""
        self._geometry = FenceGeometry.from_items(items, self._enu)
        self.changed = True

    def outside(self, start_m: tuple[float, float], end_m: tuple[float, float]) -> bool:
        """True when the chord ``start_m`` -> ``end_m`` leaves the allowed region."""
        return self._geometry.outside(start_m, end_m)

    def update(
        self,
        start_m: tuple[float, float],
        end_m: tuple[float, float],
        time_s: float,
        armed: bool,
    ) -> None:
        """Check one chord of the flown path, ending at vehicle time ``time_s``."""
        if not self.active:
            return
        breached = armed and self.outside(start_m, end_m)
        if breached and not self.breached:
            self.breach_count += 1
            self.breach_time_s = time_s
            self.breaches.append(Breach(time_s, end_m[0], end_m[1]))
        if breached != self.breached:
            self.breached = breached
            self.changed = True

    def status_msg(self) -> Message:
        """``FENCE_STATUS`` as ArduPilot sends it."""
        self.changed = False
        return mavlink.MAVLink_fence_status_message(
            int(self.breached),
            min(self.breach_count, 0xFFFF),
            FENCE_BREACH_BOUNDARY if self.breach_count else FENCE_BREACH_NONE,
            int(self.breach_time_s * 1000) & 0xFFFFFFFF,
            FENCE_MITIGATE_NONE,
        )
