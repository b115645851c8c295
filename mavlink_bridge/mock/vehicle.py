"""Kinematic copter for the mock autopilot: commands, modes and mission flight.

Mission legs are flown in straight lines at the commanded ground speed (no
acceleration: the mission timing tests pin that model); guided targets
(:mod:`mavlink_bridge.mock.guided`) are flown by ArduCopter's position
shaping (:mod:`mavlink_bridge.mock.poscontrol`) within the vehicle's
parameters (:class:`~mavlink_bridge.mock.params.VehicleParams`: WPNAV_SPEED,
WPNAV_ACCEL, PSC_JERK_XY, ANGLE_MAX): a position-only target is a place to
stop, a position + velocity + acceleration stream is tracked with
feed-forward.  The vehicle climbs at 2.5 m/s and descends at 1.5 m/s,
in a local
east-north-up frame at home converted with pymap3d.  Its clock runs
``speedup`` times faster than the wall clock and is advanced in small fixed
steps, so arrival times are exact to the step whatever the host's load;
``MISSION_ITEM_REACHED`` is preceded by a ``GLOBAL_POSITION_INT`` stamped
with the arrival time, and numbered as ArduCopter numbers it: home is seq 0,
and a NAV item followed by DO commands is reported by the last of them (the
DO commands complete in the same loop; see :meth:`VehicleSim._complete`).
Mission semantics follow ArduCopter: DO commands run when reached in
sequence, a waypoint's param1 is a hold in seconds, the mission ends
hovering at its last waypoint (or landed after LAND/RTL).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import pymap3d

from mavlink_bridge.codec import Message, mavlink
from mavlink_bridge.encoding import MissionItem, Origin, home_item
from mavlink_bridge.mock.params import VehicleParams
from mavlink_bridge.mock.poscontrol import PosControl, ShapingLimits

CLIMB_M_S = 2.5
DESCENT_M_S = 1.5
DEFAULT_SPEED_M_S = 5.0
MAX_SPEED_M_S = 15.0
ACCELERATION_M_S2 = 2.5
SIM_STEP_S = 0.01
GUIDED_TIMEOUT_S = 3.0  # GUID_TIMEOUT: a stream not renewed for this long stops there
SETTLED_M = 0.01  # a position target is reached once this close and this still (m, m/s)
ARRIVAL_M = 1e-6
COPTER_MODES = {"STABILIZE": 0, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9}
# PX4 custom_mode = main << 16 | sub << 24.
PX4_MODES = {
    "POSCTL": 3 << 16,
    "AUTO.MISSION": 4 << 16 | 4 << 24,
    "AUTO.LOITER": 4 << 16 | 3 << 24,
    "AUTO.RTL": 4 << 16 | 5 << 24,
    "AUTO.LAND": 4 << 16 | 6 << 24,
    "AUTO.TAKEOFF": 4 << 16 | 2 << 24,
    "OFFBOARD": 6 << 16,
}
MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_UNSUPPORTED, MAV_RESULT_FAILED = 0, 2, 3, 4
MISSION_STATE_NO_MISSION, MISSION_STATE_NOT_STARTED, MISSION_STATE_ACTIVE = 1, 2, 3
MISSION_STATE_COMPLETE = 5
MAV_CMD_DO_FIRST = 176  # DO commands (176 and up) complete at once


@dataclass
class _Leg:
    """What the vehicle is doing: fly to a point, hold, or nothing."""

    target: tuple[float, float, float] | None = None
    speed_m_s: float = DEFAULT_SPEED_M_S
    hold_until_s: float | None = None
    seq: int | None = None
    lands: bool = False
    guided: bool = False
    accelerates: bool = False
    stream: bool = False  # a position + velocity + acceleration stream (type_mask 3072)


class VehicleSim:
    """State and dynamics of the mock copter.

    Parameters
    ----------
    flavor : {"ardupilot", "px4"}
    home : Origin
        Where the vehicle sits at boot.
    max_speed_mps : float
        Commanded speeds above this are capped.
    acceleration_mps2 : float
        WPNAV_ACCEL of guided legs, m/s^2 (when ``params`` is not given).
    params : VehicleParams, optional
        The guided limits (WPNAV_SPEED, WPNAV_ACCEL, PSC_JERK_XY, ANGLE_MAX,
        GUID_OPTIONS); read every step, so a PARAM_SET applies at once.
    """

    def __init__(
        self,
        flavor: str,
        home: Origin,
        *,
        max_speed_mps: float = MAX_SPEED_M_S,
        acceleration_mps2: float = ACCELERATION_M_S2,
        params: VehicleParams | None = None,
    ) -> None:
        self.params = params if params is not None else VehicleParams(accel_mps2=acceleration_mps2)
        self.flavor = flavor
        self.home = home
        self.time_s = 0.0
        self.enu = [0.0, 0.0, 0.0]
        self.armed = False
        self.mode = "STABILIZE" if flavor == "ardupilot" else "POSCTL"
        self.items: list[MissionItem] = []
        self.current = 0
        self.running = False
        self.complete = False
        self.speed_m_s = DEFAULT_SPEED_M_S
        self.leg = _Leg()
        self.outbox: list[Message] = []
        self.booted = False
        self.armable = True  # False while the estimator settles after boot
        self.current_changed = True
        self.max_speed_mps = max_speed_mps
        self.guided_speed_mps = self._default_guided_speed()
        # (lat * 1e7, lon * 1e7, metres above home) of the guided target.
        self.guided_target: tuple[int, int, float] | None = None
        self.message_intervals_s: dict[int, float] = {}
        # Velocity east/north/up (m/s) on guided legs: kept when a new target
        # arrives, as ArduCopter's position controller keeps it.
        self.velocity_mps = [0.0, 0.0, 0.0]
        self.accel_en = [0.0, 0.0]  # horizontal acceleration of the shaping, m/s^2
        self._control: PosControl | None = None
        self._stream_at_s = 0.0  # vehicle time of the last stream sample

    @property
    def acceleration_mps2(self) -> float:
        """The horizontal acceleration guided legs use (WPNAV_ACCEL within ANGLE_MAX)."""
        return self.params.horizontal_accel_mps2

    def _default_guided_speed(self) -> float:
        # ArduCopter starts GUIDED at WPNAV_SPEED (capped at the vehicle's maximum).
        return min(self.params.speed_mps, self.max_speed_mps)

    @property
    def ground_speed_mps(self) -> float:
        """Speed along the guided leg (norm of the velocity), m/s."""
        return math.sqrt(sum(v * v for v in self.velocity_mps))

    # -- telemetry -------------------------------------------------------------
    def position_msg(self) -> Message:
        """GLOBAL_POSITION_INT at the vehicle's clock (velocity north/east/down, cm/s)."""
        lat, lon, alt = pymap3d.enu2geodetic(
            *self.enu, self.home.lat_deg, self.home.lon_deg, self.home.alt_m
        )
        east, north, up = self.velocity_mps
        return mavlink.MAVLink_global_position_int_message(
            int(self.time_s * 1000) & 0xFFFFFFFF,
            round(float(lat) * 1e7),
            round(float(lon) * 1e7),
            round(float(alt) * 1000),
            round(self.enu[2] * 1000),
            round(north * 100),
            round(east * 100),
            round(-up * 100),
            65535,
        )

    def heartbeat(self, boot: bool) -> Message:
        """HEARTBEAT: quadrotor, ArduPilot or PX4, BOOT / STANDBY / ACTIVE."""
        state = 1 if boot else (4 if self.armed else 3)
        base = 1 | (128 if self.armed else 0)  # custom mode enabled, armed flag
        if self.flavor == "ardupilot":
            return mavlink.MAVLink_heartbeat_message(2, 3, base, COPTER_MODES[self.mode], state, 3)
        return mavlink.MAVLink_heartbeat_message(2, 12, base, PX4_MODES[self.mode], state, 3)

    def home_msg(self) -> Message:
        """HOME_POSITION."""
        h = self.home
        return mavlink.MAVLink_home_position_message(
            round(h.lat_deg * 1e7),
            round(h.lon_deg * 1e7),
            round(h.alt_m * 1000),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
        )

    def mission_current_msg(self) -> Message:
        """MISSION_CURRENT with total and state."""
        if not self.items:
            state = MISSION_STATE_NO_MISSION
        elif self.complete:
            state = MISSION_STATE_COMPLETE
        else:
            state = MISSION_STATE_ACTIVE if self.running else MISSION_STATE_NOT_STARTED
        return mavlink.MAVLink_mission_current_message(self.current, len(self.items), state, 0)

    def home_item(self) -> MissionItem:
        """Home as ArduPilot reports it at seq 0 (zeros before the vehicle has a position)."""
        if not self.booted:
            return MissionItem(0, 0, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0)
        return replace(home_item(self.home), current=0, z=round(self.home.alt_m, 2))

    # -- commands ----------------------------------------------------------------
    def _ack(self, command: int, result: int) -> Message:
        return mavlink.MAVLink_command_ack_message(command, result)

    def set_mode(self, custom_mode: int) -> bool:
        """Switch to a custom mode; False if unknown."""
        table = COPTER_MODES if self.flavor == "ardupilot" else PX4_MODES
        names = [name for name, number in table.items() if number == int(custom_mode)]
        if not names:
            return False
        return self.set_mode_name(names[0])

    def set_mode_name(self, name: str) -> bool:
        """Switch to mode ``name`` (a key of the flavour's mode table)."""
        if name in ("AUTO", "AUTO.MISSION"):
            return self.start_mission()
        if name == self.mode:
            return True  # ArduCopter: no re-initialisation for the same mode
        self.mode, self.running = name, False
        self.guided_target = None
        self.velocity_mps = [0.0, 0.0, 0.0]
        self.accel_en, self._control = [0.0, 0.0], None
        if name == "GUIDED":
            self.guided_speed_mps = self._default_guided_speed()  # ArduCopter resets it
        if name in ("LAND", "AUTO.LAND"):
            self.leg = _Leg((self.enu[0], self.enu[1], 0.0), DESCENT_M_S, lands=True)
        elif name in ("RTL", "AUTO.RTL"):
            self._fly_home()
        else:
            self.leg = _Leg()
        return True

    def command(self, msg: Message) -> list[Message]:
        """Handle COMMAND_LONG; returns COMMAND_ACK (and any requested message).

        The guided commands (:data:`mavlink_bridge.mock.guided.COMMANDS`) are
        answered by :func:`mavlink_bridge.mock.guided.command`, which the
        autopilot calls instead (that module builds on this one, not the
        other way round).
        """
        cmd = int(msg.command)
        if cmd == 176:  # DO_SET_MODE
            mode = (
                int(msg.param2)
                if self.flavor == "ardupilot"
                else int(msg.param2) << 16 | int(msg.param3) << 24
            )
            return [
                self._ack(cmd, MAV_RESULT_ACCEPTED if self.set_mode(mode) else MAV_RESULT_FAILED)
            ]
        if cmd == 300:  # MISSION_START
            ok = self.armed and self.start_mission(int(msg.param1))
            return [self._ack(cmd, MAV_RESULT_ACCEPTED if ok else MAV_RESULT_FAILED)]
        if cmd == 512 and int(msg.param1) == 242:  # REQUEST_MESSAGE HOME_POSITION
            return [self._ack(cmd, MAV_RESULT_ACCEPTED), self.home_msg()]
        if cmd in (520, 512) and int(msg.param1) in (148, 1):  # autopilot capabilities
            caps = 4 | 8192  # MISSION_INT | MAVLINK2
            version = mavlink.MAVLink_autopilot_version_message(
                caps,
                0x04070000,
                0,
                0,
                0,
                [0] * 8,
                [0] * 8,
                [0] * 8,
                0,
                0,
                1,
            )
            return [self._ack(cmd, MAV_RESULT_ACCEPTED), version]
        return [self._ack(cmd, MAV_RESULT_UNSUPPORTED)]

    # -- guided flight (commands in mavlink_bridge.mock.guided) --------------------
    def stop(self) -> None:
        """Stop where the vehicle is (hold position)."""
        self.leg = _Leg()
        self.velocity_mps = [0.0, 0.0, 0.0]
        self.accel_en, self._control = [0.0, 0.0], None

    def climb_to(self, up_m: float) -> None:
        """Climb (or descend) vertically to ``up_m`` above home."""
        self.velocity_mps = [0.0, 0.0, 0.0]  # the climb is modelled at constant rate
        self.accel_en, self._control = [0.0, 0.0], None
        self.leg = _Leg((self.enu[0], self.enu[1], up_m), CLIMB_M_S, guided=True)

    def fly_to(self, target_enu: tuple[float, float, float], lat_e7: int, lon_e7: int) -> None:
        """Fly to a position-only guided target at the guided speed: a place to stop.

        The velocity and acceleration the vehicle has are kept: a target that
        arrives in flight is turned towards within the acceleration and jerk
        limits, not at once.
        """
        self._guided_leg(target_enu, lat_e7, lon_e7)
        assert self._control is not None
        self._control.set_input([target_enu[0], target_enu[1]])

    def track(
        self,
        target_enu: tuple[float, float, float],
        lat_e7: int,
        lon_e7: int,
        velocity_en: tuple[float, float],
        accel_en: tuple[float, float],
    ) -> None:
        """One sample of a position + velocity + acceleration stream (east, north).

        The input moves on with the sample's velocity and acceleration until
        the next one; a stream not renewed for :data:`GUIDED_TIMEOUT_S`
        (GUID_TIMEOUT) stops where its input then is, as ArduCopter does.
        """
        self._guided_leg(target_enu, lat_e7, lon_e7)
        assert self._control is not None
        self.leg.stream = True
        self._stream_at_s = self.time_s
        self._control.set_input(
            [target_enu[0], target_enu[1]], list(velocity_en), list(accel_en)
        )

    def _guided_leg(self, target_enu: tuple[float, float, float], lat_e7: int, lon_e7: int) -> None:
        self.guided_target = (lat_e7, lon_e7, target_enu[2])
        speed = min(self.guided_speed_mps, self.max_speed_mps)
        self.leg = _Leg(target_enu, speed, guided=True, accelerates=True)
        if self._control is None:
            self._control = PosControl(
                [self.enu[0], self.enu[1]], [self.velocity_mps[0], self.velocity_mps[1]]
            )
            self._control.acc = list(self.accel_en)

    def set_current(self, seq: int) -> None:
        """MISSION_SET_CURRENT: jump to ``seq``."""
        if 0 <= seq < len(self.items):
            self.current = seq
            self.current_changed = True
            if self.running:
                self._begin_item()

    def mission_changed(self, items: list[MissionItem]) -> None:
        """The stored mission was replaced."""
        self.items = list(items)
        self.complete = False
        if not self.running:
            self.current = 1 if self.flavor == "ardupilot" and len(items) > 1 else 0
        self.current_changed = True

    def start_mission(self, first: int = 0) -> bool:
        """Enter AUTO and fly the mission from ``first`` (ArduPilot skips home)."""
        start = max(first, 1 if self.flavor == "ardupilot" else 0)
        if start >= len(self.items):
            return False
        self.mode = "AUTO" if self.flavor == "ardupilot" else "AUTO.MISSION"
        self.running, self.complete = True, False
        self.current = start
        self.current_changed = True
        self._begin_item()
        return True

    # -- dynamics ----------------------------------------------------------------
    def _enu_of(self, item: MissionItem) -> tuple[float, float, float]:
        if item.x == 0 and item.y == 0:
            east, north = self.enu[0], self.enu[1]
        else:
            e, n, _ = pymap3d.geodetic2enu(
                item.x / 1e7, item.y / 1e7, 0.0, self.home.lat_deg, self.home.lon_deg, 0.0
            )
            east, north = float(e), float(n)
        up = item.z - self.home.alt_m if item.frame in (0, 5) else item.z
        return east, north, up

    def _fly_home(self) -> None:
        self.leg = _Leg((0.0, 0.0, self.enu[2]), self.speed_m_s, seq=self.leg.seq)
        self.leg.lands = True

    def _begin_item(self) -> None:
        # Run DO commands in sequence until a NAV command becomes the leg.
        while self.current < len(self.items):
            item = self.items[self.current]
            if item.command == 178:  # DO_CHANGE_SPEED
                if item.param2 > 0:
                    self.speed_m_s = item.param2
                self.current += 1
                continue
            self.current_changed = True
            if item.command == 22:
                self.leg = _Leg((self.enu[0], self.enu[1], item.z), CLIMB_M_S, seq=self.current)
            elif item.command == 16:
                self.leg = _Leg(self._enu_of(item), self.speed_m_s, seq=self.current)
            elif item.command == 21:
                east, north, _ = self._enu_of(item)
                self.leg = _Leg((east, north, self.enu[2]), self.speed_m_s, seq=self.current)
                self.leg.lands = True
            elif item.command == 20:
                self.leg = _Leg((0.0, 0.0, self.enu[2]), self.speed_m_s, seq=self.current)
                self.leg.lands = True
            else:
                self.current += 1
                continue
            return
        self.running, self.complete = False, True
        self.leg = _Leg()
        self.current = max(len(self.items) - 1, 0)

    def _reached(self, at_s: float) -> None:
        leg = self.leg
        if leg.lands and self.enu[2] > ARRIVAL_M:
            leg.target, leg.speed_m_s = (self.enu[0], self.enu[1], 0.0), DESCENT_M_S
            return
        if leg.lands:
            self.armed = False
        if leg.guided:
            saved, self.time_s = self.time_s, at_s
            self.outbox.append(self.position_msg())
            self.time_s = saved
            if self.mode == "AUTO.TAKEOFF":
                self.mode = "AUTO.LOITER"  # PX4 holds at the top of a take-off
            self.leg = _Leg()
            return
        if leg.seq is None or not self.running:
            self.leg = _Leg()
            return
        item = self.items[leg.seq]
        hold = item.param1 if item.command == 16 and not math.isnan(item.param1) else 0.0
        if hold > 0:
            # ArduCopter reports a waypoint with a hold on arrival, and again when it completes.
            self._report_reached(leg.seq, at_s)
            leg.target, leg.hold_until_s = None, at_s + hold
        else:
            self._complete(leg.seq, at_s)

    def _report_reached(self, seq: int, at_s: float) -> None:
        saved, self.time_s = self.time_s, at_s
        self.outbox += [self.position_msg(), mavlink.MAVLink_mission_item_reached_message(seq)]
        self.time_s = saved

    def _complete(self, seq: int, at_s: float) -> None:
        """The NAV item ``seq`` is done: report it as ArduCopter does, then go on.

        ArduCopter runs the DO commands that follow a completed NAV command in
        the same loop, and each completed command overwrites the one pending
        MISSION_ITEM_REACHED: the report names the last of those DO commands
        (a waypoint followed by DO_CHANGE_SPEED at 3 is reported as 3).
        """
        last = seq
        while (
            self.flavor == "ardupilot"
            and last + 1 < len(self.items)
            and self.items[last + 1].command >= MAV_CMD_DO_FIRST
        ):
            last += 1
        self._report_reached(last, at_s)
        self._advance()

    def _advance(self) -> None:
        self.current += 1
        self._begin_item()

    def step(self, dt_s: float) -> None:
        """Advance the vehicle clock by ``dt_s`` (vehicle seconds), in fixed sub-steps."""
        end = self.time_s + dt_s
        while self.time_s < end - 1e-12:
            budget = min(SIM_STEP_S, end - self.time_s)
            self._substep(budget)

    def _substep(self, dt: float) -> None:
        t0 = self.time_s
        leg = self.leg
        if leg.hold_until_s is not None:
            if t0 + dt >= leg.hold_until_s:
                used = max(leg.hold_until_s - t0, 0.0)
                leg.hold_until_s = None
                self.time_s = t0 + used
                if leg.seq is not None:
                    self._complete(leg.seq, self.time_s)
                else:
                    self._advance()
                return
            self.time_s = t0 + dt
            return
        if leg.target is None or not self.armed:
            self.time_s = t0 + dt
            return
        if leg.accelerates:
            self._guided_substep(dt)
            return
        delta = [leg.target[i] - self.enu[i] for i in range(3)]
        dist = math.sqrt(sum(d * d for d in delta))
        if dist <= leg.speed_m_s * dt or dist < ARRIVAL_M:
            used = dist / leg.speed_m_s if leg.speed_m_s > 0 else 0.0
            self.enu = list(leg.target)
            self.time_s = t0 + used
            self._reached(self.time_s)
            if used <= 0 and self.leg is leg and leg.target is not None:
                self.time_s = t0 + dt  # nothing moved: never spin at one instant
            return
        scale = leg.speed_m_s * dt / dist
        self.enu = [self.enu[i] + delta[i] * scale for i in range(3)]
        self.time_s = t0 + dt

    def _guided_substep(self, dt: float) -> None:
        # ArduCopter's position shaping (mavlink_bridge.mock.poscontrol) moves
        # the horizontal state; the height follows at the climb / descent rate.
        leg, control, p = self.leg, self._control, self.params
        assert leg.target is not None and control is not None
        t0 = self.time_s
        if leg.stream and t0 - self._stream_at_s > GUIDED_TIMEOUT_S:
            control.stop_input()
            leg.stream = False
        control.pos = [self.enu[0], self.enu[1]]
        control.step(dt, ShapingLimits(leg.speed_m_s, self.acceleration_mps2, p.jerk_mps3))
        dz = leg.target[2] - self.enu[2]
        rate = CLIMB_M_S if dz > 0 else DESCENT_M_S
        braking = math.sqrt(2.0 * self.acceleration_mps2 * abs(dz))
        vz = math.copysign(min(rate, braking, abs(dz) / dt), dz)
        self.enu = [control.pos[0], control.pos[1], self.enu[2] + vz * dt]
        self.velocity_mps = [control.vel[0], control.vel[1], vz]
        self.accel_en = list(control.acc)
        self.time_s = t0 + dt
        if not leg.stream and control.settled(SETTLED_M) and abs(dz) <= SETTLED_M:
            self.enu = [control.in_pos[0], control.in_pos[1], leg.target[2]]
            self.velocity_mps = [0.0, 0.0, 0.0]
            self.accel_en, self._control = [0.0, 0.0], None
            self._reached(self.time_s)
