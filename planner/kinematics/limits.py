"""The kinematic fields of ``uav``: acceleration, jerk, start and end velocity (issue 21).

All optional; without ``max_accel_mps2`` there are no kinematics (:func:`parse_kinematics`
returns None and every result is what it was before issue 21).  The other three keys
need ``max_accel_mps2``: a jerk limit or an end velocity means nothing for the paper's
velocity-limited point mass.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.errors import InvalidProblem, KinematicsInfeasible
from planner.model import FloatArray

#: The ``uav`` keys this module reads.
KINEMATIC_KEYS = frozenset(
    {"max_accel_mps2", "max_jerk_mps3", "start_velocity_mps", "end_velocity_mps"}
)
#: Relative slack when a requested speed is compared with ``max_speed_mps``.
SPEED_RTOL = 1e-9


@dataclass(frozen=True, eq=False)
class Kinematics:
    """The vehicle's limits beyond V_max: ``max_accel_mps2`` A, optional ``max_jerk_mps3`` J,
    the velocity at t = 0 and at t = T (``end_velocity_mps`` None: free)."""

    max_accel_mps2: float
    max_jerk_mps3: float | None
    start_velocity_mps: FloatArray
    end_velocity_mps: FloatArray | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "max_accel_mps2": self.max_accel_mps2,
            "max_jerk_mps3": self.max_jerk_mps3,
            "start_velocity_mps": self.start_velocity_mps.tolist(),
            "end_velocity_mps": None
            if self.end_velocity_mps is None
            else self.end_velocity_mps.tolist(),
        }


def _positive(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidProblem(path, f"must be a number, got {type(value).__name__}")
    number = float(value)
    if not math.isfinite(number):
        raise InvalidProblem(path, "must be finite")
    if number <= 0.0:
        raise InvalidProblem(path, f"must be positive, got {number:g}")
    return number


def _velocity(value: Any, path: str) -> FloatArray:
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != 2:
        raise InvalidProblem(path, "must be a velocity [east_mps, north_mps]")
    out = []
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
            raise InvalidProblem(f"{path}[{i}]", "must be a finite number")
        out.append(float(v))
    return np.array(out)


def parse_kinematics(uav: Mapping[str, Any], max_speed_mps: float) -> Kinematics | None:
    """The request's kinematics, None without ``uav.max_accel_mps2``.

    Bad values raise :class:`InvalidProblem` naming the field; a start or end
    speed above ``max_speed_mps`` raises :class:`KinematicsInfeasible` naming it.
    """
    if "max_accel_mps2" not in uav:
        for key in sorted(KINEMATIC_KEYS & set(uav)):
            raise InvalidProblem(f"uav.{key}", "needs uav.max_accel_mps2 (the kinematics)")
        return None
    accel = _positive(uav["max_accel_mps2"], "uav.max_accel_mps2")
    jerk = (
        _positive(uav["max_jerk_mps3"], "uav.max_jerk_mps3")
        if uav.get("max_jerk_mps3") is not None
        else None
    )
    start = (
        _velocity(uav["start_velocity_mps"], "uav.start_velocity_mps")
        if uav.get("start_velocity_mps") is not None
        else np.zeros(2)
    )
    if "end_velocity_mps" not in uav:
        end: FloatArray | None = np.zeros(2)
    elif uav["end_velocity_mps"] is None:
        end = None
    else:
        end = _velocity(uav["end_velocity_mps"], "uav.end_velocity_mps")
    for name, vel in (("start_velocity_mps", start), ("end_velocity_mps", end)):
        if vel is not None and float(np.linalg.norm(vel)) > max_speed_mps * (1.0 + SPEED_RTOL):
            raise KinematicsInfeasible(
                field_name=f"uav.{name}",
                reason=f"its speed {float(np.linalg.norm(vel)):.6g} m/s is above "
                f"uav.max_speed_mps = {max_speed_mps:g} m/s",
            )
    return Kinematics(accel, jerk, start, end)


@dataclass(frozen=True)
class Limits:
    """V, A and optional J (SI units) and the slot duration."""

    max_speed_mps: float
    max_accel_mps2: float
    max_jerk_mps3: float | None
    tau: float


@dataclass(frozen=True)
class Boundary:
    """The fixed state at both ends: start position, velocity and (with J) acceleration;
    end position, velocity (None: free) and whether the end acceleration is zero."""

    start_m: FloatArray
    start_velocity_mps: FloatArray
    start_accel_mps2: FloatArray | None
    end_m: FloatArray
    end_velocity_mps: FloatArray | None
    end_at_rest_accel: bool
