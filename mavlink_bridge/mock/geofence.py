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
``FENCE_STATUS`` (``breach_type`` ``FENCE_BREACH_BOUNDARY``).

Acting on a breach (:meth:`FenceMonitor.response`): only once the fence is
*enabled* (ArduPilot: ``FENCE_ENABLE`` 1, set by the parameter or by
``MAV_CMD_DO_FENCE_ENABLE``; PX4: whenever a fence is stored) and, on
ArduPilot, with the polygon fence type (``FENCE_TYPE`` bit 4: the uploaded
inclusion / exclusion polygons and circles) configured.  The vehicle then
does what ArduCopter does for its ``FENCE_ACTION`` (AC_Fence ``Action``):
0 report only, 1 RTL (ArduCopter lands where RTL is impossible), 2 LAND,
3 SmartRTL (the mock has no SmartRTL path: RTL, ArduCopter's own
fallback), 4 BRAKE, 5 SmartRTL or LAND (the mock: LAND); PX4's
``GF_ACTION``: 0 none, 1 warning, 2 Hold, 3 Return, 4 terminate (the mock:
Land), 5 Land.  A breach that is acted on is reported with
``breach_mitigation`` ``FENCE_MITIGATE_ENABLED`` and the STATUSTEXT
"Polygon fence breached" (ArduCopter's ``print_fence_message``); otherwise
``FENCE_MITIGATE_NONE``.  Until the fence is enabled breaches are still
counted (reported, never acted on): the real vehicle does not even check.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import pymap3d

from mavlink_bridge.codec import Message, mavlink
from mavlink_bridge.encoding import MissionItem, Origin
from mavlink_bridge.fence.geometry import FenceGeometry
from mavlink_bridge.mock.params import ParamTable

FENCE_BREACH_NONE = 0
FENCE_BREACH_BOUNDARY = 3
FENCE_MITIGATE_NONE = 1
FENCE_MITIGATE_ENABLED = 2
AC_FENCE_TYPE_POLYGON = 4
# FENCE_ACTION -> the mode ArduCopter switches to (0: report only).
ARDUPILOT_ACTION_MODES = {1: "RTL", 2: "LAND", 3: "RTL", 4: "BRAKE", 5: "LAND"}
# GF_ACTION -> PX4's mode (0 none, 1 warning only).
PX4_ACTION_MODES = {2: "AUTO.LOITER", 3: "AUTO.RTL", 4: "AUTO.LAND", 5: "AUTO.LAND"}
BREACH_TEXT = "Polygon fence breached"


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
        self.fresh = False  # a new breach since the last response()
        self.mitigated = False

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
            self.fresh = True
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
            FENCE_MITIGATE_ENABLED if self.mitigated else FENCE_MITIGATE_NONE,
        )

    def response(self, flavor: str, params: ParamTable) -> str | None:
        """The mode the vehicle switches to for a breach that began since the last call.

        None: no new breach, the fence is not enabled, or its action only reports.
        """
        if not self.fresh:
            return None
        self.fresh = False
        if flavor == "px4":
            action = int(params.get("GF_ACTION") or 0)
            mode = PX4_ACTION_MODES.get(action)
        else:
            enabled = int(params.get("FENCE_ENABLE") or 0) == 1
            polygon = int(params.get("FENCE_TYPE") or 0) & AC_FENCE_TYPE_POLYGON
            action = int(params.get("FENCE_ACTION") or 0)
            mode = ARDUPILOT_ACTION_MODES.get(action) if enabled and polygon else None
        if mode is not None:
            self.mitigated = True
            self.changed = True
        return mode


MAV_CMD_DO_FENCE_ENABLE = 207
MAV_RESULT_ACCEPTED, MAV_RESULT_UNSUPPORTED = 0, 3


def fence_enable_command(flavor: str, params: ParamTable, msg: Message) -> list[Message]:
    """``MAV_CMD_DO_FENCE_ENABLE``: param1 1 enables, 0 disables, 2 disables the floor only.

    ArduCopter (up to 4.5, whose ``AC_Fence::enable`` sets the in-memory
    ``FENCE_ENABLE``; later versions keep a separate mask and leave the
    parameter as stored) sets ``FENCE_ENABLE``, so that a read-back shows it.
    PX4 has no such command: ``MAV_RESULT_UNSUPPORTED``.
    """
    command = int(msg.command)
    if flavor == "px4":
        return [mavlink.MAVLink_command_ack_message(command, MAV_RESULT_UNSUPPORTED)]
    value = round(float(msg.param1))
    if value in (0, 1):
        params.set("FENCE_ENABLE", float(value))
    return [mavlink.MAVLink_command_ack_message(command, MAV_RESULT_ACCEPTED)]
