"""Guided flight of the mock copter: the commands and setpoints a live flight sends.

Functions over a :class:`~mavlink_bridge.mock.vehicle.VehicleSim`, kept out of
the mission code so that each can change alone.  The behaviour follows what
ArduCopter does (and PX4 with the ``px4`` flavour):

* ``MAV_CMD_COMPONENT_ARM_DISARM`` is refused with ``MAV_RESULT_FAILED`` and
  a STATUSTEXT reason while the vehicle boots or its estimator settles
  (ArduPilot: ``"Arm: Need Position Estimate"``) or in a mode that cannot arm; disarming in the air
  needs the force magic number 21196.
* ``MAV_CMD_NAV_TAKEOFF``: ArduPilot only in GUIDED and armed, param7 metres
  above home; PX4 switches to ``AUTO.TAKEOFF``, param7 AMSL, and holds
  (``AUTO.LOITER``) at the top.
* ``MAV_CMD_DO_CHANGE_SPEED`` sets the guided (or mission) ground speed in
  GUIDED / AUTO, capped at the vehicle's maximum; entering GUIDED resets it.
* ``SET_POSITION_TARGET_GLOBAL_INT`` (frames 5 and 6) is flown in GUIDED
  (PX4: OFFBOARD); in any other mode it is ignored without an answer, as
  ArduCopter does.  It is never answered at once: ArduCopter streams its
  target as ``POSITION_TARGET_GLOBAL_INT`` (frame 0, AMSL) only on a link that
  asked for message 87, at the rate asked (the autopilot's streams).
  A position-only target (type_mask 3576) is a place to stop; with the
  velocity and acceleration fields used (type_mask 3072: vx/afx north,
  vy/afy east, NED) it is one sample of a stream, tracked with feed-forward
  (:meth:`~mavlink_bridge.mock.vehicle.VehicleSim.track`).  Targets that
  ignore the position (velocity or acceleration only) are not modelled and
  ignored.
* ``MAV_CMD_DO_REPOSITION`` (COMMAND_INT): fly to x/y/z at param1 (ground
  speed, < 0 default); param2 bit 0 switches mode (ArduPilot GUIDED, PX4
  Hold).  PX4 reads z as AMSL whatever the frame says.
* ``MAV_CMD_SET_MESSAGE_INTERVAL``: param1 message id, param2 interval in
  microseconds of vehicle time (0 default, -1 off), per link as in
  ArduPilot (:func:`message_interval` on that link's table).

Guided targets are flown by ArduCopter's jerk-limited position shaping
(:mod:`mavlink_bridge.mock.poscontrol`) within WPNAV_SPEED (or the
DO_CHANGE_SPEED speed), WPNAV_ACCEL and PSC_JERK_XY; a target that arrives
in flight starts from the velocity and acceleration the vehicle has (a
vector: turning costs acceleration too), as in ArduCopter.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import pymap3d

from mavlink_bridge.codec import Message, mavlink

if TYPE_CHECKING:
    from mavlink_bridge.mock.vehicle import VehicleSim

MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_REPOSITION = 192
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
COMMANDS = frozenset(
    {
        MAV_CMD_NAV_TAKEOFF,
        MAV_CMD_DO_CHANGE_SPEED,
        MAV_CMD_DO_REPOSITION,
        MAV_CMD_COMPONENT_ARM_DISARM,
        MAV_CMD_SET_MESSAGE_INTERVAL,
    }
)
MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_FAILED = 0, 2, 4
MAV_SEVERITY_CRITICAL, MAV_SEVERITY_INFO = 2, 6
FORCE_DISARM_MAGIC = 21196
POSITION_ONLY_MASK = 3576
POSITION_IGNORED = 0b111  # type_mask bits 0-2: x, y, z ignored
VELOCITY_IGNORED = 0b111 << 3
ACCEL_IGNORED = 0b111 << 6
MAV_FRAME_GLOBAL = 0
GLOBAL_AMSL_FRAMES = frozenset({0, 5})
GLOBAL_RELATIVE_FRAMES = frozenset({3, 6})
GLOBAL_POSITION_INT_ID = 33
POSITION_TARGET_GLOBAL_INT_ID = 87
PX4_TAKEOFF_DEFAULT_M = 2.5
ON_GROUND_M = 0.1
# Modes that arm (ArduCopter: not AUTO/RTL/LAND without options; PX4: not Land/RTL).
ARMABLE = {
    "ardupilot": frozenset({"STABILIZE", "GUIDED", "LOITER"}),
    "px4": frozenset({"POSCTL", "AUTO.LOITER", "AUTO.TAKEOFF", "OFFBOARD"}),
}
NOT_READY_TEXT = {
    "ardupilot": "Arm: Need Position Estimate",
    "px4": "Arming denied: Resolve system health failures first",
}
MODE_TEXT = {"ardupilot": "Arm: Mode not armable", "px4": "Arming denied: mode not armable"}
GUIDED_MODE = {"ardupilot": "GUIDED", "px4": "OFFBOARD"}
HOLD_MODE = {"ardupilot": "LOITER", "px4": "AUTO.LOITER"}


def statustext(text: str, severity: int = MAV_SEVERITY_CRITICAL) -> Message:
    """A STATUSTEXT message (text truncated to the field's 50 bytes)."""
    return mavlink.MAVLink_statustext_message(severity, text.encode()[:50])


def _ack(command: int, result: int) -> Message:
    return mavlink.MAVLink_command_ack_message(command, result)


def command(sim: VehicleSim, msg: Message) -> list[Message]:
    """Handle a COMMAND_LONG / COMMAND_INT whose id is in :data:`COMMANDS`."""
    cmd = int(msg.command)
    if cmd == MAV_CMD_COMPONENT_ARM_DISARM:
        return _arm(sim, msg)
    if cmd == MAV_CMD_NAV_TAKEOFF:
        return _takeoff(sim, msg)
    if cmd == MAV_CMD_DO_CHANGE_SPEED:
        return _change_speed(sim, msg)
    if cmd == MAV_CMD_DO_REPOSITION:
        return _reposition(sim, msg)
    return message_interval(sim.message_intervals_s, msg)


def _arm(sim: VehicleSim, msg: Message) -> list[Message]:
    cmd = MAV_CMD_COMPONENT_ARM_DISARM
    if msg.param1 > 0.5:
        if sim.armed:
            return [_ack(cmd, MAV_RESULT_ACCEPTED)]
        if not sim.booted or not sim.armable:
            return [statustext(NOT_READY_TEXT[sim.flavor]), _ack(cmd, MAV_RESULT_FAILED)]
        if sim.mode not in ARMABLE[sim.flavor]:
            return [statustext(MODE_TEXT[sim.flavor]), _ack(cmd, MAV_RESULT_FAILED)]
        sim.armed = True
        return [_ack(cmd, MAV_RESULT_ACCEPTED)]
    if sim.enu[2] > ON_GROUND_M and round(msg.param2) != FORCE_DISARM_MAGIC:
        return [statustext("Disarm: not landed"), _ack(cmd, MAV_RESULT_FAILED)]
    sim.armed = False
    sim.stop()
    return [_ack(cmd, MAV_RESULT_ACCEPTED)]


def _takeoff(sim: VehicleSim, msg: Message) -> list[Message]:
    cmd = MAV_CMD_NAV_TAKEOFF
    if not sim.armed:
        return [_ack(cmd, MAV_RESULT_FAILED)]
    if sim.flavor == "ardupilot":
        if sim.mode != "GUIDED" or not math.isfinite(msg.param7) or msg.param7 <= 0:
            return [_ack(cmd, MAV_RESULT_FAILED)]
        up = float(msg.param7)
    else:
        up = (
            float(msg.param7) - sim.home.alt_m
            if math.isfinite(msg.param7)
            else PX4_TAKEOFF_DEFAULT_M
        )
        sim.mode = "AUTO.TAKEOFF"
        sim.running = False
    sim.climb_to(up)
    return [_ack(cmd, MAV_RESULT_ACCEPTED)]


def _change_speed(sim: VehicleSim, msg: Message) -> list[Message]:
    cmd = MAV_CMD_DO_CHANGE_SPEED
    if sim.mode not in ("GUIDED", "AUTO", "OFFBOARD", "AUTO.LOITER", "AUTO.MISSION"):
        return [_ack(cmd, MAV_RESULT_FAILED)]
    speed = float(msg.param2)
    if not math.isfinite(speed) or speed <= 0:
        return [_ack(cmd, MAV_RESULT_FAILED)]
    speed = min(speed, sim.max_speed_mps)
    if sim.mode in ("AUTO", "AUTO.MISSION"):
        sim.speed_m_s = speed
        sim.leg.speed_m_s = speed if sim.leg.seq is not None else sim.leg.speed_m_s
    else:
        sim.guided_speed_mps = speed
        if sim.leg.accelerates:
            sim.leg.speed_m_s = speed
    return [_ack(cmd, MAV_RESULT_ACCEPTED)]


def message_interval(intervals_s: dict[int, float], msg: Message) -> list[Message]:
    """SET_MESSAGE_INTERVAL into one link's table: seconds of vehicle time, inf off."""
    message_id, interval_us = int(msg.param1), float(msg.param2)
    if not math.isfinite(interval_us):
        return [_ack(MAV_CMD_SET_MESSAGE_INTERVAL, MAV_RESULT_FAILED)]
    if interval_us == 0:
        intervals_s.pop(message_id, None)
    elif interval_us < 0:
        intervals_s[message_id] = math.inf
    else:
        intervals_s[message_id] = interval_us / 1e6
    return [_ack(MAV_CMD_SET_MESSAGE_INTERVAL, MAV_RESULT_ACCEPTED)]


def _enu(sim: VehicleSim, lat_e7: int, lon_e7: int, up_m: float) -> tuple[float, float, float]:
    e, n, _ = pymap3d.geodetic2enu(
        lat_e7 / 1e7, lon_e7 / 1e7, 0.0, sim.home.lat_deg, sim.home.lon_deg, 0.0
    )
    return float(e), float(n), up_m


def _reposition(sim: VehicleSim, msg: Message) -> list[Message]:
    cmd = MAV_CMD_DO_REPOSITION
    if msg.get_type() != "COMMAND_INT":
        return [_ack(cmd, MAV_RESULT_DENIED)]  # a position needs COMMAND_INT
    if not sim.armed or sim.enu[2] <= ON_GROUND_M:
        return [_ack(cmd, MAV_RESULT_FAILED)]
    frame = int(msg.frame)
    if sim.flavor == "px4" or frame in GLOBAL_AMSL_FRAMES:  # PX4 reads z as AMSL
        up = float(msg.z) - sim.home.alt_m
    elif frame in GLOBAL_RELATIVE_FRAMES:
        up = float(msg.z)
    else:
        return [_ack(cmd, MAV_RESULT_DENIED)]
    change_mode = int(msg.param2) & 1
    guided = GUIDED_MODE[sim.flavor] if sim.flavor == "ardupilot" else HOLD_MODE[sim.flavor]
    if change_mode and sim.mode != guided:
        sim.set_mode_name(guided)
    elif sim.mode != guided:
        return [_ack(cmd, MAV_RESULT_DENIED)]
    speed = float(msg.param1)
    if math.isfinite(speed) and speed > 0:
        sim.guided_speed_mps = min(speed, sim.max_speed_mps)
    sim.fly_to(_enu(sim, int(msg.x), int(msg.y), up), int(msg.x), int(msg.y))
    return [_ack(cmd, MAV_RESULT_ACCEPTED)]


def position_target(sim: VehicleSim, msg: Message) -> bool:
    """SET_POSITION_TARGET_GLOBAL_INT: fly it in GUIDED (PX4: OFFBOARD), else ignore silently.

    Returns whether the target is flown; nothing is ever answered.
    """
    if sim.mode != GUIDED_MODE[sim.flavor] or not sim.armed:
        return False
    frame = int(msg.coordinate_frame)
    if frame in GLOBAL_AMSL_FRAMES:
        up = float(msg.alt) - sim.home.alt_m
    elif frame in GLOBAL_RELATIVE_FRAMES:
        up = float(msg.alt)
    else:
        return False  # terrain frames etc.: not modelled, ignored
    mask = int(msg.type_mask)
    if mask & POSITION_IGNORED:  # velocity/acceleration-only targets: not modelled
        return False
    lat_e7, lon_e7 = int(msg.lat_int), int(msg.lon_int)
    target = _enu(sim, lat_e7, lon_e7, up)
    if mask & VELOCITY_IGNORED == VELOCITY_IGNORED:
        sim.fly_to(target, lat_e7, lon_e7)
        return True
    velocity = (float(msg.vy), float(msg.vx))  # NED: vx north, vy east -> east, north
    accel = (0.0, 0.0)
    if mask & ACCEL_IGNORED != ACCEL_IGNORED:
        accel = (float(msg.afy), float(msg.afx))
    values = (*velocity, *accel)
    if not all(math.isfinite(v) for v in values):
        return False
    sim.track(target, lat_e7, lon_e7, velocity, accel)
    return True


def target_echo(sim: VehicleSim) -> Message:
    """POSITION_TARGET_GLOBAL_INT of the current guided target: frame 0, altitude AMSL."""
    assert sim.guided_target is not None
    lat_e7, lon_e7, up = sim.guided_target
    return mavlink.MAVLink_position_target_global_int_message(
        int(sim.time_s * 1000) & 0xFFFFFFFF,
        MAV_FRAME_GLOBAL,
        POSITION_ONLY_MASK,
        lat_e7,
        lon_e7,
        sim.home.alt_m + up,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    )
