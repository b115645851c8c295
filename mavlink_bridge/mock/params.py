"""The mock autopilot's parameters: PARAM_REQUEST_READ, PARAM_SET and PARAM_REQUEST_LIST.

One table per vehicle, as an autopilot keeps its parameters, in index order.
Two kinds of entries:

* stored values, ``name -> (value, MAV_PARAM_TYPE)``: the flavour's geofence
  parameters a live flight reads back (:data:`ARDUPILOT_DEFAULTS`:
  ArduCopter's ``FENCE_ENABLE`` 0, ``FENCE_TYPE`` 7, ``FENCE_ACTION`` 1, ...;
  :data:`PX4_DEFAULTS`: ``GF_ACTION`` 2, ...), and anything added with
  :meth:`ParamTable.define`;
* the vehicle's guided limits, held once in SI units
  (:class:`VehicleParams`, which the vehicle's motion uses) and bound to the
  names and units of one spelling (:data:`SPELLINGS`):

  * ``"4.6"`` (ArduCopter up to 4.6, the default): WPNAV_SPEED cm/s,
    WPNAV_ACCEL cm/s^2, PSC_JERK_XY m/s^3, ANGLE_MAX centidegrees, GUID_OPTIONS;
  * ``"4.7"`` (ArduCopter 4.7+): WP_SPD m/s, WP_ACC m/s^2, PSC_NE_JERK m/s^3,
    ATC_ANGLE_MAX degrees, GUID_OPTIONS;
  * ``"px4"`` (the px4 flavour's default): MPC_XY_VEL_MAX m/s, MPC_ACC_HOR
    m/s^2, MPC_JERK_AUTO m/s^3, MPC_TILTMAX_AIR degrees;
  * ``"none"``: no limit parameter at all (a vehicle that answers none of
    the names a flight asks for).

Answers follow ArduPilot: ``PARAM_REQUEST_READ`` by ``param_id`` (with
``param_index`` -1) or by index gets one ``PARAM_VALUE`` carrying the value,
its ``param_type``, its index and the number of parameters; an unknown name
gets no answer at all (ArduPilot stays silent, so a reader must time out).
``PARAM_SET`` of a known name sets it and answers ``PARAM_VALUE`` with the
value now held (a value the vehicle cannot hold is not taken: the answer
carries the value kept, as ArduPilot answers a refused set); an unknown
name is ignored.  ``PARAM_REQUEST_LIST`` sends every parameter.  Values are
sent as floats (integer types cast, as ArduPilot does; PX4 encodes them
bytewise, which the mock does not model).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from mavlink_bridge.codec import Message, mavlink
from mavlink_bridge.errors import BridgeInputError

__all__ = [
    "ARDUPILOT_DEFAULTS",
    "MAV_PARAM_TYPE_INT8",
    "MAV_PARAM_TYPE_INT16",
    "MAV_PARAM_TYPE_INT32",
    "MAV_PARAM_TYPE_REAL32",
    "PX4_DEFAULTS",
    "SPELLINGS",
    "ParamTable",
    "VehicleParams",
]

MAV_PARAM_TYPE_INT8 = 2
MAV_PARAM_TYPE_INT16 = 4
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
PARAM_ID_LEN = 16
GRAVITY_MPS2 = 9.80665

# ArduCopter's geofence parameters and their defaults (AC_Fence): FENCE_TYPE 7 =
# max altitude | circle | polygon, FENCE_ACTION 1 = RTL or land.
ARDUPILOT_DEFAULTS: dict[str, tuple[float, int]] = {
    "FENCE_ENABLE": (0.0, MAV_PARAM_TYPE_INT8),
    "FENCE_TYPE": (7.0, MAV_PARAM_TYPE_INT8),
    "FENCE_ACTION": (1.0, MAV_PARAM_TYPE_INT8),
    "FENCE_ALT_MAX": (100.0, MAV_PARAM_TYPE_REAL32),
    "FENCE_RADIUS": (300.0, MAV_PARAM_TYPE_REAL32),
    "FENCE_MARGIN": (2.0, MAV_PARAM_TYPE_REAL32),
}
# PX4's geofence parameters: GF_ACTION 2 = Hold (0 none, 1 warning, 3 return, 4 terminate,
# 5 land).
PX4_DEFAULTS: dict[str, tuple[float, int]] = {
    "GF_ACTION": (2.0, MAV_PARAM_TYPE_INT32),
    "GF_MAX_HOR_DIST": (0.0, MAV_PARAM_TYPE_REAL32),
    "GF_MAX_VER_DIST": (0.0, MAV_PARAM_TYPE_REAL32),
}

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
INTEGER_TYPES = frozenset({MAV_PARAM_TYPE_INT8, MAV_PARAM_TYPE_INT16, MAV_PARAM_TYPE_INT32})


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


@dataclass(frozen=True)
class _Bound:
    """A parameter that reads and writes a :class:`VehicleParams` field."""

    attr: str
    scale: float
    param_type: int


class ParamTable:
    """The vehicle's parameters (ordered: the index is the definition order).

    Parameters
    ----------
    defaults : mapping
        ``name -> (value, MAV_PARAM_TYPE)``, stored values.
    on_set : callable, optional
        Called with ``(name, value)`` after a parameter changed (by
        ``PARAM_SET`` or :meth:`set`).
    values : VehicleParams, optional
        The guided limits, bound to the names of ``spelling`` (appended
        after the stored values).
    spelling : str
        ``"4.6"``, ``"4.7"``, ``"px4"`` or ``"none"`` (:data:`SPELLINGS`).
    """

    def __init__(
        self,
        defaults: Mapping[str, tuple[float, int]] | None = None,
        on_set: Callable[[str, float], None] | None = None,
        *,
        values: VehicleParams | None = None,
        spelling: str = "4.6",
    ) -> None:
        if spelling not in SPELLINGS:
            raise BridgeInputError(
                "param_names", f"must be one of {', '.join(SPELLINGS)}, got {spelling!r}"
            )
        self._entries: dict[str, tuple[float, int] | _Bound] = dict(defaults or {})
        self.on_set = on_set
        self.values = values if values is not None else VehicleParams()
        self.spelling = spelling
        if values is not None:
            for name, attr, scale, param_type in SPELLINGS[spelling]:
                self._entries[name] = _Bound(attr, scale, param_type)

    @classmethod
    def for_flavor(
        cls, flavor: str, values: VehicleParams | None = None, spelling: str | None = None
    ) -> ParamTable:
        """The defaults of ``"ardupilot"`` or ``"px4"`` (and the guided limits, if given)."""
        defaults = PX4_DEFAULTS if flavor == "px4" else ARDUPILOT_DEFAULTS
        if spelling is None:
            spelling = "px4" if flavor == "px4" else "4.6"
        return cls(defaults, values=values, spelling=spelling)

    def define(self, name: str, value: float, param_type: int = MAV_PARAM_TYPE_REAL32) -> None:
        """Add (or replace) a stored parameter."""
        self._entries[name[:PARAM_ID_LEN]] = (float(value), int(param_type))

    def get(self, name: str) -> float | None:
        """The value of ``name`` as the vehicle sends it (None: no such parameter)."""
        entry = self._entries.get(name)
        if entry is None:
            return None
        if isinstance(entry, _Bound):
            value = float(getattr(self.values, entry.attr)) * entry.scale
            return float(round(value)) if entry.param_type in INTEGER_TYPES else value
        return entry[0]

    def set(self, name: str, value: float) -> bool:
        """Set a known parameter; False when unknown or the value cannot be held."""
        entry = self._entries.get(name)
        if entry is None or not math.isfinite(value):
            return False
        if isinstance(entry, _Bound):
            new: float | int = value / entry.scale
            if entry.attr == "guid_options":
                new = round(value)
            old = getattr(self.values, entry.attr)
            setattr(self.values, entry.attr, new)
            try:
                self.values.__post_init__()
            except BridgeInputError:
                setattr(self.values, entry.attr, old)
                return False
        else:
            if entry[1] != MAV_PARAM_TYPE_REAL32:
                value = float(round(value))
            self._entries[name] = (float(value), entry[1])
        if self.on_set is not None:
            self.on_set(name, float(value))
        return True

    def names(self) -> list[str]:
        """Every parameter name, in index order."""
        return list(self._entries)

    def value_msg(self, name: str) -> Message:
        """``PARAM_VALUE`` of ``name``."""
        entry = self._entries[name]
        param_type = entry.param_type if isinstance(entry, _Bound) else entry[1]
        index = list(self._entries).index(name)
        return mavlink.MAVLink_param_value_message(
            name.encode(), self.get(name), param_type, len(self._entries), index
        )

    def read(self, msg: Message) -> list[Message]:
        """PARAM_REQUEST_READ: its PARAM_VALUE, or nothing for an unknown name / index."""
        index = int(getattr(msg, "param_index", -1))
        names = list(self._entries)
        if index >= 0:
            return [self.value_msg(names[index])] if index < len(names) else []
        name = _param_id(msg.param_id)
        return [self.value_msg(name)] if name in self._entries else []

    def read_all(self) -> list[Message]:
        """PARAM_REQUEST_LIST: every PARAM_VALUE in index order."""
        return [self.value_msg(name) for name in self._entries]

    def write(self, msg: Message) -> list[Message]:
        """PARAM_SET: set a known name and answer the value now held; ignore an unknown one."""
        name = _param_id(msg.param_id)
        if name not in self._entries:
            return []
        self.set(name, float(msg.param_value))
        return [self.value_msg(name)]

    def handle(self, msg: Message) -> list[Message]:
        """Answer one PARAM_REQUEST_READ / PARAM_SET / PARAM_REQUEST_LIST (else nothing)."""
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            return self.read_all()
        if kind == "PARAM_REQUEST_READ":
            return self.read(msg)
        if kind == "PARAM_SET":
            return self.write(msg)
        return []


def _param_id(raw: object) -> str:
    text = raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)
    return text.split("\x00", 1)[0]
