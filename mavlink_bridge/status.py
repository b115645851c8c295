"""Vehicle progress: HEARTBEAT, MISSION_CURRENT, MISSION_ITEM_REACHED, positions, FENCE_STATUS.

:class:`StatusTracker` is fed every received message (with the local time)
and produces immutable :class:`VehicleStatus` snapshots.  Reached items are
stamped with the vehicle's own clock (``time_boot_ms`` of the latest position
report), so timing checks do not depend on how fast the link delivers.
"""

from __future__ import annotations

import threading
from dataclasses import asdict, dataclass, field
from typing import Any

from pymavlink import mavutil

from mavlink_bridge.codec import Message

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_GCS = 6
MAV_MODE_FLAG_SAFETY_ARMED = 128
_SYSTEM_STATUS = {
    0: "UNINIT",
    1: "BOOT",
    2: "CALIBRATING",
    3: "STANDBY",
    4: "ACTIVE",
    5: "CRITICAL",
    6: "EMERGENCY",
    7: "POWEROFF",
    8: "FLIGHT_TERMINATION",
}
MAV_STATE_BOOT = 1


@dataclass(frozen=True)
class Position:
    """Global position from GLOBAL_POSITION_INT."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt_m: float


@dataclass(frozen=True)
class VehicleStatus:
    """A snapshot of what the vehicle last reported.

    Attributes
    ----------
    heartbeat_age_s : float or None
        Seconds since the last autopilot HEARTBEAT (None: never heard).
    autopilot : str
        ``"ardupilot"``, ``"px4"``, ``"other"`` or ``"unknown"``.
    system_status : str
        ``MAV_STATE`` name, e.g. ``"BOOT"``, ``"STANDBY"``, ``"ACTIVE"``.
    armed : bool
    mode : str
        Flight mode name (``"GUIDED"``, ``"AUTO"``, ...).
    current_item : int or None
        Seq from MISSION_CURRENT.
    mission_total : int or None
        Item count from MISSION_CURRENT.
    reached_items : tuple of int
        Seqs from MISSION_ITEM_REACHED, in arrival order, without repeats.
    reached_at_s : dict
        Vehicle boot time (s) at which each reached seq was reported.
    position : Position or None
    time_boot_s : float or None
        Vehicle clock of the latest position report.
    status_texts : tuple of str
        The last few STATUSTEXT messages.
    home : Position or None
        The vehicle's home from HOME_POSITION (``relative_alt_m`` 0), None until reported.
    fence_breached : bool or None
        FENCE_STATUS ``breach_status`` (None: no FENCE_STATUS heard).
    fence_breach_count : int or None
        FENCE_STATUS ``breach_count``: breaches since boot.
    """

    heartbeat_age_s: float | None
    autopilot: str
    system_status: str
    armed: bool
    mode: str
    current_item: int | None
    mission_total: int | None
    reached_items: tuple[int, ...]
    reached_at_s: dict[int, float] = field(default_factory=dict)
    position: Position | None = None
    time_boot_s: float | None = None
    status_texts: tuple[str, ...] = ()
    fence_breached: bool | None = None
    fence_breach_count: int | None = None
    home: Position | None = None

    @property
    def flying_mission(self) -> bool:
        """Armed in a mission mode (ArduPilot ``AUTO``, PX4 ``MISSION``): a mission is flown."""
        return self.armed and (self.mode.upper().startswith("AUTO") or self.mode == "MISSION")

    @property
    def connected(self) -> bool:
        """A heartbeat arrived within the last 3 s."""
        return self.heartbeat_age_s is not None and self.heartbeat_age_s < 3.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict (reached_at_s keys become strings)."""
        out = asdict(self)
        out["reached_at_s"] = {str(k): v for k, v in self.reached_at_s.items()}
        out["connected"] = self.connected
        return out


class StatusTracker:
    """Accumulates telemetry from one target vehicle (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.target: tuple[int, int] | None = None
        self._heartbeat_t: float | None = None
        self._heartbeat: Message | None = None
        self._current: int | None = None
        self._total: int | None = None
        self._reached: dict[int, float] = {}
        self._position: Position | None = None
        self._time_boot_s: float | None = None
        self._texts: list[str] = []
        self.texts_received = 0  # STATUSTEXTs ever received (to find the new ones)
        self._fence: tuple[bool, int] | None = None
        self._home: Position | None = None

    def update(self, msg: Message, now: float) -> None:
        """Take in one received message."""
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        with self._lock:
            if kind == "HEARTBEAT":
                if msg.type == MAV_TYPE_GCS or msg.autopilot == MAV_AUTOPILOT_INVALID:
                    return
                if self.target is None:
                    self.target = src
                if src == self.target:
                    self._heartbeat, self._heartbeat_t = msg, now
                return
            if self.target is None or src[0] != self.target[0]:
                return
            if kind == "GLOBAL_POSITION_INT":
                self._position = Position(
                    msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0, msg.relative_alt / 1000.0
                )
                self._time_boot_s = msg.time_boot_ms / 1000.0
            elif kind == "MISSION_CURRENT":
                self._current, self._total = int(msg.seq), int(msg.total)
            elif kind == "MISSION_ITEM_REACHED":
                self._reached.setdefault(int(msg.seq), self._time_boot_s or 0.0)
            elif kind == "STATUSTEXT":
                self._texts = [*self._texts[-9:], str(msg.text)]
                self.texts_received += 1
            elif kind == "FENCE_STATUS":
                self._fence = (bool(msg.breach_status), int(msg.breach_count))
            elif kind == "HOME_POSITION":
                self._home = Position(
                    msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0, 0.0
                )

    def texts_since(self, count: int) -> list[str]:
        """The STATUSTEXTs received after the first ``count`` (at most the last 10)."""
        with self._lock:
            new = self.texts_received - count
            return list(self._texts[-new:]) if new > 0 else []

    def reset_progress(self) -> None:
        """Forget reached items (before starting a mission)."""
        with self._lock:
            self._reached = {}

    def booting(self) -> bool:
        """True while the last heartbeat says ``MAV_STATE_BOOT`` (or none came)."""
        with self._lock:
            return self._heartbeat is None or self._heartbeat.system_status == MAV_STATE_BOOT

    def snapshot(self, now: float) -> VehicleStatus:
        """Return the current :class:`VehicleStatus`."""
        with self._lock:
            hb = self._heartbeat
            if hb is None or self._heartbeat_t is None:
                autopilot, state, armed, mode, age = "unknown", "UNKNOWN", False, "UNKNOWN", None
            else:
                autopilot = {
                    MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot",
                    MAV_AUTOPILOT_PX4: "px4",
                }.get(hb.autopilot, "other")
                state = _SYSTEM_STATUS.get(hb.system_status, str(hb.system_status))
                armed = bool(hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
                mode = str(mavutil.mode_string_v10(hb))
                age = max(0.0, now - self._heartbeat_t)
            return VehicleStatus(
                heartbeat_age_s=age,
                autopilot=autopilot,
                system_status=state,
                armed=armed,
                mode=mode,
                current_item=self._current,
                mission_total=self._total,
                reached_items=tuple(self._reached),
                reached_at_s=dict(self._reached),
                position=self._position,
                time_boot_s=self._time_boot_s,
                status_texts=tuple(self._texts),
                fence_breached=None if self._fence is None else self._fence[0],
                fence_breach_count=None if self._fence is None else self._fence[1],
                home=self._home,
            )
