"""The mock autopilot's parameters: the vehicle limits a flight reads before take-off.

ArduCopter answers ``PARAM_REQUEST_READ`` (by name, or by index) with one
``PARAM_VALUE`` carrying the parameter's value, its ``param_type``, its index
and the number of parameters; a name it does not have gets no answer at all.
``PARAM_SET`` of a known name sets it and answers ``PARAM_VALUE`` with the
value now held; an unknown name is ignored.  ArduPilot sends integer
parameters as their value cast to float (not byte-wise as PX4 does).

The values are held once, in SI units (:class:`VehicleParams`), and the
vehicle's motion uses them; the names and units they are read and set with
depend on the spelling (:data:`SPELLINGS`):

* ``"4.6"`` (ArduCopter up to 4.6, the default): WPNAV_SPEED cm/s,
  WPNAV_ACCEL cm/s^2, PSC_JERK_XY m/s^3, ANGLE_MAX centidegrees, GUID_OPTIONS;
* ``"4.7"`` (ArduCopter 4.7+): WP_SPD m/s, WP_ACC m/s^2, PSC_NE_JERK m/s^3,
  ATC_ANGLE_MAX degrees, GUID_OPTIONS;
* ``"px4"`` (the px4 flavour's default): MPC_XY_VEL_MAX m/s, MPC_ACC_HOR
  m/s^2, MPC_JERK_AUTO m/s^3, MPC_TILTMAX_AIR degrees;
* ``"none"``: no parameter at all (a vehicle that answers none of the names).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mavlink_bridge.codec import Message, mavlink
from mavlink_bridge.errors import BridgeInputError

MAV_PARAM_TYPE_INT16, MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32 = 4, 6, 9
INTEGER_TYPES = frozenset({MAV_PARAM_TYPE_INT16, MAV_PARAM_TYPE_INT32})

# spelling -> (name, VehicleParams field, parameter units per SI unit, param_type)
SPELLINGS: dict[str, tuple[tuple[str, str, float, int], ...]] = {
    "4.6": (
        ("ANGLE_MAX", "angle_max_deg", 100.0, MAV_PARAM_TYPE_INT16),
        ("GUID_OPTIONS", "guid_options", 1.0, MAV_PARAM_TYPE_INT32),
        ("PSC_JERK_XY", "jerk_mps3", 1.0, MAV_PARAM_TYPE_REAL32),
        ("WPNAV_ACCEL", "accel_mps2", 100.0, MAV_PARAM_TYPE_REAL32),
        ("WPNAV_SPEED", "speed_mps", 100.0, MAV_PARAM_TYPE_REAL32),
    ),
    "4.7": (
        ("ATC_ANGLE_MAX", "angle_max_deg", 1.0, MAV_PARAM_TYPE_REAL32),
        ("GUID_OPTIONS", "guid_options", 1.0, MAV_PARAM_TYPE_INT32),
        ("PSC_NE_JERK", "jerk_mps3", 1.0, MAV_PARAM_TYPE_REAL32),
        ("WP_ACC", "accel_mps2", 1.0, MAV_PARAM_TYPE_REAL32),
        ("WP_SPD", "speed_mps", 1.0, MAV_PARAM_TYPE_REAL32),
    ),
    "px4": (
        ("MPC_ACC_HOR", "accel_mps2", 1.0, MAV_PARAM_TYPE_REAL32),
        ("MPC_JERK_AUTO", "jerk_mps3", 1.0, MAV_PARAM_TYPE_REAL32),
        ("MPC_TILTMAX_AIR", "angle_max_deg", 1.0, MAV_PARAM_TYPE_REAL32),
        ("MPC_XY_VEL_MAX", "speed_mps", 1.0, MAV_PARAM_TYPE_REAL32),
    ),
    "none": (),
}
GRAVITY_MPS2 = 9.80665


@dataclass
class VehicleParams:
    """The vehicle's guided limits in SI units (what its motion uses).

    Attributes
    ----------
    speed_mps : float
        WPNAV_SPEED: the default guided speed (on entering GUIDED) and the
        cap of the position correction.
    accel_mps2 : float
        WPNAV_ACCEL: horizontal acceleration limit.
    jerk_mps3 : float
        PSC_JERK_XY: horizontal jerk limit.
    angle_max_deg : float
        ANGLE_MAX: lean angle limit; the acceleration never exceeds
        g * tan(angle).
    guid_options : int
        GUID_OPTIONS bit mask (bit 6, 64: waypoint navigation for
        position targets, which stops at every target as the shaping does).
    """

    speed_mps: float = 10.0
    accel_mps2: float = 2.5
    jerk_mps3: float = 5.0
    angle_max_deg: float = 45.0
    guid_options: int = 0

    def __post_init__(self) -> None:
        for name in ("speed_mps", "accel_mps2", "jerk_mps3"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise BridgeInputError(name, f"must be a finite number > 0, got {value!r}")
        if not 0 < self.angle_max_deg < 90:
            raise BridgeInputError(
                "angle_max_deg", f"must be in (0, 90) degrees, got {self.angle_max_deg!r}"
            )
        if isinstance(self.guid_options, bool) or not isinstance(self.guid_options, int):
            raise BridgeInputError("guid_options", f"must be an integer, got {self.guid_options!r}")
        if not 0 <= self.guid_options < 2**31:
            raise BridgeInputError("guid_options", f"must be >= 0, got {self.guid_options!r}")

    @property
    def horizontal_accel_mps2(self) -> float:
        """The acceleration the shaping may use: WPNAV_ACCEL, within the lean angle."""
        return min(self.accel_mps2, GRAVITY_MPS2 * math.tan(math.radians(self.angle_max_deg)))


class ParamTable:
    """The parameters of one spelling over a :class:`VehicleParams` (read and set)."""

    def __init__(self, values: VehicleParams, spelling: str) -> None:
        if spelling not in SPELLINGS:
            raise BridgeInputError(
                "param_names", f"must be one of {', '.join(SPELLINGS)}, got {spelling!r}"
            )
        self.values = values
        self.spelling = spelling
        self._rows = SPELLINGS[spelling]

    @property
    def names(self) -> list[str]:
        """The parameter names, in index order."""
        return [row[0] for row in self._rows]

    def _value_msg(self, index: int) -> Message:
        name, attr, scale, ptype = self._rows[index]
        value = float(getattr(self.values, attr)) * scale
        if ptype in INTEGER_TYPES:
            value = float(round(value))
        return mavlink.MAVLink_param_value_message(
            name.encode(), value, ptype, len(self._rows), index
        )

    def _index(self, msg: Message) -> int | None:
        index = int(getattr(msg, "param_index", -1))
        if index >= 0:
            return index if index < len(self._rows) else None
        name = _name(msg.param_id)
        return next((i for i, row in enumerate(self._rows) if row[0] == name), None)

    def read(self, msg: Message) -> list[Message]:
        """PARAM_REQUEST_READ: its PARAM_VALUE, or nothing for an unknown name / index."""
        index = self._index(msg)
        return [] if index is None else [self._value_msg(index)]

    def read_all(self) -> list[Message]:
        """PARAM_REQUEST_LIST: every PARAM_VALUE in index order."""
        return [self._value_msg(i) for i in range(len(self._rows))]

    def set(self, msg: Message) -> list[Message]:
        """PARAM_SET: set a known name (answer its PARAM_VALUE); ignore anything else.

        A value the vehicle cannot hold (not finite, or out of the limit's
        range) is not taken: the answer carries the value kept, as
        ArduPilot answers a refused set.
        """
        name = _name(msg.param_id)
        index = next((i for i, row in enumerate(self._rows) if row[0] == name), None)
        if index is None:
            return []
        _, attr, scale, ptype = self._rows[index]
        value = float(msg.param_value)
        if math.isfinite(value):
            new = value / scale
            if ptype in INTEGER_TYPES and attr == "guid_options":
                new = round(value)
            old = getattr(self.values, attr)
            setattr(self.values, attr, new)
            try:
                self.values.__post_init__()
            except BridgeInputError:
                setattr(self.values, attr, old)
        return [self._value_msg(index)]


def _name(raw: object) -> str:
    text = raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)
    return text.split("\x00", 1)[0]
