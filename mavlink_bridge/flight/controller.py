"""Live guided flight as a sans-IO state machine: decisions and telemetry in, commands out.

:class:`FlightController` flies an online session slot by slot.  It never
touches a socket or reads a clock: every method takes ``now`` (wall-clock
seconds, ``time.time()``, so that a :meth:`FlightController.snapshot` taken
by one process can be resumed by another) and returns the MAVLink messages to
send.  A driver (:class:`mavlink_bridge.flight.guided.GuidedFlight`) feeds it every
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

The pieces around this core: :mod:`mavlink_bridge.flight.settings`
(:class:`FlightSettings`, :class:`FlightState`),
:mod:`mavlink_bridge.flight.targets` (the target records, their speed and
reach check) and :mod:`mavlink_bridge.flight.encoding` (the ArduPilot and
PX4 messages); their public names are importable from here as well.
"""

from __future__ import annotations

import math
from typing import Any

from mavlink_bridge.codec import Message
from mavlink_bridge.errors import BridgeInputError
from mavlink_bridge.flight import limits as vehicle_limits
from mavlink_bridge.flight.base import HISTORY, SNAPSHOT_VERSION
from mavlink_bridge.flight.encoding import (
    GLOBAL_POSITION_INT_ID,
    HOME_POSITION_ID,
    MAV_AUTOPILOT_INVALID,
    MAV_AUTOPILOT_PX4,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_REQUEST_MESSAGE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_IN_PROGRESS,
    MAV_STATE_BOOT,
    MAV_TYPE_GCS,
    POSITION_TARGET_GLOBAL_INT_ID,
    Command,
    echo_matches,
    enu_of,
    mode_name,
    new_command,
    takeoff_params,
)
from mavlink_bridge.flight.fence import override_reason
from mavlink_bridge.flight.settings import (
    ABORT_ACTIONS,
    ACTIVE_STATES,
    FINISH_ACTIONS,
    STALL_ACTIONS,
    TERMINAL_STATES,
    FlightSettings,
    FlightState,
    PlanTiming,
    TargetCheck,
)
from mavlink_bridge.flight.streaming import StreamingController
from mavlink_bridge.flight.targets import Target, iso, point, reach_check, required_speed_mps
from mavlink_bridge.flight.transit import Transit

__all__ = [
    "ABORT_ACTIONS",
    "ACTIVE_STATES",
    "FINISH_ACTIONS",
    "HISTORY",
    "SNAPSHOT_VERSION",
    "STALL_ACTIONS",
    "TERMINAL_STATES",
    "FlightController",
    "FlightSettings",
    "FlightState",
    "PlanTiming",
    "TargetCheck",
    "iso",
    "mode_name",
    "required_speed_mps",
]

REASONS = 10  # STATUSTEXTs kept
# Commands of the preparation, kept across a link loss (they are re-sent after it).
PREPARING_PURPOSES = frozenset({"guided", "arm", "takeoff", "interval", "echo", "home"})
# Commands whose failure does not stop the flight.
MINOR_PURPOSES = frozenset({"interval", "echo", "home", "hold", "finish", "abort"})
BOOT_REASON = "waiting for the vehicle to boot (HEARTBEAT system_status BOOT)"
# Without echoes a target is confirmed once the vehicle is this much closer to it.
MOTION_CONFIRM_M = 1.0
ECHO_INTERVAL_MAX_S = 0.25  # POSITION_TARGET_GLOBAL_INT asked at least at 4 Hz


class FlightController(StreamingController):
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
        limits_due = self.limits.deadline()
        if limits_due is not None:
            times.append(limits_due)
        nxt = self._next_slot_deadline()
        if nxt is not None:
            times.append(nxt)
        stream = self._stream_deadline()  # trajectory guidance: the next setpoint
        if stream is not None:
            times.append(stream)
        return min(times) if times else None

    # ------------------------------------------------------------------------
    # state changes, events
    # ------------------------------------------------------------------------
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
            return self._connect(now)
        return []

    def _connect(self, now: float) -> list[Message]:
        """A HEARTBEAT in connect / boot: take control unless the vehicle still boots.

        ArduCopter accepts a mode while it boots and its end of boot ("ArduPilot
        Ready") sets the initial mode again: nothing is asked until then.
        """
        if self.system_status == MAV_STATE_BOOT:
            if self._phase != "boot":
                self._goto_phase("boot", now)
                self._enter(FlightState.PREPARING, now, BOOT_REASON)
            return []
        if self._phase == "boot":
            self._reason = None
            self._event("status", now, text="vehicle booted")
        return self._begin_control(now)

    def _phase_budget_s(self) -> float:
        s = self.settings
        if self._phase in ("idle", "connect"):
            return s.heartbeat_timeout_s
        if self._phase == "boot":
            return s.boot_timeout_s
        if self._phase == "arm":
            return s.arm_timeout_s
        if self._phase in ("climb", "q0"):
            return s.takeoff_timeout_s
        return (s.command_retries + 1) * s.command_timeout_s + s.command_timeout_s

    def _goto_phase(self, phase: str, now: float) -> None:
        self._phase, self._phase_since = phase, now

    def _begin_control(self, now: float) -> list[Message]:
        """Heartbeat known: ask for telemetry and home, then set the control mode."""
        self._telemetry_on_heartbeat = False
        out = self._request_telemetry(now)
        out += self._command(
            new_command(MAV_CMD_REQUEST_MESSAGE, [HOME_POSITION_ID], "REQUEST_MESSAGE", "home", now)
        )
        # The vehicle's limits are read meanwhile; arming waits for them.
        out += self.limits.start(
            self.autopilot or "ardupilot", self.target_system or 1, self.target_component, now
        )
        if self.px4:
            # PX4 flies DO_REPOSITION in Hold; arming happens in the mode it is in.
            self._control_modes = frozenset(self._mode_key(m) for m in ("HOLD", "TAKEOFF"))
            return out + self._limits_gate(now)
        self._goto_phase("mode", now)
        return out + self._set_mode("GUIDED", "guided", now)

    def _request_telemetry(self, now: float) -> list[Message]:
        """GLOBAL_POSITION_INT at ``position_rate_hz``; its answer asks for the echo next."""
        rate_us = 1e6 / self.settings.position_rate_hz
        return self._command(
            new_command(
                MAV_CMD_SET_MESSAGE_INTERVAL,
                [GLOBAL_POSITION_INT_ID, rate_us],
                "SET_MESSAGE_INTERVAL",
                "interval",
                now,
            )
        )

    def _request_echo(self, now: float) -> list[Message]:
        """Ask for POSITION_TARGET_GLOBAL_INT: ArduCopter sends it only to a link that asks.

        Sent once the GLOBAL_POSITION_INT request is answered (a COMMAND_ACK
        does not say which message it is for).  The interval is a quarter of
        ``echo_timeout_s`` or 250 ms, whichever is shorter, so that several
        echoes can come within the echo check's time.
        """
        if self.px4 or self._state in TERMINAL_STATES:
            return []
        interval_s = min(self.settings.echo_timeout_s / 4.0, ECHO_INTERVAL_MAX_S)
        if self.echo_state == "unknown":
            self.echo_state = "requested"
        return self._command(
            new_command(
                MAV_CMD_SET_MESSAGE_INTERVAL,
                [POSITION_TARGET_GLOBAL_INT_ID, interval_s * 1e6],
                "SET_MESSAGE_INTERVAL POSITION_TARGET_GLOBAL_INT",
                "echo",
                now,
            )
        )

    def _echo_unavailable(self, reason: str, now: float) -> None:
        if self.echo_state in ("unavailable", "streaming"):
            return
        self.echo_state, self.echo_reason = "unavailable", reason
        self._event(
            "status",
            now,
            text=f"target echoes unavailable ({reason}): targets are confirmed by the "
            "vehicle's motion towards them",
        )

    def _minor_answered(self, cmd: Command, result: int | None, now: float) -> list[Message]:
        """A telemetry request was answered (``result``) or given up (None)."""
        if cmd.purpose == "interval":
            return self._request_echo(now)
        if cmd.purpose == "echo" and result != MAV_RESULT_ACCEPTED:
            why = "no COMMAND_ACK" if result is None else f"refused with MAV_RESULT {result}"
            self._echo_unavailable(f"SET_MESSAGE_INTERVAL for message 87 {why}", now)
        return []

    def _mode_lost(self, reason: str, now: float) -> list[Message]:
        """The mode left GUIDED before the flight armed: no override, ask again (bounded)."""
        self._pending.pop(MAV_CMD_COMPONENT_ARM_DISARM, None)
        self._next_arm = None
        self._mode_attempts += 1
        if self._mode_attempts > self.settings.command_retries:
            last = f": {self.reasons[-1]}" if self.reasons else ""
            return self._fail(
                f"vehicle did not stay in GUIDED before arming ({reason}; GUIDED asked "
                f"{self._mode_attempts} times){last}",
                now,
                hold=False,
            )
        self._event("status", now, text=f"{reason}: GUIDED asked again")
        self._goto_phase("mode", now)
        return self._set_mode("GUIDED", "guided", now)

    def _limits_gate(self, now: float) -> list[Message]:
        """Arm once the vehicle's limits are read; refuse (nothing armed) if they forbid it."""
        if not self.limits.done:
            self._goto_phase("limits", now)
            return []
        limits = self.limits.limits
        if limits is not None:
            check = self.limits_check or (
                lambda lim: vehicle_limits.refusal(lim, self.settings.max_speed_mps)
            )
            reason = check(limits)
            if reason is not None:
                return self._fail(f"refused before take-off: {reason}", now, hold=False)
        self._goto_phase("arm", now)
        return self._arm(now)

    def _limits_read(self, done: bool, now: float) -> list[Message]:
        """The limits read ended (``done``): say what was read, go on arming if waiting."""
        if not done:
            return []
        self._event("status", now, text=self.limits.summary())
        if self._state is FlightState.PREPARING and self._phase == "limits":
            return self._limits_gate(now)
        return []

    def _arm(self, now: float) -> list[Message]:
        if self.armed:
            return self._after_arm(now)
        if self._arm_started is None:
            self._arm_started = now
        self._next_arm = None
        return self._command(new_command(MAV_CMD_COMPONENT_ARM_DISARM, [1.0], "ARM", "arm", now))

    def _after_arm(self, now: float) -> list[Message]:
        s = self.settings
        self._next_arm = None
        self._control_armed = True
        if s.takeoff and self.position_m is None:
            # Whether to take off depends on where the vehicle is (a resumed
            # flight may find it in the air): wait for its first position.
            self._goto_phase("position", now)
            return []
        airborne = self.position_m is not None and self.position_m[2] > 1.0
        if s.takeoff and not airborne:
            self._goto_phase("takeoff", now)
            params = takeoff_params(self.px4, s.altitude_m, self._home_amsl())
            return self._command(
                new_command(MAV_CMD_NAV_TAKEOFF, params, "NAV_TAKEOFF", "takeoff", now)
            )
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
        here = (float(self.position_m[0]), float(self.position_m[1]))
        if self.home_m is None:
            self.home_m = here  # the climb was vertical: where it launched
        if self.transit_planner is not None:
            transit = Transit.plan("hop", self.transit_planner, here, self.start_enu_m)
            if transit is None:
                return self._fail(
                    f"q[0] refused: no allowed path from ({here[0]:.1f}, {here[1]:.1f}) to "
                    f"q[0] ({self.start_enu_m[0]:.1f}, {self.start_enu_m[1]:.1f})",
                    now,
                    kind="check",
                )
            self._transit = transit
            return self._send_transit_leg(now)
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

    # ------------------------------------------------------------------------
    # planned transits (mavlink_bridge.flight.transit)
    # ------------------------------------------------------------------------
    def _send_transit_leg(self, now: float) -> list[Message]:
        """Check and send the current leg of the transit, at ``max_speed_mps``."""
        transit = self._transit
        assert transit is not None
        check = self._run_check(transit.previous_m, transit.current_m)
        if check is not None:
            if transit.kind == "hop":
                return self._fail(f"q[0] refused: {transit.label}: {check}", now, kind="check")
            return self._land_here(f"{transit.label} refused: {check}", now)
        speed = self.settings.max_speed_mps
        out, _, _ = self._speed_and_target(transit.current_m, speed, now)
        transit.sent[transit.index] = True
        if transit.kind == "hop":
            self._q0_sent_at = now
        self._event(
            "target",
            now,
            slot=0 if transit.kind == "hop" else self._slot,
            target_m=list(transit.current_m),
            speed_mps=speed,
            sent_at=iso(now),
            scheduled_at=None,
            transit=transit.kind,
            leg=transit.label,
        )
        return out

    def _transit_target(self) -> tuple[float, float] | None:
        """The transit waypoint being flown (None: no transit is)."""
        transit = self._transit
        if transit is None:
            return None
        if transit.kind == "hop" and self._state is FlightState.PREPARING and self._phase == "q0":
            return transit.current_m
        if transit.kind == "home" and self._state is FlightState.FINISHING:
            return transit.current_m
        return None

    def _transit_reached(self, now: float) -> list[Message]:
        """A position came: the next leg once the current waypoint is within the radius."""
        transit = self._transit
        assert transit is not None
        distance = self._distance_to(transit.current_m)
        if distance is None or distance > self.settings.acceptance_radius_m:
            return []
        self._event("status", now, text=f"{transit.label} reached at {list(transit.current_m)}")
        if not transit.last:
            transit.advance()
            return self._send_transit_leg(now)
        if transit.kind == "home":
            # Home by the planned path: land there (ArduPilot's RTL would fly straight).
            self._transits["home"] = transit.view()
            self._transit = None
            self._echo_deadline = None
            return self._set_mode(self._action_mode("land"), "finish", now)
        return []

    def _land_here(self, reason: str, now: float) -> list[Message]:
        """No allowed way home: land where the vehicle is (it is in allowed airspace)."""
        if self._transit is not None:
            self._transits[self._transit.kind] = self._transit.view()
        self._transit = None
        self._echo_deadline = None
        self._event("status", now, text=f"{reason}: landing where the vehicle is")
        self._reason = f"{reason}: landed where it was"
        return self._set_mode(self._action_mode("land"), "finish", now)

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
            if msg.latitude or msg.longitude:
                self.home_m = enu_of(self.origin, msg.latitude / 1e7, msg.longitude / 1e7)
            return []
        if kind == "FENCE_STATUS":
            self.fence_status = {
                "breach_status": int(msg.breach_status),
                "breach_count": int(msg.breach_count),
                "breach_type": int(msg.breach_type),
                "breach_time": int(msg.breach_time),
            }
            return []
        if kind == "POSITION_TARGET_GLOBAL_INT":
            return self._on_echo(msg, now)
        if kind == "PARAM_VALUE":
            return self._limits_read(self.limits.receive(msg, now), now)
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
        self.system_status = int(msg.system_status)
        lost = self._state is FlightState.LINK_LOST
        self.last_heartbeat = now
        out: list[Message] = []
        if self._phase in ("connect", "boot"):
            out += self._connect(now)
        if self._telemetry_on_heartbeat and self._state not in TERMINAL_STATES:
            self._telemetry_on_heartbeat = False
            out += self._request_telemetry(now)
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
            if not (self._control_armed or self._accepted):
                # Not an override: e.g. ArduCopter's end of boot set its initial mode.
                return out + self._mode_lost(f"mode changed to {mode} before arming", now)
            why = override_reason(mode, self.fence_status, self.reasons)
            return out + self._overridden(why, now)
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

    def _position_stamp(self, time_boot_ms: int, now: float) -> float:
        """When the vehicle was at the position it reports: its ``time_boot_ms`` on our clock.

        The offset of the two clocks is the least ``now - boot / speedup`` seen (the message
        that came fastest); a position is then stamped ``boot / speedup + offset``, at most
        ``now``.  A loaded host takes a while to handle a message (at speedup 10 every
        10 ms of it is 1 m at 10 m/s): stamped on arrival, that delay showed up as tracking
        error and lateness.  A clock that does not advance is not used (the position is
        stamped ``now``); one that goes back (a reboot) starts the offset again.
        """
        boot_s = time_boot_ms / 1000.0 / self.settings.speedup
        last = self._boot_seen_s
        self._boot_seen_s = boot_s
        if last is not None and boot_s < last:
            self._clock_offset_s = None  # the vehicle rebooted: its clock started again
        if last is None or boot_s <= last:
            return now
        offset = now - boot_s
        if self._clock_offset_s is None or offset < self._clock_offset_s:
            self._clock_offset_s = offset
        return min(boot_s + self._clock_offset_s, now)

    def _on_position(self, msg: Message, now: float) -> list[Message]:
        lat, lon = msg.lat / 1e7, msg.lon / 1e7
        self.position = {
            "lat_deg": lat,
            "lon_deg": lon,
            "alt_m": msg.alt / 1000.0,
            "relative_alt_m": msg.relative_alt / 1000.0,
        }
        e, n = enu_of(self.origin, lat, lon)
        self.position_m = (e, n, msg.relative_alt / 1000.0)
        self.velocity_mps = (msg.vy / 100.0, msg.vx / 100.0)  # vx is north, vy east (cm/s)
        stamp = self._position_stamp(int(msg.time_boot_ms), now)
        self._record_flown(stamp)
        self._probe_echo(now)
        self._check_motion(now)
        self._stream_motion(now)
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
            elif (
                self._phase == "q0"
                and self._transit is not None
                and self._transit.kind == "hop"
                and not self._transit.last
            ):
                out += self._transit_reached(now)
            elif self._phase == "q0" and self._q0_sent_at is not None:
                distance = self._distance_to(self.start_enu_m)
                if distance is not None and distance <= self.settings.acceptance_radius_m:
                    self._q0_reached = True
                    self._echo_deadline = None
                    if self._transit is not None:
                        self._transits["hop"] = self._transit.view()
                        self._transit = None
                    self._enter(FlightState.READY, now)
                    out += self._stream_start(now)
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
        if self._transit_target() is not None:
            return out + self._transit_reached(now)
        for target in self._reach_candidates():
            distance = self._distance_to(target.target_m)
            if distance is not None:
                target.miss_m = distance if target.miss_m is None else min(target.miss_m, distance)
                if target.reached_at is None and distance <= self.settings.acceptance_radius_m:
                    # When the vehicle was there (its own clock), not before it was sent.
                    target.reached_at = max(stamp, target.sent_at or stamp)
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

    def _reach_candidates(self) -> list[Target]:
        """The targets a position can reach: the one flown (and, streaming, the one before).

        With trajectory guidance the next slot's segment starts at the previous
        target's schedule, when the vehicle is just getting there: it may still reach
        it (within the acceptance radius) on the next segment's first metres.
        """
        current = self._current
        if current is None or current.sent_at is None:
            return []
        previous = self.targets.get(current.slot - 1) if self._streaming else None
        if previous is not None and previous.sent_at is not None and previous.reached_at is None:
            return [previous, current]
        return [current]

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

    def _accepted_command(self, cmd: Command, now: float) -> list[Message]:
        purpose = cmd.purpose
        if purpose in ("interval", "echo"):
            return self._minor_answered(cmd, MAV_RESULT_ACCEPTED, now)
        if purpose == "guided" and self._phase == "mode":
            return self._limits_gate(now)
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

    def _refused_command(self, cmd: Command, result: int, now: float) -> list[Message]:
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
        if purpose in ("interval", "echo", "home"):
            self._event("status", now, text=f"{name} not accepted (MAV_RESULT {result})")
            return self._minor_answered(cmd, result, now)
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
        if self.echo_state != "streaming":
            self.echo_state, self.echo_reason = "streaming", None
        if self._stream_echo(msg, now):  # trajectory guidance: the setpoint stream's echo
            return []
        transit_m = self._transit_target()
        if transit_m is not None:
            lat_e7, lon_e7 = self._geodetic_e7(*transit_m)
            target = None
        elif self._state is FlightState.PREPARING and self._phase == "q0":
            lat_e7, lon_e7 = self._geodetic_e7(*self.start_enu_m)
        elif target is not None and target.sent_at is not None:
            lat_e7, lon_e7 = target.lat_e7, target.lon_e7
        else:
            return []
        alt_amsl = self._home_amsl() + self.settings.altitude_m
        if echo_matches(msg, lat_e7, lon_e7, alt_amsl):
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
        resent, ended = self.limits.poll(now)
        out += resent + self._limits_read(ended, now)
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
        out += self._stream_tick(now)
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
                    out += self._minor_answered(cmd, None, now)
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
        if self._phase == "boot":
            return self._fail(
                f"vehicle still booting after {self.settings.boot_timeout_s:g} s "
                "(HEARTBEAT system_status BOOT)",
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
        slot = self._current.slot if self._current is not None else 0
        if self.echo_state == "unavailable":
            if not self._echo_resent:
                self._echo_resent = True
                return self._resend(now, "no motion towards the target")
            return self._fail(
                f"target of slot {slot} not flown by the vehicle (no motion towards it within "
                f"{self.settings.echo_timeout_s:g} s of being sent; target echoes unavailable: "
                f"{self.echo_reason}; mode {self._vehicle_mode()})",
                now,
                kind="dropped",
            )
        if not self._echo_resent:
            # One re-send covers a lost message; a second silence is a drop.
            self._echo_resent = True
            return self._resend(now, "no POSITION_TARGET_GLOBAL_INT echo")
        if self.echo_state != "streaming":
            # Not one echo on this link although asked for: the vehicle does not
            # send them.  The re-sent target gets a motion check instead.
            self._echo_unavailable("no POSITION_TARGET_GLOBAL_INT came although asked for", now)
            self._echo_deadline = now + self.settings.echo_timeout_s
            self._check_motion(now)
            return []
        return self._fail(
            f"target of slot {slot} silently dropped by the vehicle "
            f"(no POSITION_TARGET_GLOBAL_INT echo; mode {self._vehicle_mode()})",
            now,
            kind="dropped",
        )

    def _probe_echo(self, now: float) -> None:
        """No echo at all within ``echo_timeout_s`` of the first target: none will come.

        ArduCopter streams its target, once asked, at the asked rate from the
        first target on; a vehicle that sent none by then does not send them.
        """
        first = self._first_target_at
        if self.px4 or self.echo_state not in ("unknown", "requested") or first is None:
            return
        if now - first >= self.settings.echo_timeout_s:
            self._echo_unavailable("no POSITION_TARGET_GLOBAL_INT came although asked for", now)
            if self._echo_deadline is not None:
                self._echo_deadline = max(self._echo_deadline, now + self.settings.echo_timeout_s)

    def _check_motion(self, now: float) -> None:
        """Without echoes, confirm the sent target by the vehicle's motion towards it.

        Confirmed once the vehicle is :data:`MOTION_CONFIRM_M` closer to the
        target than when it was sent, or within ``acceptance_radius_m`` of it.
        """
        if self.echo_state != "unavailable" or self._echo_deadline is None:
            return
        if self._sent_target_m is None:
            return
        distance = self._distance_to(self._sent_target_m)
        if distance is None:
            return
        if self._sent_distance_m is None:
            self._sent_distance_m = distance  # the first position after sending
            return
        closer = self._sent_distance_m - distance >= MOTION_CONFIRM_M
        if closer or distance <= self.settings.acceptance_radius_m:
            self._echo_deadline = None
            self._echo_resent = False
            if self._current is not None and self._current.target_m == self._sent_target_m:
                self._current.echoed = True
            self._event("status", now, text="target confirmed by the vehicle's motion")

    def _resend(self, now: float, why: str) -> list[Message]:
        """Re-send the GUIDED speed and the target being flown (a stream needs none)."""
        transit_m = self._transit_target()
        if transit_m is not None:
            out, _, _ = self._speed_and_target(transit_m, self.settings.max_speed_mps, now)
        elif self._streaming:
            return []
        elif self._state is FlightState.PREPARING and self._phase == "q0":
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
        reason, prev_m = reach_check(
            self.settings, self.decisions, self.start_enu_m, slot, target_m
        )
        return reason if reason is not None else self._run_check(prev_m, target_m)

    def decide(
        self,
        slot: int,
        target_enu_m: tuple[float, float],
        now: float,
        trajectory: dict[str, Any] | None = None,
    ) -> list[Message]:
        """The session decided slot ``slot`` (1..N): fly to its target.

        ``trajectory`` (trajectory guidance): the slot's planned segment,
        ``{"dt_s", "position_m", "velocity_mps", "acceleration_mps2"}`` from
        (slot-1) tau to slot tau; checked against V_max, A and J before it is
        kept (a failing one fails the flight like a refused target).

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
        target = point(target_enu_m, "target_enu_m")
        if slot in self.decisions or slot <= self._slot:
            return []
        if self.t1 is None:  # the flight's clock starts with slot 1's decision
            self.t1 = now - (slot - 1) * self.settings.slot_wall_s
        check = self._check_target(slot, target)
        if check is None:
            check = self._take_segment(slot, target, trajectory)
        self.decisions[slot] = target
        record = Target(slot, target, now, scheduled_at=self._scheduled(slot))
        self._track(record)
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
        if self.stream is not None:  # trajectory guidance: the stream follows the segment
            out: list[Message] = []
            self._stream_fly(latest, target.target_m, now)
            lat_e7, lon_e7 = self._geodetic_e7(*target.target_m)
        else:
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
        hover_at = self._current.target_m if action == "hover" and self._current else None
        out = self._stream_stop(now, hover_at)
        self._enter(FlightState.FINISHING, now)
        if action == "hover":
            self._enter(FlightState.DONE, now)
            return out
        # Done when the vehicle disarms on the ground (bounded).
        self._finish_deadline = now + self.settings.takeoff_timeout_s
        if action == "rtl" and self.transit_planner is not None and self.position_m is not None:
            return out + self._fly_home(now)
        return out + self._set_mode(self._action_mode(action), "finish", now)

    def _fly_home(self, now: float) -> list[Message]:
        """``finish: rtl`` with an airspace: the planned path home in GUIDED, then LAND."""
        assert self.position_m is not None
        here = (float(self.position_m[0]), float(self.position_m[1]))
        home = self.home_m if self.home_m is not None else here
        planner = self.transit_planner
        assert planner is not None
        transit = Transit.plan("home", planner, here, home)
        if transit is None:
            return self._land_here(
                f"no allowed path home from ({here[0]:.1f}, {here[1]:.1f}) to "
                f"({home[0]:.1f}, {home[1]:.1f})",
                now,
            )
        self._transit = transit
        return self._send_transit_leg(now)

    def abort(self, action: str, now: float, reason: str | None = None) -> list[Message]:
        """The operator takes the vehicle back: ``"hold"``, ``"rtl"`` or ``"land"``.

        ``reason``: why, when it is not the operator (a fleet flight holding this
        vehicle because of another, :mod:`mavlink_bridge.flight.fleet`).
        """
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
        self._enter(FlightState.ABORTED, now, reason or f"aborted by the operator: {action}")
        return out
