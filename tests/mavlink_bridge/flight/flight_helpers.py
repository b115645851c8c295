"""A scripted vehicle for FlightController tests: real MAVLink bytes, a fake clock."""

from __future__ import annotations

import math
from typing import Any

import pymap3d

from mavlink_bridge.codec import Codec, Message, mavlink
from mavlink_bridge.flight import FlightController, FlightSettings
from tests.mavlink_bridge.bridge_helpers import ORIGIN

COPTER = {"STABILIZE": 0, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9}
# What ArduCopter 4.6 and PX4 answer by default (value as sent, MAV_PARAM_TYPE).
ARDUCOPTER_46_PARAMS = {
    "WPNAV_SPEED": (1000.0, 9),
    "WPNAV_ACCEL": (250.0, 9),
    "PSC_JERK_XY": (5.0, 9),
    "ANGLE_MAX": (4500.0, 4),
    "GUID_OPTIONS": (0.0, 6),
}
PX4_PARAMS = {
    "MPC_XY_VEL_MAX": (12.0, 9),
    "MPC_ACC_HOR": (3.0, 9),
    "MPC_JERK_AUTO": (4.0, 9),
    "MPC_TILTMAX_AIR": (45.0, 9),
}
PX4 = {
    "POSCTL": (3, 0),
    "TAKEOFF": (4, 2),
    "HOLD": (4, 3),
    "RTL": (4, 5),
    "LAND": (4, 6),
    "OFFBOARD": (6, 0),
}


def settings(**kw: Any) -> FlightSettings:
    base: dict[str, Any] = {
        "altitude_m": 30.0,
        "max_speed_mps": 5.0,
        "slot_duration_s": 10.0,
        "slots": 4,
    }
    return FlightSettings(**{**base, **kw})


class ScriptedVehicle:
    """Answers a controller's commands the way ArduCopter (or PX4) would, on demand.

    Messages go through real MAVLink 2 framing (so source ids are set).  The
    vehicle does not move by itself: tests put it where they want with
    :meth:`at`.
    """

    def __init__(self, flavor: str = "ardupilot", home_alt_m: float = ORIGIN.alt_m) -> None:
        self.flavor = flavor
        self.mode = "STABILIZE" if flavor == "ardupilot" else "POSCTL"
        self.armed = False
        self.home_alt_m = home_alt_m
        self.enu = (0.0, 0.0, 0.0)
        self.velocity_enu = (0.0, 0.0, 0.0)  # m/s, reported in GLOBAL_POSITION_INT
        self.refuse_arm: list[str] = []  # STATUSTEXT reasons; one is used per refusal
        self.echo = True
        self.system_status = 3  # MAV_STATE_STANDBY (1: BOOT)
        self.sent: list[Message] = []  # everything the controller sent, in order
        # PARAM_REQUEST_READ answers: name -> (value, param_type); unknown names: silence.
        self.params: dict[str, tuple[float, int]] = (
            dict(ARDUCOPTER_46_PARAMS) if flavor == "ardupilot" else dict(PX4_PARAMS)
        )
        self._tx = Codec(1, 1)
        self._rx = Codec(255, 190)

    def _wire(self, msg: Message) -> Message:
        return self._rx.feed(self._tx.pack(msg))[0]

    def heartbeat(self) -> Message:
        base = 1 | (128 if self.armed else 0)
        if self.flavor == "ardupilot":
            return self._wire(
                mavlink.MAVLink_heartbeat_message(
                    2, 3, base, COPTER[self.mode], self.system_status, 3
                )
            )
        main, sub = PX4[self.mode]
        return self._wire(
            mavlink.MAVLink_heartbeat_message(2, 12, base, main << 16 | sub << 24, 3, 3)
        )

    def position(self) -> Message:
        e, n, u = self.enu
        ve, vn, vu = self.velocity_enu
        lat, lon, alt = pymap3d.enu2geodetic(e, n, u, ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m)
        return self._wire(
            mavlink.MAVLink_global_position_int_message(
                0,
                round(lat * 1e7),
                round(lon * 1e7),
                round(alt * 1000),
                round(u * 1000),
                round(vn * 100),
                round(ve * 100),
                round(-vu * 100),
                65535,
            )
        )

    def home(self) -> Message:
        return self._wire(
            mavlink.MAVLink_home_position_message(
                round(ORIGIN.lat_deg * 1e7),
                round(ORIGIN.lon_deg * 1e7),
                round(self.home_alt_m * 1000),
                0,
                0,
                0,
                [1, 0, 0, 0],
                0,
                0,
                0,
            )
        )

    def param_value(self, raw_name: Any) -> list[Message]:
        name = raw_name.decode() if isinstance(raw_name, bytes) else str(raw_name)
        name = name.rstrip("\x00")
        if name not in self.params:
            return []
        value, ptype = self.params[name]
        index = sorted(self.params).index(name)
        return [
            self._wire(
                mavlink.MAVLink_param_value_message(
                    name.encode(), value, ptype, len(self.params), index
                )
            )
        ]

    def text(self, text: str) -> Message:
        return self._wire(mavlink.MAVLink_statustext_message(2, text.encode()))

    def ack(self, command: int, result: int = 0) -> Message:
        return self._wire(mavlink.MAVLink_command_ack_message(command, result))

    def at(self, east_m: float, north_m: float, up_m: float) -> None:
        self.enu = (east_m, north_m, up_m)

    def answer(self, out: list[Message]) -> list[Message]:
        """The vehicle's answers to ``out`` (what the controller just sent)."""
        replies: list[Message] = []
        for msg in out:
            self.sent.append(msg)
            kind = msg.get_type()
            if kind in ("COMMAND_LONG", "COMMAND_INT"):
                replies += self._command(msg)
            elif kind == "PARAM_REQUEST_READ":
                replies += self.param_value(msg.param_id)
            elif kind == "SET_POSITION_TARGET_GLOBAL_INT" and self.echo and self.mode == "GUIDED":
                replies.append(
                    self._wire(
                        mavlink.MAVLink_position_target_global_int_message(
                            0,
                            0,
                            3576,
                            msg.lat_int,
                            msg.lon_int,
                            self.home_alt_m + msg.alt,
                            0,
                            0,
                            0,
                            0,
                            0,
                            0,
                            0,
                            0,
                        )
                    )
                )
        return replies

    def _command(self, msg: Message) -> list[Message]:
        cmd = int(msg.command)
        if cmd == 400 and msg.param1 == 1:
            if self.refuse_arm:
                return [self.text(self.refuse_arm.pop(0)), self.ack(cmd, 4)]
            self.armed = True
        elif cmd == 176:
            if self.flavor == "ardupilot":
                self.mode = next(k for k, v in COPTER.items() if v == int(msg.param2))
            else:
                pair = (int(msg.param2), int(msg.param3))
                self.mode = next(k for k, v in PX4.items() if v == pair)
        elif cmd == 22 and self.flavor == "px4":
            self.mode = "TAKEOFF"
        elif cmd == 512:
            return [self.ack(cmd), self.home()]
        return [self.ack(cmd)]


def run(c: FlightController, v: ScriptedVehicle, out: list[Message], now: float) -> list[Message]:
    """Feed the vehicle's answers to ``out`` back until nothing more is sent; return all sent."""
    sent = list(out)
    pending = v.answer(out)
    while pending:
        msg = pending.pop(0)
        more = c.receive(msg, now)
        sent += more
        pending += v.answer(more)
    return sent


def feed(c: FlightController, v: ScriptedVehicle, msg: Message, now: float) -> list[Message]:
    return run(c, v, c.receive(msg, now), now)


def of(messages: list[Message], kind: str, command: int | None = None) -> list[Message]:
    return [
        m
        for m in messages
        if m.get_type() == kind and (command is None or int(m.command) == command)
    ]


def fly_to_ready(
    c: FlightController, v: ScriptedVehicle, now: float, q0: tuple[float, float] = (0.0, 0.0)
) -> list[Message]:
    """Walk preparing -> ready with a cooperative vehicle; return everything sent."""
    sent = run(c, v, c.start(now), now)
    sent += feed(c, v, v.heartbeat(), now)
    sent += feed(c, v, v.position(), now)  # on the ground at home
    sent += feed(c, v, v.heartbeat(), now)
    v.at(0.0, 0.0, c.settings.altitude_m)
    sent += feed(c, v, v.position(), now)
    if v.flavor == "px4":
        v.mode = "HOLD"
        sent += feed(c, v, v.heartbeat(), now)
        sent += feed(c, v, v.position(), now)
    v.at(q0[0], q0[1], c.settings.altitude_m)
    sent += feed(c, v, v.position(), now)
    return sent


def distance(a: tuple[float, float], b: tuple[float, float]) -> float:
    return math.dist(a, b)
