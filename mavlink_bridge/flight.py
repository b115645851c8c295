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
from dataclasses import dataclass
from typing import Any

from mavlink_bridge.codec import Message
from mavlink_bridge.encoding import Origin
from mavlink_bridge.errors import BridgeInputError

__all__ = [
    "FINISH_ACTIONS",
    "STALL_ACTIONS",
    "FlightController",
    "FlightSettings",
    "FlightState",
    "TargetCheck",
]

FINISH_ACTIONS = ("hover", "land", "rtl")
STALL_ACTIONS = ("hold", "rtl", "land")
ABORT_ACTIONS = STALL_ACTIONS

# (previous target [east, north] m, next target [east, north] m) -> reason or None.
TargetCheck = Callable[[tuple[float, float], tuple[float, float]], "str | None"]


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

    def __post_init__(self) -> None:
        positive = ("altitude_m", "max_speed_mps", "slot_duration_s", "speedup",
                    "acceptance_radius_m", "arm_timeout_s", "link_timeout_s",
                    "position_rate_hz", "command_timeout_s", "acceleration_mps2",
                    "echo_timeout_s", "takeoff_timeout_s")  # fmt: skip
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

    @property
    def slot_wall_s(self) -> float:
        """One slot in wall seconds (tau / speedup)."""
        return self.slot_duration_s / self.speedup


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
        raise NotImplementedError

    # -- inputs ------------------------------------------------------------------
    def start(self, now: float) -> list[Message]:
        """Begin: GUIDED, wait armable, arm, take off, fly to q[0]."""
        raise NotImplementedError

    def receive(self, msg: Message, now: float) -> list[Message]:
        """Take in one message from the vehicle (anything else is ignored)."""
        raise NotImplementedError

    def poll(self, now: float) -> list[Message]:
        """Run due deadlines: resends, waiting, stalled, link_lost, timeouts."""
        raise NotImplementedError

    def decide(self, slot: int, target_enu_m: tuple[float, float], now: float) -> list[Message]:
        """The session decided slot ``slot`` (1..N): fly to its target.

        Idempotent: a slot already flown (or older) is ignored.
        """
        raise NotImplementedError

    def abort(self, action: str, now: float) -> list[Message]:
        """The operator takes the vehicle back: ``"hold"``, ``"rtl"`` or ``"land"``."""
        raise NotImplementedError

    # -- outputs -----------------------------------------------------------------
    @property
    def state(self) -> FlightState:
        """The current :class:`FlightState`."""
        raise NotImplementedError

    @property
    def slot(self) -> int:
        """The last slot whose target was sent (0 before slot 1)."""
        raise NotImplementedError

    @property
    def reason(self) -> str | None:
        """Why the flight is stalled / failed / overridden / aborted (None otherwise)."""
        raise NotImplementedError

    def deadline(self) -> float | None:
        """When :meth:`poll` must next be called (wall seconds), None if never."""
        raise NotImplementedError

    def drain_events(self) -> list[dict[str, Any]]:
        """Telemetry events since the last call; each has a ``type``.

        ``position`` (every GLOBAL_POSITION_INT), ``flight`` (a state change),
        ``target`` (a target sent), ``reached`` (a target reached), ``status``
        (a STATUSTEXT or a note from the controller).
        """
        raise NotImplementedError

    def view(self) -> dict[str, Any]:
        """The ``GET .../flight`` body minus what only the service knows."""
        raise NotImplementedError

    def snapshot(self) -> dict[str, Any]:
        """Everything needed to resume this flight in another process (JSON-able)."""
        raise NotImplementedError

    @classmethod
    def restore(
        cls,
        snapshot: dict[str, Any],
        now: float,
        *,
        target_check: TargetCheck | None = None,
    ) -> FlightController:
        """Rebuild a controller from :meth:`snapshot` (the vehicle held its target meanwhile)."""
        raise NotImplementedError
