"""The mock autopilot's parameters: PARAM_REQUEST_READ, PARAM_SET and PARAM_REQUEST_LIST.

A generic table of ``name -> (value, MAV_PARAM_TYPE)``, as an autopilot
keeps its parameters.  The flavour's defaults are the geofence parameters a
live flight reads back (:data:`ARDUPILOT_DEFAULTS`: ArduCopter's
``FENCE_ENABLE`` 0, ``FENCE_TYPE`` 7, ``FENCE_ACTION`` 1, ...;
:data:`PX4_DEFAULTS`: ``GF_ACTION`` 2, ...); :class:`ParamTable` takes more
(other sessions add their own, e.g. ``WPNAV_SPEED``) with :meth:`ParamTable.define`.

Answers follow ArduPilot: ``PARAM_REQUEST_READ`` by ``param_id`` (with
``param_index`` -1) or by index gets one ``PARAM_VALUE``; an unknown name
gets no answer at all (ArduPilot stays silent, so a reader must time out);
``PARAM_SET`` of a known name sets it and answers with the new
``PARAM_VALUE``; ``PARAM_REQUEST_LIST`` sends every parameter.  Values are
sent as floats (integer types cast, as ArduPilot does; PX4 encodes them
bytewise, which the mock does not model).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

from mavlink_bridge.codec import Message, mavlink

__all__ = [
    "ARDUPILOT_DEFAULTS",
    "MAV_PARAM_TYPE_INT8",
    "MAV_PARAM_TYPE_INT32",
    "MAV_PARAM_TYPE_REAL32",
    "PX4_DEFAULTS",
    "ParamTable",
]

MAV_PARAM_TYPE_INT8 = 2
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
PARAM_ID_LEN = 16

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


class ParamTable:
    """The vehicle's parameters (ordered: the index is the definition order).

    Parameters
    ----------
    defaults : mapping
        ``name -> (value, MAV_PARAM_TYPE)``.
    on_set : callable, optional
        Called with ``(name, value)`` after a parameter changed (by
        ``PARAM_SET`` or :meth:`set`).
    """

    def __init__(
        self,
        defaults: Mapping[str, tuple[float, int]],
        on_set: Callable[[str, float], None] | None = None,
    ) -> None:
        self._values: dict[str, tuple[float, int]] = dict(defaults)
        self.on_set = on_set

    @classmethod
    def for_flavor(cls, flavor: str) -> ParamTable:
        """The defaults of ``"ardupilot"`` or ``"px4"``."""
        return cls(PX4_DEFAULTS if flavor == "px4" else ARDUPILOT_DEFAULTS)

    def define(self, name: str, value: float, param_type: int = MAV_PARAM_TYPE_REAL32) -> None:
        """Add (or replace) a parameter."""
        self._values[name[:PARAM_ID_LEN]] = (float(value), int(param_type))

    def get(self, name: str) -> float | None:
        """The value of ``name`` (None: no such parameter)."""
        entry = self._values.get(name)
        return None if entry is None else entry[0]

    def set(self, name: str, value: float) -> bool:
        """Set a known parameter (False: unknown, nothing changed)."""
        entry = self._values.get(name)
        if entry is None or not math.isfinite(value):
            return False
        param_type = entry[1]
        if param_type != MAV_PARAM_TYPE_REAL32:
            value = float(round(value))
        self._values[name] = (float(value), param_type)
        if self.on_set is not None:
            self.on_set(name, float(value))
        return True

    def names(self) -> list[str]:
        """Every parameter name, in index order."""
        return list(self._values)

    def value_msg(self, name: str) -> Message:
        """``PARAM_VALUE`` of ``name``."""
        value, param_type = self._values[name]
        index = list(self._values).index(name)
        return mavlink.MAVLink_param_value_message(
            name.encode(), value, param_type, len(self._values), index
        )

    def handle(self, msg: Message) -> list[Message]:
        """Answer one PARAM_REQUEST_READ / PARAM_SET / PARAM_REQUEST_LIST (else nothing)."""
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            return [self.value_msg(name) for name in self._values]
        if kind == "PARAM_REQUEST_READ":
            index = int(msg.param_index)
            if index >= 0:
                names = list(self._values)
                return [self.value_msg(names[index])] if index < len(names) else []
            name = _param_id(msg.param_id)
            return [self.value_msg(name)] if name in self._values else []
        if kind == "PARAM_SET":
            name = _param_id(msg.param_id)
            if not self.set(name, float(msg.param_value)):
                return []
            return [self.value_msg(name)]
        return []


def _param_id(raw: str | bytes) -> str:
    text = raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)
    return text.split("\x00", 1)[0]
