"""The vehicle's guided limits, read before take-off with PARAM_REQUEST_READ (sans-IO).

:class:`LimitsReader` asks the vehicle for its speed, acceleration, jerk and
lean-angle limits by name, in every spelling the autopilot may use, and
collects the PARAM_VALUE answers (a name the vehicle does not have gets no
answer: ArduPilot stays silent).  It never touches a socket or reads a clock:
:meth:`~LimitsReader.start` and :meth:`~LimitsReader.poll` return the
requests to send, :meth:`~LimitsReader.receive` takes the answers, and
``now`` is passed in.  The read ends when every limit (and, on ArduPilot,
GUID_OPTIONS) has an answer, or after ``timeout_s`` (one re-send of the
unanswered names half-way), whichever comes first.

Names tried (value as read -> SI):

=================  ==========================  =============================  ==================
limit              ArduCopter <= 4.6           ArduCopter 4.7+                PX4
=================  ==========================  =============================  ==================
max_speed_mps      WPNAV_SPEED (cm/s)          WP_SPD (m/s)                   MPC_XY_VEL_MAX
max_accel_mps2     WPNAV_ACCEL (cm/s^2)        WP_ACC (m/s^2)                 MPC_ACC_HOR
max_jerk_mps3      PSC_JERK_XY (m/s^3)         PSC_NE_JERK or PSC_JERK_NE     MPC_JERK_AUTO
max_angle_deg      ANGLE_MAX (centidegrees)    ATC_ANGLE_MAX (degrees)        MPC_TILTMAX_AIR
=================  ==========================  =============================  ==================

plus GUID_OPTIONS on ArduPilot (bit 6, 64: guided position targets flown by
waypoint navigation, which stops at every target).  :func:`refusal` says why
a flight must not start with these limits.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from mavlink_bridge.codec import Message, mavlink

__all__ = [
    "GUID_OPTIONS",
    "GUID_OPTIONS_WPNAV_POSITION",
    "LIMITS_TIMEOUT_S",
    "LimitsCheck",
    "LimitsReader",
    "VehicleLimits",
    "refusal",
]

LIMITS_TIMEOUT_S = 3.0  # wall seconds for the whole read
GUID_OPTIONS = "GUID_OPTIONS"
GUID_OPTIONS_WPNAV_POSITION = 64  # bit 6: "WPNavUsedForPosControl"
QUANTITIES = ("max_speed_mps", "max_accel_mps2", "max_jerk_mps3", "max_angle_deg")
# (name, quantity, SI per unit as read); the first name answering in this order wins.
ARDUPILOT_NAMES: tuple[tuple[str, str, float], ...] = (
    ("WP_SPD", "max_speed_mps", 1.0),
    ("WPNAV_SPEED", "max_speed_mps", 0.01),
    ("WP_ACC", "max_accel_mps2", 1.0),
    ("WPNAV_ACCEL", "max_accel_mps2", 0.01),
    ("PSC_NE_JERK", "max_jerk_mps3", 1.0),
    ("PSC_JERK_NE", "max_jerk_mps3", 1.0),
    ("PSC_JERK_XY", "max_jerk_mps3", 1.0),
    ("ATC_ANGLE_MAX", "max_angle_deg", 1.0),
    ("ANGLE_MAX", "max_angle_deg", 0.01),
)
PX4_NAMES: tuple[tuple[str, str, float], ...] = (
    ("MPC_XY_VEL_MAX", "max_speed_mps", 1.0),
    ("MPC_ACC_HOR", "max_accel_mps2", 1.0),
    ("MPC_JERK_AUTO", "max_jerk_mps3", 1.0),
    ("MPC_TILTMAX_AIR", "max_angle_deg", 1.0),
)
INTEGER_TYPES = frozenset(range(1, 9))  # MAV_PARAM_TYPE_UINT8 .. INT64
# Checked against the limits before take-off: (limits) -> a reason to refuse, or None.
LimitsCheck = Callable[["VehicleLimits"], "str | None"]


@dataclass(frozen=True)
class VehicleLimits:
    """What the vehicle answered, in SI units (None: not answered)."""

    max_speed_mps: float | None = None
    max_accel_mps2: float | None = None
    max_jerk_mps3: float | None = None
    max_angle_deg: float | None = None
    parameters: dict[str, float | int] = field(default_factory=dict)

    @property
    def guid_options(self) -> int | None:
        """GUID_OPTIONS as read (None: not answered, e.g. PX4)."""
        value = self.parameters.get(GUID_OPTIONS)
        return None if value is None else int(value)

    def view(self) -> dict[str, Any]:
        """The flight view's ``vehicle_limits``."""
        return {
            **{q: getattr(self, q) for q in QUANTITIES},
            "parameters": dict(self.parameters),
        }

    @classmethod
    def from_view(cls, view: dict[str, Any]) -> VehicleLimits:
        """Back from :meth:`view` (a snapshot)."""
        return cls(**{q: view.get(q) for q in QUANTITIES}, parameters=dict(view["parameters"]))


def refusal(
    limits: VehicleLimits, max_speed_mps: float, max_accel_mps2: float | None = None
) -> str | None:
    """Why a plan flying at ``max_speed_mps`` (and ``max_accel_mps2``) must not start, or None.

    Refused: a plan speed above the vehicle's speed limit, a plan
    acceleration above the vehicle's, or GUID_OPTIONS bit 6 set (the vehicle
    would fly every guided target by waypoint navigation and stop at each).
    A limit the vehicle did not answer is not checked.
    """
    options = limits.guid_options
    if options is not None and options & GUID_OPTIONS_WPNAV_POSITION:
        return (
            f"vehicle has GUID_OPTIONS {options} (bit 6, 64: guided targets flown by "
            "waypoint navigation, which stops at every target); clear bit 6 to fly this plan"
        )
    names = ", ".join(limits.parameters) or "none"
    v = limits.max_speed_mps
    if v is not None and max_speed_mps > v + 1e-9:
        return (
            f"the plan's uav.max_speed_mps {max_speed_mps:g} exceeds the vehicle's speed "
            f"limit {v:g} m/s (parameters read: {names})"
        )
    a = limits.max_accel_mps2
    if max_accel_mps2 is not None and a is not None and max_accel_mps2 > a + 1e-9:
        return (
            f"the plan's uav.max_accel_mps2 {max_accel_mps2:g} exceeds the vehicle's "
            f"acceleration limit {a:g} m/s^2 (parameters read: {names})"
        )
    return None


class LimitsReader:
    """Read the vehicle's limits by name (sans-IO).

    Parameters
    ----------
    timeout_s : float
        Wall seconds from :meth:`start` after which the read ends with what
        was answered (the unanswered names are asked once more half-way).
    """

    def __init__(self, timeout_s: float = LIMITS_TIMEOUT_S) -> None:
        self.timeout_s = timeout_s
        self.started_at: float | None = None
        self.done = False
        self._names: tuple[tuple[str, str, float], ...] = ()
        self._wanted: set[str] = set()  # GUID_OPTIONS and the quantities still open
        self._answers: dict[str, float | int] = {}
        self._resent = False
        self._ask_guid = False
        self._target = (1, 1)
        self._limits: VehicleLimits | None = None

    @property
    def started(self) -> bool:
        """:meth:`start` was called (or the limits were restored)."""
        return self.started_at is not None or self.done

    def start(
        self, autopilot: str, target_system: int, target_component: int, now: float
    ) -> list[Message]:
        """Begin the read: one PARAM_REQUEST_READ per name (idempotent)."""
        if self.started:
            return []
        self.started_at = now
        self._target = (target_system, target_component)
        self._names = PX4_NAMES if autopilot == "px4" else ARDUPILOT_NAMES
        self._ask_guid = autopilot != "px4"
        self._wanted = set(QUANTITIES) | ({GUID_OPTIONS} if self._ask_guid else set())
        return self._requests()

    def _all_names(self) -> list[str]:
        names = [row[0] for row in self._names]
        return names + ([GUID_OPTIONS] if self._ask_guid else [])

    def _requests(self) -> list[Message]:
        system, component = self._target
        return [
            mavlink.MAVLink_param_request_read_message(system, component, name.encode(), -1)
            for name in self._all_names()
            if name not in self._answers
        ]

    def receive(self, msg: Message, now: float) -> bool:
        """Take a PARAM_VALUE; True when it completed the read."""
        if self.done or self.started_at is None or msg.get_type() != "PARAM_VALUE":
            return False
        raw = msg.param_id
        name = (raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)).split(
            "\x00", 1
        )[0]
        if name not in self._all_names():
            return False
        value = float(msg.param_value)
        if not math.isfinite(value):
            return False
        self._answers[name] = round(value) if int(msg.param_type) in INTEGER_TYPES else value
        self._wanted -= {GUID_OPTIONS} if name == GUID_OPTIONS else set()
        self._wanted -= {row[1] for row in self._names if row[0] == name}
        if not self._wanted:
            self._finish()
            return True
        return False

    def deadline(self) -> float | None:
        """When :meth:`poll` must next be called (None: never)."""
        if self.done or self.started_at is None:
            return None
        if not self._resent:
            return self.started_at + self.timeout_s / 2.0
        return self.started_at + self.timeout_s

    def poll(self, now: float) -> tuple[list[Message], bool]:
        """The re-sent requests, and whether the read just ended (timeout)."""
        deadline = self.deadline()
        if deadline is None or now < deadline:
            return [], False
        if not self._resent:
            self._resent = True
            return self._requests(), False
        self._finish()
        return [], True

    def _finish(self) -> None:
        self.done = True
        values: dict[str, float | None] = dict.fromkeys(QUANTITIES)
        for name, quantity, scale in self._names:
            if values[quantity] is None and name in self._answers:
                values[quantity] = float(self._answers[name]) * scale
        self._limits = VehicleLimits(**values, parameters=dict(self._answers))

    @property
    def limits(self) -> VehicleLimits | None:
        """The limits once the read ended (None before)."""
        return self._limits

    @property
    def missing(self) -> list[str]:
        """What the vehicle did not answer (limits and GUID_OPTIONS)."""
        return sorted(self._wanted)

    def view(self) -> dict[str, Any] | None:
        """The flight view's ``vehicle_limits`` (None until the read ended)."""
        return None if self._limits is None else self._limits.view()

    def restore(self, view: dict[str, Any] | None) -> None:
        """Take back a :meth:`view` from a snapshot (a read that had ended)."""
        if view is not None:
            self._limits = VehicleLimits.from_view(view)
            self.done = True

    def summary(self) -> str:
        """One line for the flight's events: what was read, or that nothing answered."""
        limits = self._limits
        if limits is None:
            return "vehicle limits not read yet"
        if not limits.parameters:
            return (
                f"vehicle limits unknown: none of {', '.join(self._all_names())} answered "
                f"within {self.timeout_s:g} s; the plan's speed and acceleration are flown "
                "unchecked against the vehicle"
            )
        read = ", ".join(f"{k}={v:g}" for k, v in limits.parameters.items())
        text = f"vehicle limits read: {read}"
        if self.missing:
            text += f" (not answered: {', '.join(self.missing)})"
        return text
