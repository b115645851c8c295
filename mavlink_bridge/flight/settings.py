"""What a live flight is told and where it is: :class:`FlightSettings` and :class:`FlightState`.

Plain data shared by the controller (:mod:`mavlink_bridge.flight.controller`), its
driver (:mod:`mavlink_bridge.flight.guided`) and the service: the settings of one
flight, validated once, and the states a flight goes through (the ``state``
field of ``GET .../flight``).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from mavlink_bridge.errors import BridgeInputError

__all__ = [
    "ABORT_ACTIONS",
    "ACTIVE_STATES",
    "FINISH_ACTIONS",
    "GUIDANCES",
    "MIN_POSITION_RATE_HZ",
    "STALL_ACTIONS",
    "TERMINAL_STATES",
    "FlightSettings",
    "FlightState",
    "PlanTiming",
    "TargetCheck",
]

FINISH_ACTIONS = ("hover", "land", "rtl")
STALL_ACTIONS = ("hold", "rtl", "land")
ABORT_ACTIONS = STALL_ACTIONS

# (previous target [east, north] m, next target [east, north] m) -> reason or None.
TargetCheck = Callable[[tuple[float, float], tuple[float, float]], "str | None"]


class PlanTiming(Protocol):
    """What a flight needs of a plan (the planner's ``Problem`` has it)."""

    @property
    def altitude_m(self) -> float: ...
    @property
    def max_speed_mps(self) -> float: ...
    @property
    def slot_duration_s(self) -> float: ...
    @property
    def slots(self) -> int: ...


class FlightState(enum.StrEnum):
    """Where a live flight is (the ``state`` field of ``GET .../flight``)."""

    PREPARING = "preparing"
    READY = "ready"
    FLYING = "flying"
    WAITING = "waiting"
    STALLED = "stalled"
    LINK_LOST = "link_lost"
    OVERRIDDEN = "overridden"
    FINISHING = "finishing"
    DONE = "done"
    ABORTED = "aborted"
    FAILED = "failed"


TERMINAL_STATES = frozenset(
    {FlightState.DONE, FlightState.ABORTED, FlightState.FAILED, FlightState.OVERRIDDEN}
)
ACTIVE_STATES = frozenset({FlightState.FLYING, FlightState.WAITING})

MIN_POSITION_RATE_HZ = 4.0
GUIDANCES = ("position", "trajectory")
MIN_SETPOINT_RATE_HZ = 2.0


@dataclass(frozen=True)
class FlightSettings:
    """How one live flight is flown.

    Attributes
    ----------
    altitude_m : float
        Plan altitude above home, metres (every target is flown there).
    max_speed_mps : float
        The plan's maximum UAV speed; the commanded speed never exceeds it.
    slot_duration_s : float
        The plan's slot length tau, in the vehicle's seconds (divided by
        ``speedup`` for the wall clock).
    slots : int
        N, the number of slots; slot N's target is the end point.
    speedup : float
        Vehicle clock rate relative to the wall clock (> 1 only for a
        simulator running faster than real time).
    acceptance_radius_m : float
        A target is reached when GLOBAL_POSITION_INT is within this distance.
    stall_slots : int
        Slots without a decision before ``on_stall`` runs.
    on_stall, finish : str
        ``"hold"|"rtl"|"land"`` and ``"hover"|"land"|"rtl"``.
    takeoff : bool
        Take off to ``altitude_m`` (False: the vehicle is already flying).
    arm_timeout_s, link_timeout_s, command_timeout_s : float
        Wall seconds: arming readiness wait, HEARTBEAT silence that counts as
        a lost link, COMMAND_ACK wait before a resend.
    command_retries : int
        Resends of an unacknowledged command before the flight fails.
    position_rate_hz : float
        GLOBAL_POSITION_INT rate asked with SET_MESSAGE_INTERVAL (>= 4).
    acceleration_mps2 : float
        Assumed vehicle acceleration, used to size the commanded speed so a
        leg of length d is flown in d/v + v/a within the slot.
    echo_timeout_s : float
        Wall seconds within which ArduPilot must echo a sent target
        (POSITION_TARGET_GLOBAL_INT, asked for at four times that rate or
        4 Hz, whichever is faster) before the target is re-sent, once, and
        then counts as dropped.  Where the vehicle sends no echo, the same
        time is given to its motion towards the target instead.
    takeoff_timeout_s : float
        Wall seconds allowed to reach q[0] (climb and first leg).
    heartbeat_timeout_s : float
        Wall seconds to wait for the first autopilot HEARTBEAT.
    boot_timeout_s : float
        Wall seconds to wait for a vehicle still booting (HEARTBEAT
        ``system_status`` BOOT) before taking control.
    arm_retry_s : float
        Wall seconds between arming attempts while the vehicle refuses.
    min_speed_mps : float
        Floor of the commanded speed (a hover slot still sends a speed).
    guidance : str
        ``"position"`` (one position target per slot, the default) or
        ``"trajectory"`` (a stream of position + velocity + acceleration
        setpoints sampled from the planned trajectory,
        :mod:`mavlink_bridge.flight.trajectory`; needs ``max_accel_mps2``).
    setpoint_rate_hz : float
        Trajectory guidance: setpoints per vehicle second (>= 2; sent at
        ``setpoint_rate_hz * speedup`` per wall second).
    max_accel_mps2, max_jerk_mps3 : float or None
        The plan's A and J (trajectory guidance: no setpoint breaks them).
    """

    altitude_m: float
    max_speed_mps: float
    slot_duration_s: float
    slots: int
    speedup: float = 1.0
    acceptance_radius_m: float = 2.0
    stall_slots: int = 3
    on_stall: str = "hold"
    finish: str = "hover"
    takeoff: bool = True
    arm_timeout_s: float = 120.0
    link_timeout_s: float = 3.0
    position_rate_hz: float = 4.0
    command_timeout_s: float = 1.5
    command_retries: int = 5
    acceleration_mps2: float = 2.5
    echo_timeout_s: float = 3.0
    takeoff_timeout_s: float = 300.0
    heartbeat_timeout_s: float = 10.0
    boot_timeout_s: float = 60.0
    arm_retry_s: float = 2.0
    min_speed_mps: float = 0.5
    guidance: str = "position"
    setpoint_rate_hz: float = 10.0
    max_accel_mps2: float | None = None
    max_jerk_mps3: float | None = None

    def __post_init__(self) -> None:
        positive = (
            "altitude_m",
            "max_speed_mps",
            "slot_duration_s",
            "speedup",
            "acceptance_radius_m",
            "arm_timeout_s",
            "link_timeout_s",
            "position_rate_hz",
            "command_timeout_s",
            "acceleration_mps2",
            "echo_timeout_s",
            "takeoff_timeout_s",
            "heartbeat_timeout_s",
            "boot_timeout_s",
            "arm_retry_s",
            "min_speed_mps",
        )
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise BridgeInputError(name, f"must be a number, got {value!r}")
            if not math.isfinite(value) or value <= 0:
                raise BridgeInputError(name, f"must be a finite number > 0, got {value!r}")
        if isinstance(self.slots, bool) or not isinstance(self.slots, int) or self.slots < 1:
            raise BridgeInputError("slots", f"must be an integer >= 1, got {self.slots!r}")
        if not isinstance(self.stall_slots, int) or self.stall_slots < 1:
            raise BridgeInputError(
                "stall_slots", f"must be an integer >= 1, got {self.stall_slots!r}"
            )
        if self.on_stall not in STALL_ACTIONS:
            raise BridgeInputError("on_stall", f"must be one of {', '.join(STALL_ACTIONS)}")
        if self.finish not in FINISH_ACTIONS:
            raise BridgeInputError("finish", f"must be one of {', '.join(FINISH_ACTIONS)}")
        if self.command_retries < 0:
            raise BridgeInputError("command_retries", "must be >= 0")
        self._check_guidance()
        if self.position_rate_hz < MIN_POSITION_RATE_HZ:
            raise BridgeInputError(
                "position_rate_hz",
                f"must be >= {MIN_POSITION_RATE_HZ:g} Hz (reached is judged on it), "
                f"got {self.position_rate_hz!r}",
            )

    def _check_guidance(self) -> None:
        if self.guidance not in GUIDANCES:
            raise BridgeInputError("guidance", f"must be one of {', '.join(GUIDANCES)}")
        rate = self.setpoint_rate_hz
        if (
            isinstance(rate, bool)
            or not isinstance(rate, (int, float))
            or not math.isfinite(rate)
            or rate < MIN_SETPOINT_RATE_HZ
        ):
            raise BridgeInputError(
                "setpoint_rate_hz",
                f"must be a number >= {MIN_SETPOINT_RATE_HZ:g} Hz (PX4 needs >= 2 Hz), "
                f"got {rate!r}",
            )
        for name in ("max_accel_mps2", "max_jerk_mps3"):
            value = getattr(self, name)
            if value is None:
                continue
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not math.isfinite(value)
                or value <= 0
            ):
                raise BridgeInputError(name, f"must be a finite number > 0 or null, got {value!r}")
        if self.max_jerk_mps3 is not None and self.max_accel_mps2 is None:
            raise BridgeInputError("max_jerk_mps3", "needs max_accel_mps2")
        if self.guidance == "trajectory" and self.max_accel_mps2 is None:
            raise BridgeInputError(
                "guidance", "trajectory guidance needs the plan's max_accel_mps2 (kinematics)"
            )

    @classmethod
    def from_plan(cls, plan: PlanTiming, **settings: Any) -> FlightSettings:
        """The settings of a plan's flight: its altitude, speed, slot length and slots.

        ``plan`` is anything with ``altitude_m``, ``max_speed_mps``,
        ``slot_duration_s`` and ``slots`` (a planner ``Problem``); the other
        fields come from ``settings``.
        """
        return cls(
            altitude_m=float(plan.altitude_m),
            max_speed_mps=float(plan.max_speed_mps),
            slot_duration_s=float(plan.slot_duration_s),
            slots=int(plan.slots),
            **settings,
        )

    @property
    def slot_wall_s(self) -> float:
        """One slot in wall seconds (tau / speedup)."""
        return self.slot_duration_s / self.speedup
