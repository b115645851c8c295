"""Live guided flight as a sans-IO state machine: decisions and telemetry in, commands out.

:class:`FlightController` flies an online session slot by slot.  It never
touches a socket or reads a clock: every method takes ``now`` (wall-clock
seconds, ``time.time()``, so that a :meth:`FlightController.snapshot` taken
by one process can be resumed by another) and returns the MAVLink messages to
send.  A driver (:class:`mavlink_bridge.guided.GuidedFlight`) feeds it every
received message, calls :meth:`FlightController.poll` when
:meth:`FlightController.deadline` passes and sends what comes back.

The guided-control contract (ArduPilot, the default):

1. ``MAV_CMD_DO_SET_MODE`` GUIDED (Copter custom mode 4), then wait (bounded
   by ``arm_timeout_s``) until ``MAV_CMD_COMPONENT_ARM_DISARM`` is accepted,
   collecting the vehicle's STATUSTEXT reasons while it refuses;
2. ``MAV_CMD_NAV_TAKEOFF`` to ``altitude_m``; ``MAV_CMD_SET_MESSAGE_INTERVAL``
   for GLOBAL_POSITION_INT at ``position_rate_hz``;
3. per target: ``MAV_CMD_DO_CHANGE_SPEED`` (param1 = 1 ground speed, param2 =
   the speed) and then ``SET_POSITION_TARGET_GLOBAL_INT`` in frame 6
   (``MAV_FRAME_GLOBAL_RELATIVE_ALT_INT``) with type_mask 3576 (position
   only), lat/lon * 1e7 and ``altitude_m`` above home.  The speed is re-sent
   after every entry into GUIDED (ArduCopter resets it there).

PX4 (HEARTBEAT ``autopilot`` 12): ``MAV_CMD_DO_REPOSITION`` as COMMAND_INT
(param1 = ground speed, param2 = 1 change mode, frame 0, z = home AMSL +
``altitude_m``, home from HOME_POSITION).

States (:class:`FlightState`): ``preparing`` -> ``ready`` (at q[0]) ->
``flying`` <-> ``waiting`` -> ``finishing`` -> ``done``; ``stalled`` (no
decision for ``stall_slots`` slots; ``on_stall`` ran), ``link_lost`` (no
HEARTBEAT for ``link_timeout_s``; back to flying/waiting on recovery, with
the GUIDED speed and the latest target re-sent), ``overridden`` (the mode
left GUIDED: nothing is ever sent again), ``aborted`` (the operator took the
vehicle back), ``failed`` (a refused command, a target that fails its check,
a target the vehicle silently dropped).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from datetime import UTC, datetime
from typing import Any, Protocol

import pymap3d

from mavlink_bridge.codec import Message, mavlink
from mavlink_bridge.encoding import Origin
from mavlink_bridge.errors import BridgeInputError

__all__ = [
    "FINISH_ACTIONS",
    "STALL_ACTIONS",
    "FlightController",
    "FlightSettings",
    "FlightState",
    "TargetCheck",
    "iso",
    "mode_name",
    "required_speed_mps",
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

# MAVLink numbers of the guided-control contract.
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_REPOSITION = 192
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_FRAME_GLOBAL = 0
MAV_FRAME_GLOBAL_INT = 5
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
POSITION_ONLY_TYPE_MASK = 3576  # 0x0DF8: ignore velocity, acceleration, yaw, yaw rate
SPEED_TYPE_GROUND = 1.0
MAV_DO_REPOSITION_FLAGS_CHANGE_MODE = 1.0
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1.0
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_PX4 = 12
GLOBAL_POSITION_INT_ID = 33.0
HOME_POSITION_ID = 242.0
COPTER_MODES = {"STABILIZE": 0, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9}
# PX4 (main mode, sub mode) as DO_SET_MODE params 2 and 3 take them.
PX4_MAIN_AUTO = 4
PX4_MODE_PARAMS = {
    "POSCTL": (3, 0),
    "TAKEOFF": (4, 2),
    "HOLD": (4, 3),
    "MISSION": (4, 4),
    "RTL": (4, 5),
    "LAND": (4, 6),
    "OFFBOARD": (6, 0),
}
# An echo matches what was sent within a few centimetres (ArduPilot goes through cm).
ECHO_TOLERANCE_E7 = 5
ECHO_TOLERANCE_ALT_M = 0.05
HISTORY = 50  # events kept in the view
MIN_POSITION_RATE_HZ = 4.0
REASONS = 10  # STATUSTEXTs kept
SNAPSHOT_VERSION = 1
# Commands of the preparation, kept across a link loss (they are re-sent after it).
PREPARING_PURPOSES = frozenset({"guided", "arm", "takeoff", "interval", "home"})
# Commands whose failure does not stop the flight.
MINOR_PURPOSES = frozenset({"interval", "home", "hold", "finish", "abort"})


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
        (POSITION_TARGET_GLOBAL_INT) before the target counts as dropped.
    takeoff_timeout_s : float
        Wall seconds allowed to reach q[0] (climb and first leg).
    heartbeat_timeout_s : float
        Wall seconds to wait for the first autopilot HEARTBEAT.
    arm_retry_s : float
        Wall seconds between arming attempts while the vehicle refuses.
    min_speed_mps : float
        Floor of the commanded speed (a hover slot still sends a speed).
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
    arm_retry_s: float = 2.0
    min_speed_mps: float = 0.5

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
        if self.position_rate_hz < MIN_POSITION_RATE_HZ:
            raise BridgeInputError(
                "position_rate_hz",
                f"must be >= {MIN_POSITION_RATE_HZ:g} Hz (reached is judged on it), "
                f"got {self.position_rate_hz!r}",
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


@dataclass
class _Command:
    """One COMMAND_LONG / COMMAND_INT awaiting its COMMAND_ACK."""

    command: int
    params: list[float]
    name: str
    purpose: str
    sent_at: float
    tries: int = 1
    confirmation: int = 0
    as_int: tuple[int, int, int, float] | None = None  # frame, x, y, z for COMMAND_INT


@dataclass
class _Target:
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

    def row(self) -> dict[str, Any]:
        late = (
            None
            if self.reached_at is None or self.scheduled_at is None
            else round(self.reached_at - self.scheduled_at, 3)
        )
        return {
            "slot": self.slot,
            "target_m": [self.target_m[0], self.target_m[1]],
            "sent_at": iso(self.sent_at),
            "reached_at": iso(self.reached_at),
            "scheduled_at": iso(self.scheduled_at),
            "late_s": late,
            "miss_m": None if self.miss_m is None else round(self.miss_m, 3),
        }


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


class FlightController:
    """The ground side of one live guided flight (sans-IO).

    Parameters
    ----------
    settings : FlightSettings
    origin : Origin
        Geodetic anchor of the plan's east-north frame.
    start_enu_m : (float, float)
        q[0], the session's start point, [east, north] metres.
    now : float
        Wall-clock seconds.
    target_check : callable, optional
        Extra check of each target (e.g. airspace): ``(prev_enu, next_enu)``
        -> a reason to refuse it, or None.
    """

    def __init__(
        self,
        settings: FlightSettings,
        origin: Origin,
        start_enu_m: tuple[float, float],
        now: float,
        *,
        target_check: TargetCheck | None = None,
    ) -> None:
        if not isinstance(settings, FlightSettings):
            raise BridgeInputError("settings", "must be a FlightSettings")
        if not isinstance(origin, Origin):
            raise BridgeInputError("origin", "must be an Origin(lat_deg, lon_deg, alt_m)")
        self.settings = settings
        self.origin = origin
        self.start_enu_m = _point(start_enu_m, "start_enu_m")
        self.target_check = target_check
        self.created_at = now
        self._state = FlightState.PREPARING
        self._phase = "idle"  # preparing: idle, connect, mode, arm, takeoff, climb, q0
        self._phase_since = now
        self._reason: str | None = None
        self.failure: dict[str, Any] | None = None
        # The vehicle, as learnt from its messages.
        self.target_system: int | None = None
        self.target_component = 1
        self.autopilot: str | None = None  # "ardupilot" | "px4"
        self.custom_mode: int | None = None
        self.armed = False
        self.last_heartbeat: float | None = None
        self.home_amsl_m: float | None = None
        self.position: dict[str, float] | None = None  # lat_deg, lon_deg, alt_m, relative_alt_m
        self.position_m: tuple[float, float, float] | None = None  # east, north, up
        self.velocity_mps: tuple[float, float] = (0.0, 0.0)  # east, north (GLOBAL_POSITION_INT)
        self.reasons: list[str] = []
        # Control.
        self._control_modes: frozenset[str] = frozenset()
        self._mode_confirmed = False
        self._pending: dict[int, _Command] = {}
        self._arm_started: float | None = None
        self._next_arm: float | None = None
        self._accepted = False
        self._resume_state: FlightState | None = None
        self._hold_pending = False
        # Slots.
        self.t1: float | None = None
        self.decisions: dict[int, tuple[float, float]] = {}
        self.targets: dict[int, _Target] = {}
        self._slot = 0  # last slot whose target was sent
        self._current: _Target | None = None  # the target being flown (slot >= 1)
        self._q0_sent_at: float | None = None
        self._q0_reached = False
        self._echo_deadline: float | None = None
        self._echo_resent = False
        self._finish_deadline: float | None = None
        self._events: list[dict[str, Any]] = []
        self._history: list[dict[str, Any]] = []

    # ------------------------------------------------------------------------
    # properties
    # ------------------------------------------------------------------------
    @property
    def state(self) -> FlightState:
        """The current :class:`FlightState`."""
        return self._state

    @property
    def slot(self) -> int:
        """The last slot whose target was sent (0 before slot 1)."""
        return self._slot

    @property
    def reason(self) -> str | None:
        """Why the flight is stalled / failed / overridden / aborted (None otherwise)."""
        return self._reason

    @property
    def accepted(self) -> bool:
        """True once the vehicle took control: GUIDED, armed, take-off acknowledged."""
        return self._accepted

    @property
    def px4(self) -> bool:
        """The vehicle is a PX4 (HEARTBEAT autopilot 12)."""
        return self.autopilot == "px4"

    def deadline(self) -> float | None:
        """When :meth:`poll` must next be called (wall seconds), None if never."""
        if self._state in (FlightState.OVERRIDDEN, FlightState.DONE):
            return None
        s = self.settings
        times: list[float] = [c.sent_at + s.command_timeout_s for c in self._pending.values()]
        if self._state in TERMINAL_STATES:
            return min(times) if times else None
        if self.last_heartbeat is not None:
            times.append(self.last_heartbeat + s.link_timeout_s)
        if self._state is FlightState.PREPARING:
            times.append(self._phase_since + self._phase_budget_s())
            if self._next_arm is not None:
                times.append(self._next_arm)
        if self._echo_deadline is not None:
            times.append(self._echo_deadline)
        if self._finish_deadline is not None:
            times.append(self._finish_deadline)
        nxt = self._next_slot_deadline()
        if nxt is not None:
            times.append(nxt)
        return min(times) if times else None

    # ------------------------------------------------------------------------
    # geometry and messages
    # ------------------------------------------------------------------------
    def _geodetic_e7(self, east_m: float, north_m: float) -> tuple[int, int]:
        lat, lon, _ = pymap3d.enu2geodetic(
            east_m, north_m, 0.0, self.origin.lat_deg, self.origin.lon_deg, 0.0
        )
        return round(float(lat) * 1e7), round(float(lon) * 1e7)

    def _home_amsl(self) -> float:
        if self.home_amsl_m is not None:
            return self.home_amsl_m
        if self.position is not None:
            return self.position["alt_m"] - self.position["relative_alt_m"]
        return self.origin.alt_m

    def _distance_to(self, target_m: tuple[float, float]) -> float | None:
        if self.position_m is None:
            return None
        e, n, u = self.position_m
        return math.dist((e, n, u), (target_m[0], target_m[1], self.settings.altitude_m))

    def _command(
        self,
        command: int,
        params: list[float],
        name: str,
        purpose: str,
        now: float,
        *,
        as_int: tuple[int, int, int, float] | None = None,
    ) -> list[Message]:
        cmd = _Command(command, [*params, *[0.0] * (7 - len(params))], name, purpose, now)
        cmd.as_int = as_int
        self._pending[command] = cmd
        return [self._command_message(cmd)]

    def _command_message(self, cmd: _Command) -> Message:
        ts, tc = self.target_system or 1, self.target_component
        if cmd.as_int is not None:
            frame, x, y, z = cmd.as_int
            p = cmd.params
            return mavlink.MAVLink_command_int_message(
                ts, tc, frame, cmd.command, 0, 0, p[0], p[1], p[2], p[3], x, y, z
            )
        return mavlink.MAVLink_command_long_message(
            ts, tc, cmd.command, cmd.confirmation, *cmd.params
        )

    def _mode_params(self, mode: str) -> list[float]:
        if self.px4:
            main, sub = PX4_MODE_PARAMS[mode]
            return [MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub]
        return [MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_MODES[mode]]

    def _set_mode(self, mode: str, purpose: str, now: float) -> list[Message]:
        """Command a mode (a name of :data:`COPTER_MODES`, or hold/rtl/land for PX4)."""
        self._control_modes = frozenset({self._mode_key(mode)})
        self._mode_confirmed = False
        return self._command(
            MAV_CMD_DO_SET_MODE, self._mode_params(mode), f"SET_MODE {mode}", purpose, now
        )

    def _mode_key(self, mode: str) -> str:
        return f"px4:{mode}" if self.px4 else mode

    def _vehicle_mode(self) -> str | None:
        if self.custom_mode is None:
            return None
        return mode_name(self.autopilot or "ardupilot", self.custom_mode)

    def _speed_and_target(
        self, target_m: tuple[float, float], speed_mps: float, now: float
    ) -> tuple[list[Message], int, int]:
        """The guided-control encoding of one target (speed first, then the position)."""
        lat_e7, lon_e7 = self._geodetic_e7(*target_m)
        alt = self.settings.altitude_m
        if self.px4:
            z = self._home_amsl() + alt
            out = self._command(
                MAV_CMD_DO_REPOSITION,
                [speed_mps, MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0.0, math.nan],
                "DO_REPOSITION",
                "target",
                now,
                as_int=(MAV_FRAME_GLOBAL, lat_e7, lon_e7, z),
            )
            return out, lat_e7, lon_e7
        out = self._command(
            MAV_CMD_DO_CHANGE_SPEED,
            [SPEED_TYPE_GROUND, speed_mps, -1.0, 0.0],
            "DO_CHANGE_SPEED",
            "speed",
            now,
        )
        out.append(
            mavlink.MAVLink_set_position_target_global_int_message(
                0,
                self.target_system or 1,
                self.target_component,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                POSITION_ONLY_TYPE_MASK,
                lat_e7,
                lon_e7,
                alt,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            )
        )
        self._echo_deadline = now + self.settings.echo_timeout_s
        return out, lat_e7, lon_e7

    # ------------------------------------------------------------------------
    # state changes, events
    # ------------------------------------------------------------------------
    def _event(self, kind: str, now: float, **fields: Any) -> None:
        event = {"type": kind, "time": iso(now), **fields}
        self._events.append(event)
        if kind != "position":
            self._history = [*self._history[-(HISTORY - 1) :], event]

    def _enter(self, state: FlightState, now: float, reason: str | None = None) -> None:
        if state is self._state and reason == self._reason:
            return
        self._state = state
        if reason is not None or state in (FlightState.FLYING, FlightState.WAITING):
            self._reason = reason
        self._event("flight", now, state=str(state), slot=self._slot, reason=self._reason)

    def _fail(
        self,
        reason: str,
        now: float,
        *,
        kind: str = "refused",
        hold: bool = True,
        command: int | None = None,
        result: int | None = None,
    ) -> list[Message]:
        """Stop the flight: state failed; hold (LOITER / Hold) unless told not to."""
        self.failure = {
            "kind": kind,
            "reason": reason,
            "reasons": list(self.reasons),
            "command": command,
            "result": result,
        }
        out: list[Message] = []
        if hold and self.target_system is not None and self.armed:
            out = self._set_mode(self._hold_mode(), "hold", now)
        self._echo_deadline = None
        self._enter(FlightState.FAILED, now, reason)
        return out

    def _hold_mode(self) -> str:
        return "HOLD" if self.px4 else "LOITER"

    def _action_mode(self, action: str) -> str:
        return {"hold": self._hold_mode(), "rtl": "RTL", "land": "LAND"}[action]

    def drain_events(self) -> list[dict[str, Any]]:
        """Telemetry events since the last call; each has a ``type``.

        ``position`` (every GLOBAL_POSITION_INT), ``flight`` (a state change),
        ``target`` (a target sent), ``reached`` (a target reached), ``status``
        (a STATUSTEXT or a note from the controller).
        """
        events, self._events = self._events, []
        return events

    # ------------------------------------------------------------------------
    # inputs
    # ------------------------------------------------------------------------
    def start(self, now: float) -> list[Message]:
        """Begin: GUIDED, wait armable, arm, take off, fly to q[0]."""
        if self._phase != "idle":
            return []
        self._event("flight", now, state=str(self._state), slot=0, reason=None)
        self._phase, self._phase_since = "connect", now
        if self.target_system is not None:
            return self._begin_control(now)
        return []

    def _phase_budget_s(self) -> float:
        s = self.settings
        if self._phase in ("idle", "connect"):
            return s.heartbeat_timeout_s
        if self._phase == "arm":
            return s.arm_timeout_s
        if self._phase in ("climb", "q0"):
            return s.takeoff_timeout_s
        return (s.command_retries + 1) * s.command_timeout_s + s.command_timeout_s

    def _goto_phase(self, phase: str, now: float) -> None:
        self._phase, self._phase_since = phase, now

    def _begin_control(self, now: float) -> list[Message]:
        """Heartbeat known: ask for telemetry and home, then set the control mode."""
        rate_us = 1e6 / self.settings.position_rate_hz
        out = self._command(
            MAV_CMD_SET_MESSAGE_INTERVAL,
            [GLOBAL_POSITION_INT_ID, rate_us],
            "SET_MESSAGE_INTERVAL",
            "interval",
            now,
        )
        out += self._command(
            MAV_CMD_REQUEST_MESSAGE, [HOME_POSITION_ID], "REQUEST_MESSAGE", "home", now
        )
        if self.px4:
            # PX4 flies DO_REPOSITION in Hold; arming happens in the mode it is in.
            self._control_modes = frozenset(self._mode_key(m) for m in ("HOLD", "TAKEOFF"))
            self._goto_phase("arm", now)
            return out + self._arm(now)
        self._goto_phase("mode", now)
        return out + self._set_mode("GUIDED", "guided", now)

    def _arm(self, now: float) -> list[Message]:
        if self.armed:
            return self._after_arm(now)
        if self._arm_started is None:
            self._arm_started = now
        self._next_arm = None
        return self._command(MAV_CMD_COMPONENT_ARM_DISARM, [1.0], "ARM", "arm", now)

    def _after_arm(self, now: float) -> list[Message]:
        s = self.settings
        self._next_arm = None
        if s.takeoff and self.position_m is None:
            # Whether to take off depends on where the vehicle is (a resumed
            # flight may find it in the air): wait for its first position.
            self._goto_phase("position", now)
            return []
        airborne = self.position_m is not None and self.position_m[2] > 1.0
        if s.takeoff and not airborne:
            self._goto_phase("takeoff", now)
            if self.px4:
                z = self._home_amsl() + s.altitude_m
                params = [0.0, 0.0, 0.0, math.nan, math.nan, math.nan, z]
            else:
                params = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, s.altitude_m]
            return self._command(MAV_CMD_NAV_TAKEOFF, params, "NAV_TAKEOFF", "takeoff", now)
        self._accepted = True
        self._goto_phase("climb", now)
        return self._check_climb(now)

    def _check_climb(self, now: float) -> list[Message]:
        if self._phase != "climb" or self.position_m is None:
            return []
        if self.position_m[2] < self.settings.altitude_m - self.settings.acceptance_radius_m:
            return []
        if self.px4 and self._vehicle_mode() == "TAKEOFF":
            return []  # PX4 switches to Hold at the top; DO_REPOSITION before that is refused
        self._goto_phase("q0", now)
        check = self._run_check(self.position_m[:2], self.start_enu_m)
        if check is not None:
            return self._fail(f"q[0] refused: {check}", now, kind="check")
        speed = self.settings.max_speed_mps
        out, _, _ = self._speed_and_target(self.start_enu_m, speed, now)
        self._q0_sent_at = now
        self._event(
            "target",
            now,
            slot=0,
            target_m=list(self.start_enu_m),
            speed_mps=speed,
            sent_at=iso(now),
            scheduled_at=None,
        )
        return out

    def receive(self, msg: Message, now: float) -> list[Message]:
        """Take in one message from the vehicle (anything else is ignored)."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            return self._on_heartbeat(msg, now)
        if self.target_system is None or msg.get_srcSystem() != self.target_system:
            return []
        if kind == "GLOBAL_POSITION_INT":
            return self._on_position(msg, now)
        if kind == "COMMAND_ACK":
            return self._on_ack(msg, now)
        if kind == "STATUSTEXT":
            text = str(msg.text).rstrip("\x00")
            self.reasons = [*self.reasons[-(REASONS - 1) :], text]
            self._event("status", now, text=text, severity=int(msg.severity))
            return []
        if kind == "HOME_POSITION":
            self.home_amsl_m = msg.altitude / 1000.0
            return []
        if kind == "POSITION_TARGET_GLOBAL_INT":
            return self._on_echo(msg, now)
        return []

    def _on_heartbeat(self, msg: Message, now: float) -> list[Message]:
        if msg.type == MAV_TYPE_GCS or msg.autopilot == MAV_AUTOPILOT_INVALID:
            return []
        src = msg.get_srcSystem()
        if self.target_system is None:
            self.target_system, self.target_component = src, msg.get_srcComponent()
        elif src != self.target_system:
            return []
        self.autopilot = "px4" if msg.autopilot == MAV_AUTOPILOT_PX4 else "ardupilot"
        previous_mode = self._vehicle_mode()
        self.custom_mode = int(msg.custom_mode)
        was_armed, self.armed = self.armed, bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        lost = self._state is FlightState.LINK_LOST
        self.last_heartbeat = now
        out: list[Message] = []
        if self._phase == "connect":
            out += self._begin_control(now)
        if lost:
            out += self._recover(now)
        if self._state in TERMINAL_STATES:
            return out
        mode = self._vehicle_mode()
        in_control = self._mode_key(mode or "") in self._control_modes
        if in_control and not self._mode_confirmed:
            self._mode_confirmed = True
            if mode == "GUIDED" and previous_mode != "GUIDED" and self._current is not None:
                out += self._resend(now, "GUIDED re-entered")  # ArduCopter reset its speed
        elif self._mode_confirmed and not in_control:
            return out + self._overridden(f"mode changed to {mode} by someone else", now)
        if was_armed and not self.armed:
            if self._state is FlightState.FINISHING:
                self._finish_deadline = None
                self._enter(FlightState.DONE, now)
            elif self._accepted:
                return out + self._overridden("vehicle disarmed", now)
        return out

    def _overridden(self, reason: str, now: float) -> list[Message]:
        # Never fight the pilot: nothing is sent from here on.
        self._pending.clear()
        self._echo_deadline = None
        self._finish_deadline = None
        self._enter(FlightState.OVERRIDDEN, now, reason)
        return []

    def _on_position(self, msg: Message, now: float) -> list[Message]:
        lat, lon = msg.lat / 1e7, msg.lon / 1e7
        self.position = {
            "lat_deg": lat,
            "lon_deg": lon,
            "alt_m": msg.alt / 1000.0,
            "relative_alt_m": msg.relative_alt / 1000.0,
        }
        e, n, _ = pymap3d.geodetic2enu(lat, lon, 0.0, self.origin.lat_deg, self.origin.lon_deg, 0.0)
        self.position_m = (float(e), float(n), msg.relative_alt / 1000.0)
        self.velocity_mps = (msg.vy / 100.0, msg.vx / 100.0)  # vx is north, vy east (cm/s)
        self._event(
            "position",
            now,
            position_m=[round(self.position_m[0], 3), round(self.position_m[1], 3)],
            position={"lat_deg": lat, "lon_deg": lon, "alt_m": msg.alt / 1000.0},
            relative_alt_m=msg.relative_alt / 1000.0,
        )
        out: list[Message] = []
        if self._state is FlightState.PREPARING:
            if self._phase == "position":
                out += self._after_arm(now)
            elif self._phase == "climb":
                out += self._check_climb(now)
            elif self._phase == "q0" and self._q0_sent_at is not None:
                distance = self._distance_to(self.start_enu_m)
                if distance is not None and distance <= self.settings.acceptance_radius_m:
                    self._q0_reached = True
                    self._echo_deadline = None
                    self._enter(FlightState.READY, now)
                    self._event(
                        "reached",
                        now,
                        slot=0,
                        target_m=list(self.start_enu_m),
                        reached_at=iso(now),
                        scheduled_at=None,
                        late_s=None,
                    )
                    out += self._fly_latest(now)
            return out
        target = self._current
        if target is not None and target.sent_at is not None:
            distance = self._distance_to(target.target_m)
            if distance is not None:
                target.miss_m = distance if target.miss_m is None else min(target.miss_m, distance)
                if target.reached_at is None and distance <= self.settings.acceptance_radius_m:
                    target.reached_at = now
                    row = target.row()
                    self._event(
                        "reached",
                        now,
                        slot=target.slot,
                        target_m=row["target_m"],
                        reached_at=row["reached_at"],
                        scheduled_at=row["scheduled_at"],
                        late_s=row["late_s"],
                    )
                    if target.slot == self.settings.slots and self._state in ACTIVE_STATES:
                        out += self._finish(now)
        return out

    def _on_ack(self, msg: Message, now: float) -> list[Message]:
        cmd = self._pending.get(int(msg.command))
        if cmd is None:
            return []
        result = int(msg.result)
        if result == MAV_RESULT_IN_PROGRESS:
            cmd.sent_at = now
            return []
        del self._pending[cmd.command]
        if result == MAV_RESULT_ACCEPTED:
            return self._accepted_command(cmd, now)
        return self._refused_command(cmd, result, now)

    def _accepted_command(self, cmd: _Command, now: float) -> list[Message]:
        purpose = cmd.purpose
        if purpose == "guided" and self._phase == "mode":
            self._goto_phase("arm", now)
            return self._arm(now)
        if purpose == "arm" and self._phase == "arm":
            self.armed = True
            return self._after_arm(now)
        if purpose == "takeoff" and self._phase == "takeoff":
            self._accepted = True
            self._goto_phase("climb", now)
            return self._check_climb(now)
        if purpose == "target" and self._current is not None:
            self._current.echoed = True  # PX4: the ACK is all there is
        return []

    def _refused_command(self, cmd: _Command, result: int, now: float) -> list[Message]:
        purpose = cmd.purpose
        name = f"{cmd.name} ({cmd.command})"
        last = f": {self.reasons[-1]}" if self.reasons else ""
        if purpose == "arm" and self._phase == "arm":
            started = self._arm_started if self._arm_started is not None else now
            if now - started + self.settings.arm_retry_s <= self.settings.arm_timeout_s:
                self._next_arm = now + self.settings.arm_retry_s
                return []
            return self._fail(
                f"vehicle refused to arm for {now - started:.0f} s (MAV_RESULT {result}){last}",
                now,
                hold=False,
                command=cmd.command,
                result=result,
            )
        if purpose in ("interval", "home"):
            self._event("status", now, text=f"{name} not accepted (MAV_RESULT {result})")
            return []
        if self._state in TERMINAL_STATES:
            return []
        if purpose in ("hold", "finish", "abort"):
            self._reason = f"{name} refused (MAV_RESULT {result}){last}"
            self._event("status", now, text=self._reason)
            return []
        return self._fail(
            f"{name} refused with MAV_RESULT {result}{last}",
            now,
            hold=purpose not in ("guided", "speed") and self._accepted,
            command=cmd.command,
            result=result,
        )

    def _on_echo(self, msg: Message, now: float) -> list[Message]:
        target = self._current
        if self._state is FlightState.PREPARING and self._phase == "q0":
            lat_e7, lon_e7 = self._geodetic_e7(*self.start_enu_m)
        elif target is not None and target.sent_at is not None:
            lat_e7, lon_e7 = target.lat_e7, target.lon_e7
        else:
            return []
        alt_amsl = self._home_amsl() + self.settings.altitude_m
        same = (
            int(msg.coordinate_frame) in (MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_INT)
            and abs(int(msg.lat_int) - lat_e7) <= ECHO_TOLERANCE_E7
            and abs(int(msg.lon_int) - lon_e7) <= ECHO_TOLERANCE_E7
            and abs(float(msg.alt) - alt_amsl) <= ECHO_TOLERANCE_ALT_M
        )
        if same:
            self._echo_deadline = None
            self._echo_resent = False
            if target is not None:
                target.echoed = True
        return []

    def poll(self, now: float) -> list[Message]:
        """Run due deadlines: resends, waiting, stalled, link_lost, timeouts."""
        if self._state in (FlightState.OVERRIDDEN, FlightState.DONE):
            return []
        if self._state in TERMINAL_STATES:
            return self._retry_pending(now)  # the hold / abort command itself
        s = self.settings
        out: list[Message] = []
        if (
            self.last_heartbeat is not None
            and now - self.last_heartbeat > s.link_timeout_s
            and self._state is not FlightState.LINK_LOST
        ):
            self._resume_state = self._state
            self._pending = {
                k: c for k, c in self._pending.items() if c.purpose in PREPARING_PURPOSES
            }
            self._echo_deadline = None
            self._enter(
                FlightState.LINK_LOST,
                now,
                f"no HEARTBEAT for {now - self.last_heartbeat:.1f} s",
            )
            return []
        if self._state is FlightState.LINK_LOST:
            return []
        out += self._retry_pending(now)
        if self._state in TERMINAL_STATES:
            return out
        if self._state is FlightState.PREPARING:
            out += self._poll_preparing(now)
        if self._echo_deadline is not None and now >= self._echo_deadline:
            out += self._echo_missing(now)
        if self._finish_deadline is not None and now >= self._finish_deadline:
            self._finish_deadline = None
            self._enter(FlightState.DONE, now, "finish action not confirmed by a landing")
        out += self._poll_slots(now)
        return out

    def _retry_pending(self, now: float) -> list[Message]:
        """Re-send unacknowledged commands; give up after the retries."""
        s = self.settings
        out: list[Message] = []
        for cmd in list(self._pending.values()):
            if now - cmd.sent_at < s.command_timeout_s:
                continue
            if cmd.tries > s.command_retries:
                del self._pending[cmd.command]
                if cmd.purpose in MINOR_PURPOSES or self._state in TERMINAL_STATES:
                    self._event("status", now, text=f"no COMMAND_ACK for {cmd.name}")
                    continue
                return out + self._fail(
                    f"no COMMAND_ACK for {cmd.name} after {cmd.tries} attempts",
                    now,
                    kind="timeout",
                    hold=cmd.purpose == "target",
                )
            cmd.tries += 1
            cmd.confirmation = min(cmd.confirmation + 1, 255)
            cmd.sent_at = now
            out.append(self._command_message(cmd))
        return out

    def _poll_preparing(self, now: float) -> list[Message]:
        if self._next_arm is not None and now >= self._next_arm and self._phase == "arm":
            return self._arm(now)
        if now - self._phase_since <= self._phase_budget_s():
            return []
        if self._phase in ("idle", "connect"):
            return self._fail(
                f"no autopilot HEARTBEAT within {self.settings.heartbeat_timeout_s:g} s",
                now,
                kind="timeout",
                hold=False,
            )
        if self._phase == "arm" and "arm" not in {c.purpose for c in self._pending.values()}:
            last = f": {self.reasons[-1]}" if self.reasons else ""
            return self._fail(
                f"vehicle not armable within {self.settings.arm_timeout_s:g} s{last}",
                now,
                hold=False,
            )
        if self._phase in ("climb", "q0"):
            return self._fail(
                f"q[0] not reached within {self.settings.takeoff_timeout_s:g} s",
                now,
                kind="timeout",
            )
        return []

    def _echo_missing(self, now: float) -> list[Message]:
        self._echo_deadline = None
        if self.px4:
            return []
        if not self._echo_resent:
            # One re-send covers a lost message; a second silence is a drop.
            self._echo_resent = True
            return self._resend(now, "no POSITION_TARGET_GLOBAL_INT echo")
        slot = self._current.slot if self._current is not None else 0
        return self._fail(
            f"target of slot {slot} silently dropped by the vehicle "
            f"(no POSITION_TARGET_GLOBAL_INT echo; mode {self._vehicle_mode()})",
            now,
            kind="dropped",
        )

    def _resend(self, now: float, why: str) -> list[Message]:
        """Re-send the GUIDED speed and the target being flown."""
        if self._state is FlightState.PREPARING and self._phase == "q0":
            out, _, _ = self._speed_and_target(self.start_enu_m, self.settings.max_speed_mps, now)
        elif self._current is not None and self._current.sent_at is not None:
            target = self._current
            speed = target.speed_mps or self.settings.max_speed_mps
            out, _, _ = self._speed_and_target(target.target_m, speed, now)
        else:
            return []
        self._event("status", now, text=f"target re-sent: {why}")
        return out

    def _recover(self, now: float) -> list[Message]:
        previous = self._resume_state or FlightState.FLYING
        self._resume_state = None
        mode = self._vehicle_mode()
        if self._mode_confirmed and self._mode_key(mode or "") not in self._control_modes:
            return self._overridden(f"mode changed to {mode} while the link was down", now)
        self._event("status", now, text="link recovered")
        if previous is FlightState.PREPARING:
            self._state = FlightState.PREPARING
            self._event("flight", now, state=str(self._state), slot=self._slot, reason=None)
            return self._resend(now, "link recovered") if self._phase == "q0" else []
        if previous in (FlightState.FINISHING, FlightState.STALLED):
            self._enter(previous, now, self._reason)
            return []
        if previous is FlightState.READY and self._current is None:
            self._enter(FlightState.READY, now)
            return self._fly_latest(now)
        latest = max(self.decisions, default=0)
        if latest > self._slot:
            self._enter(FlightState.FLYING, now)
            return self._fly_latest(now)
        out = self._resend(now, "link recovered")
        self._enter(self._flying_or_waiting(now), now)
        return out

    # ------------------------------------------------------------------------
    # slots
    # ------------------------------------------------------------------------
    def _due(self, slot: int) -> float | None:
        """When slot ``slot``'s decision is due: t1 + (slot - 1) tau."""
        return None if self.t1 is None else self.t1 + (slot - 1) * self.settings.slot_wall_s

    def _next_slot_deadline(self) -> float | None:
        if self._state not in (FlightState.FLYING, FlightState.WAITING):
            return None
        if self._slot >= self.settings.slots or self.t1 is None:
            if self._current is not None and self._current.scheduled_at is not None:
                return (
                    self._current.scheduled_at
                    + self.settings.stall_slots * self.settings.slot_wall_s
                )
            return None
        due = self._due(self._slot + 1)
        assert due is not None
        if self._state is FlightState.FLYING:
            return due
        return due + self.settings.stall_slots * self.settings.slot_wall_s

    def _flying_or_waiting(self, now: float) -> FlightState:
        due = self._due(self._slot + 1)
        if self._slot < self.settings.slots and due is not None and now > due:
            return FlightState.WAITING
        return FlightState.FLYING

    def _poll_slots(self, now: float) -> list[Message]:
        deadline = self._next_slot_deadline()
        if deadline is None or now < deadline:
            return []
        if self._slot >= self.settings.slots:
            # The end point was not reached in time: finish anyway, and say so.
            self._event("status", now, text="end point not reached within stall_slots slots")
            return self._finish(now)
        if self._state is FlightState.FLYING:
            self._enter(FlightState.WAITING, now)
            return []
        action = self.settings.on_stall
        reason = f"no decision for slot {self._slot + 1} for {self.settings.stall_slots} slots"
        self._echo_deadline = None
        out = self._set_mode(self._action_mode(action), "hold", now)
        self._enter(FlightState.STALLED, now, f"{reason}: {action}")
        return out

    def _run_check(
        self, prev_m: tuple[float, float] | Any, next_m: tuple[float, float]
    ) -> str | None:
        if self.target_check is None:
            return None
        return self.target_check((float(prev_m[0]), float(prev_m[1])), next_m)

    def _check_target(self, slot: int, target_m: tuple[float, float]) -> str | None:
        """Why slot ``slot``'s target must not be sent (None: it may)."""
        s = self.settings
        known = [n for n in self.decisions if n < slot]
        prev_slot = max(known, default=0)
        prev_m = self.decisions[prev_slot] if prev_slot else self.start_enu_m
        gap = slot - prev_slot
        limit = s.max_speed_mps * s.slot_duration_s * gap + s.acceptance_radius_m
        leg = math.dist(prev_m, target_m)
        if leg > limit + 1e-9:
            return (
                f"slot {slot} target {list(target_m)} is {leg:.2f} m from slot {prev_slot}'s,"
                f" more than max_speed_mps * slot_duration_s (+ acceptance radius) = {limit:.2f} m"
            )
        return self._run_check(prev_m, target_m)

    def decide(self, slot: int, target_enu_m: tuple[float, float], now: float) -> list[Message]:
        """The session decided slot ``slot`` (1..N): fly to its target.

        Idempotent: a slot already decided is ignored.  Before q[0] is
        reached the decision is kept and flown at once when it is; while the
        link is lost it is kept and flown on recovery; after an override,
        an abort, a failure or a stall it is kept and never flown.

        Raises
        ------
        BridgeInputError
            ``slot`` outside 1..N or a malformed target.
        """
        if (
            isinstance(slot, bool)
            or not isinstance(slot, int)
            or not 1 <= slot <= self.settings.slots
        ):
            raise BridgeInputError(
                "slot", f"must be an integer in 1..{self.settings.slots}, got {slot!r}"
            )
        target = _point(target_enu_m, "target_enu_m")
        if slot in self.decisions or slot <= self._slot:
            return []
        if self.t1 is None:  # the flight's clock starts with slot 1's decision
            self.t1 = now - (slot - 1) * self.settings.slot_wall_s
        check = self._check_target(slot, target)
        self.decisions[slot] = target
        record = _Target(slot, target, now, scheduled_at=self._scheduled(slot))
        self.targets[slot] = record
        if check is not None:
            if self._state in TERMINAL_STATES:
                return []
            return self._fail(check, now, kind="check")
        if self._state in (FlightState.FLYING, FlightState.WAITING, FlightState.READY):
            return self._fly_latest(now)
        return []

    def _scheduled(self, slot: int) -> float | None:
        return None if self.t1 is None else self.t1 + slot * self.settings.slot_wall_s

    def _fly_latest(self, now: float) -> list[Message]:
        """Send the latest decided slot (earlier unsent ones are skipped)."""
        latest = max(self.decisions, default=0)
        if latest <= self._slot:
            return []
        target = self.targets[latest]
        if target.scheduled_at is None:
            target.scheduled_at = self._scheduled(latest)
        if self._current is not None and self._current.miss_m is None:
            self._current.miss_m = self._distance_to(self._current.target_m)
        start = (
            self.position_m[:2]
            if self.position_m is not None
            else (self.decisions.get(self._slot, self.start_enu_m))
        )
        distance = math.dist(start, target.target_m)
        time_left_s = (
            (target.scheduled_at - now) * self.settings.speedup
            if target.scheduled_at is not None
            else self.settings.slot_duration_s
        )
        s = self.settings
        along, across = self._velocity_towards(start, target.target_m, distance)
        speed = required_speed_mps(
            distance,
            time_left_s,
            s.acceleration_mps2,
            s.max_speed_mps,
            along_mps=along,
            across_mps=across,
        )
        speed = min(max(speed, s.min_speed_mps), s.max_speed_mps)
        out, lat_e7, lon_e7 = self._speed_and_target(target.target_m, speed, now)
        target.sent_at, target.speed_mps = now, speed
        target.lat_e7, target.lon_e7 = lat_e7, lon_e7
        self._echo_resent = False
        self._slot, self._current = latest, target
        self._event(
            "target",
            now,
            slot=latest,
            target_m=list(target.target_m),
            speed_mps=round(speed, 3),
            sent_at=iso(now),
            scheduled_at=iso(target.scheduled_at),
        )
        self._enter(self._flying_or_waiting(now), now)
        return out

    def _velocity_towards(
        self, start: Any, target_m: tuple[float, float], distance_m: float
    ) -> tuple[float, float]:
        """The vehicle's velocity along and across the leg ``start`` -> ``target_m``, m/s."""
        if self.position_m is None or distance_m <= 0:
            return 0.0, 0.0
        ux, uy = (target_m[0] - start[0]) / distance_m, (target_m[1] - start[1]) / distance_m
        ve, vn = self.velocity_mps
        return ve * ux + vn * uy, -ve * uy + vn * ux

    def _finish(self, now: float) -> list[Message]:
        action = self.settings.finish
        self._echo_deadline = None
        if self._current is not None and self._current.miss_m is None:
            self._current.miss_m = self._distance_to(self._current.target_m)
        self._enter(FlightState.FINISHING, now)
        if action == "hover":
            self._enter(FlightState.DONE, now)
            return []
        # Done when the vehicle disarms on the ground (bounded).
        self._finish_deadline = now + self.settings.takeoff_timeout_s
        return self._set_mode(self._action_mode(action), "finish", now)

    def abort(self, action: str, now: float) -> list[Message]:
        """The operator takes the vehicle back: ``"hold"``, ``"rtl"`` or ``"land"``."""
        if action not in ABORT_ACTIONS:
            raise BridgeInputError("action", f"must be one of {', '.join(ABORT_ACTIONS)}")
        if self._state in (FlightState.OVERRIDDEN, FlightState.DONE, FlightState.ABORTED):
            return []  # the pilot (or the finish) has it: never fight
        out: list[Message] = []
        if self.target_system is not None and (self.armed or self._accepted):
            out = self._set_mode(self._action_mode(action), "abort", now)
        self._pending = {k: c for k, c in self._pending.items() if c.purpose == "abort"}
        self._echo_deadline = self._finish_deadline = None
        self._next_arm = None
        self._enter(FlightState.ABORTED, now, f"aborted by the operator: {action}")
        return out

    # ------------------------------------------------------------------------
    # outputs
    # ------------------------------------------------------------------------
    def view(self) -> dict[str, Any]:
        """The ``GET .../flight`` body minus what only the service knows."""
        position = None
        if self.position is not None:
            position = {k: self.position[k] for k in ("lat_deg", "lon_deg", "alt_m")}
        return {
            "state": str(self._state),
            "slot": self._slot,
            "position_m": (
                None
                if self.position_m is None
                else [round(self.position_m[0], 3), round(self.position_m[1], 3)]
            ),
            "position": position,
            "targets": [self.targets[n].row() for n in sorted(self.targets)],
            "events": list(self._history),
            "reason": self._reason,
        }

    def snapshot(self) -> dict[str, Any]:
        """Everything needed to resume this flight in another process (JSON-able)."""
        s = self.settings
        return {
            "version": SNAPSHOT_VERSION,
            "settings": {f.name: getattr(s, f.name) for f in fields(s)},
            "origin": [self.origin.lat_deg, self.origin.lon_deg, self.origin.alt_m],
            "start_enu_m": list(self.start_enu_m),
            "created_at": self.created_at,
            "state": str(self._state),
            "phase": self._phase,
            "reason": self._reason,
            "failure": self.failure,
            "target_system": self.target_system,
            "target_component": self.target_component,
            "autopilot": self.autopilot,
            "home_amsl_m": self.home_amsl_m,
            "control_modes": sorted(self._control_modes),
            "accepted": self._accepted,
            "resume_state": None if self._resume_state is None else str(self._resume_state),
            "t1": self.t1,
            "slot": self._slot,
            "decisions": {str(k): list(v) for k, v in self.decisions.items()},
            "targets": [
                {
                    "slot": t.slot,
                    "target_m": list(t.target_m),
                    "decided_at": t.decided_at,
                    "sent_at": t.sent_at,
                    "reached_at": t.reached_at,
                    "scheduled_at": t.scheduled_at,
                    "miss_m": t.miss_m,
                    "speed_mps": t.speed_mps,
                    "lat_e7": t.lat_e7,
                    "lon_e7": t.lon_e7,
                }
                for t in self.targets.values()
            ],
            "history": list(self._history),
            "reasons": list(self.reasons),
        }

    @classmethod
    def restore(
        cls,
        snapshot: dict[str, Any],
        now: float,
        *,
        target_check: TargetCheck | None = None,
    ) -> FlightController:
        """Rebuild a controller from :meth:`snapshot` (the vehicle held its target meanwhile).

        Nothing is sent on restore: the vehicle keeps flying (or holding) the
        last target; the next decided slot is flown as usual.  The vehicle
        must still be in the control mode when its first HEARTBEAT arrives,
        or the flight is ``overridden``.
        """
        try:
            if snapshot.get("version") != SNAPSHOT_VERSION:
                raise BridgeInputError("snapshot.version", f"expected {SNAPSHOT_VERSION}")
            settings = FlightSettings(**snapshot["settings"])
            origin = Origin(*snapshot["origin"])
            flight = cls(
                settings,
                origin,
                tuple(snapshot["start_enu_m"]),
                snapshot["created_at"],
                target_check=target_check,
            )
            flight._state = FlightState(snapshot["state"])
            flight._phase = snapshot["phase"]
            flight._phase_since = now
            flight._reason = snapshot["reason"]
            flight.failure = snapshot["failure"]
            flight.target_system = snapshot["target_system"]
            flight.target_component = snapshot["target_component"]
            flight.autopilot = snapshot["autopilot"]
            flight.home_amsl_m = snapshot["home_amsl_m"]
            flight._control_modes = frozenset(snapshot["control_modes"])
            flight._mode_confirmed = True
            flight._accepted = snapshot["accepted"]
            resume = snapshot["resume_state"]
            flight._resume_state = None if resume is None else FlightState(resume)
            flight.t1 = snapshot["t1"]
            flight._slot = snapshot["slot"]
            flight.decisions = {int(k): (v[0], v[1]) for k, v in snapshot["decisions"].items()}
            for row in snapshot["targets"]:
                target = _Target(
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
                flight.targets[target.slot] = target
            flight._current = flight.targets.get(flight._slot)
            flight._history = list(snapshot["history"])
            flight.reasons = list(snapshot["reasons"])
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise BridgeInputError("snapshot", f"not a FlightController snapshot: {exc!r}") from exc
        # The link is judged afresh: one link timeout from now.
        flight.last_heartbeat = now if flight.target_system is not None else None
        if flight._state is FlightState.PREPARING and flight._phase not in ("idle", "connect"):
            # Re-run the preparation from the top: every step is idempotent.
            flight._phase = "connect"
            flight._mode_confirmed = False
            flight.last_heartbeat = None
        flight._event("status", now, text="flight resumed from a snapshot")
        return flight


def _point(value: Any, name: str) -> tuple[float, float]:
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


def mode_name(autopilot: str, custom_mode: int) -> str:
    """A HEARTBEAT custom_mode as a name: ArduCopter's, or PX4's main/sub mode."""
    if autopilot == "px4":
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        for name, (m, sb) in PX4_MODE_PARAMS.items():
            if m == main and (sb == sub or main != PX4_MAIN_AUTO):
                return name
        return f"PX4_{main}_{sub}"
    for name, number in COPTER_MODES.items():
        if number == custom_mode:
            return name
    return f"MODE_{custom_mode}"
