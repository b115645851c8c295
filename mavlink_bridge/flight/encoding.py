"""The guided-control encoding of a live flight, for ArduPilot and PX4: numbers and messages.

Pure functions and one record (:class:`Command`) that the controller
(:mod:`mavlink_bridge.flight.controller`) uses to build what it sends and to read what
the vehicle echoes; no state of the flight lives here.

ArduPilot (the default): ``MAV_CMD_DO_CHANGE_SPEED`` (param1 = 1 ground
speed, param2 = the speed, param3 = -1 throttle unchanged), then
``SET_POSITION_TARGET_GLOBAL_INT`` in frame 6
(``MAV_FRAME_GLOBAL_RELATIVE_ALT_INT``) with type_mask 3576 (position only),
lat/lon * 1e7 and the altitude above home; echoed as
``POSITION_TARGET_GLOBAL_INT`` in frame 0 (AMSL).  PX4:
``MAV_CMD_DO_REPOSITION`` as COMMAND_INT (param1 = ground speed, param2 = 1
change mode, frame 0, z = home AMSL + altitude).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pymap3d

from mavlink_bridge.codec import Message, mavlink
from mavlink_bridge.encoding import Origin

__all__ = [
    "COPTER_MODES",
    "PX4_MODE_PARAMS",
    "Command",
    "change_speed",
    "echo_matches",
    "enu_of",
    "geodetic_e7",
    "mode_key",
    "mode_name",
    "mode_params",
    "new_command",
    "position_target",
    "reposition",
    "takeoff_params",
]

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
POSITION_TARGET_GLOBAL_INT_ID = 87.0
MAV_STATE_BOOT = 1
HOME_POSITION_ID = 242.0
COPTER_MODES = {
    "STABILIZE": 0,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "LAND": 9,
    "BRAKE": 17,  # a fence action (FENCE_ACTION 4)
}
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


@dataclass
class Command:
    """One COMMAND_LONG / COMMAND_INT awaiting its COMMAND_ACK."""

    command: int
    params: list[float]
    name: str
    purpose: str
    sent_at: float
    tries: int = 1
    confirmation: int = 0
    as_int: tuple[int, int, int, float] | None = None  # frame, x, y, z for COMMAND_INT

    def message(self, target_system: int, target_component: int) -> Message:
        """The command as sent (again): COMMAND_INT when it has a position, else COMMAND_LONG."""
        ts, tc = target_system, target_component
        if self.as_int is not None:
            frame, x, y, z = self.as_int
            p = self.params
            return mavlink.MAVLink_command_int_message(
                ts, tc, frame, self.command, 0, 0, p[0], p[1], p[2], p[3], x, y, z
            )
        return mavlink.MAVLink_command_long_message(
            ts, tc, self.command, self.confirmation, *self.params
        )


def new_command(
    command: int,
    params: list[float],
    name: str,
    purpose: str,
    now: float,
    *,
    as_int: tuple[int, int, int, float] | None = None,
) -> Command:
    """A :class:`Command` with its params padded to seven."""
    cmd = Command(command, [*params, *[0.0] * (7 - len(params))], name, purpose, now)
    cmd.as_int = as_int
    return cmd


def change_speed(speed_mps: float, now: float) -> Command:
    """ArduPilot's ``MAV_CMD_DO_CHANGE_SPEED``: ground speed, throttle unchanged."""
    return new_command(
        MAV_CMD_DO_CHANGE_SPEED,
        [SPEED_TYPE_GROUND, speed_mps, -1.0, 0.0],
        "DO_CHANGE_SPEED",
        "speed",
        now,
    )


def reposition(speed_mps: float, lat_e7: int, lon_e7: int, z_amsl_m: float, now: float) -> Command:
    """PX4's ``MAV_CMD_DO_REPOSITION`` (COMMAND_INT, frame 0, z AMSL, change mode)."""
    return new_command(
        MAV_CMD_DO_REPOSITION,
        [speed_mps, MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0.0, math.nan],
        "DO_REPOSITION",
        "target",
        now,
        as_int=(MAV_FRAME_GLOBAL, lat_e7, lon_e7, z_amsl_m),
    )


def position_target(
    target_system: int, target_component: int, lat_e7: int, lon_e7: int, altitude_m: float
) -> Message:
    """ArduPilot's ``SET_POSITION_TARGET_GLOBAL_INT``: frame 6, position only, above home."""
    return mavlink.MAVLink_set_position_target_global_int_message(
        0,
        target_system,
        target_component,
        MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        POSITION_ONLY_TYPE_MASK,
        lat_e7,
        lon_e7,
        altitude_m,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    )


def takeoff_params(px4: bool, altitude_m: float, home_amsl_m: float) -> list[float]:
    """``MAV_CMD_NAV_TAKEOFF`` params: ArduPilot metres above home, PX4 AMSL."""
    if px4:
        return [0.0, 0.0, 0.0, math.nan, math.nan, math.nan, home_amsl_m + altitude_m]
    return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, altitude_m]


def echo_matches(msg: Message, lat_e7: int, lon_e7: int, alt_amsl_m: float) -> bool:
    """A POSITION_TARGET_GLOBAL_INT echo is the target sent (ArduPilot answers in frame 0)."""
    return (
        int(msg.coordinate_frame) in (MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_INT)
        and abs(int(msg.lat_int) - lat_e7) <= ECHO_TOLERANCE_E7
        and abs(int(msg.lon_int) - lon_e7) <= ECHO_TOLERANCE_E7
        and abs(float(msg.alt) - alt_amsl_m) <= ECHO_TOLERANCE_ALT_M
    )


def mode_params(mode: str, px4: bool) -> list[float]:
    """``MAV_CMD_DO_SET_MODE`` params of a mode (ArduCopter's number, PX4's main/sub mode)."""
    if px4:
        main, sub = PX4_MODE_PARAMS[mode]
        return [MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub]
    return [MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_MODES[mode]]


def mode_key(mode: str, px4: bool) -> str:
    """A mode name made unique across the flavours (``px4:HOLD``, ``GUIDED``)."""
    return f"px4:{mode}" if px4 else mode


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


def geodetic_e7(origin: Origin, east_m: float, north_m: float) -> tuple[int, int]:
    """A plan point [east, north] m as lat/lon * 1e7 (pymap3d, from the flight's origin)."""
    lat, lon, _ = pymap3d.enu2geodetic(east_m, north_m, 0.0, origin.lat_deg, origin.lon_deg, 0.0)
    return round(float(lat) * 1e7), round(float(lon) * 1e7)


def enu_of(origin: Origin, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """A reported position as [east, north] m of the flight's origin."""
    e, n, _ = pymap3d.geodetic2enu(lat_deg, lon_deg, 0.0, origin.lat_deg, origin.lon_deg, 0.0)
    return float(e), float(n)
