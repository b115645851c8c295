r"""Issue 12: altitude as a variable, ``uav.altitude_m = {"min": ..., "max": ...}``.

The planner then chooses an altitude :math:`z[n]` for every breaking point
within the range, with :math:`|z[n] - z[n-1]| \le c_{\max} \tau` (``uav.max_climb_mps``,
default 3 m/s); ``uav.start_altitude_m`` / ``uav.end_altitude_m`` fix
:math:`z[0]` / :math:`z[N]` (free otherwise).  Slot ``n`` serves the users
from :math:`(q[n], z[n])`, as it does from :math:`q[n]` at a fixed altitude.

This module holds the input and the one-dimensional pieces: the lowest
admissible profile (optimal under ``free_space``, whose gains fall with the
altitude) and the exact dynamic programme over an altitude grid for a fixed
horizontal path (:func:`best_profile`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.errors import InvalidProblem
from planner.model import FloatArray
from planner.strict import check_keys

DEFAULT_MAX_CLIMB_MPS = 3.0


@dataclass(frozen=True)
class AltitudeRange:
    """The altitude options of a request (all in metres, m/s)."""

    min_m: float
    max_m: float
    max_climb_mps: float = DEFAULT_MAX_CLIMB_MPS
    start_m: float | None = None
    end_m: float | None = None


#: The keys of a range ``uav.altitude_m`` (planner.strict: anything else is an error).
RANGE_KEYS = frozenset({"min", "max"})

def _number(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidProblem(path, f"must be a number, got {type(value).__name__}")
    number = float(value)
    if not math.isfinite(number):
        raise InvalidProblem(path, "must be finite")
    return number


def parse_altitude(uav: Mapping[str, Any]) -> tuple[float, AltitudeRange | None]:
    """``uav.altitude_m`` (a number or ``{"min", "max"}``) and the options that go with a range.

    Returns the altitude to use where one number is needed (the start
    altitude when fixed, else the minimum) and the range, or None.
    """
    if "altitude_m" not in uav:
        raise InvalidProblem("uav.altitude_m", "is required")
    raw = uav["altitude_m"]
    extras = [k for k in ("max_climb_mps", "start_altitude_m", "end_altitude_m") if k in uav]
    if not isinstance(raw, Mapping):
        value = _number(raw, "uav.altitude_m")
        if value <= 0.0:
            raise InvalidProblem("uav.altitude_m", f"must be positive, got {value:g}")
        if extras:
            raise InvalidProblem(
                f"uav.{extras[0]}", 'applies only with a range uav.altitude_m {"min", "max"}'
            )
        return value, None
    check_keys(raw, RANGE_KEYS, "uav.altitude_m")
    bounds: dict[str, float] = {}
    for key in ("min", "max"):
        if key not in raw:
            raise InvalidProblem(f"uav.altitude_m.{key}", "is required")
        bounds[key] = _number(raw[key], f"uav.altitude_m.{key}")
        if bounds[key] <= 0.0:
            raise InvalidProblem(f"uav.altitude_m.{key}", f"must be positive, got {bounds[key]:g}")
    if bounds["max"] < bounds["min"]:
        raise InvalidProblem("uav.altitude_m.max", "must be at least uav.altitude_m.min")
    climb = DEFAULT_MAX_CLIMB_MPS
    if "max_climb_mps" in uav:
        climb = _number(uav["max_climb_mps"], "uav.max_climb_mps")
        if climb <= 0.0:
            raise InvalidProblem("uav.max_climb_mps", f"must be positive, got {climb:g}")
    ends: dict[str, float | None] = {"start_altitude_m": None, "end_altitude_m": None}
    for key in ends:
        if key in uav:
            value = _number(uav[key], f"uav.{key}")
            if not bounds["min"] <= value <= bounds["max"]:
                raise InvalidProblem(
                    f"uav.{key}",
                    f"must be within uav.altitude_m [{bounds['min']:g}, {bounds['max']:g}]",
                )
            ends[key] = value
    spec = AltitudeRange(
        bounds["min"], bounds["max"], climb, ends["start_altitude_m"], ends["end_altitude_m"]
    )
    return (spec.start_m if spec.start_m is not None else spec.min_m), spec


def check_reachable(spec: AltitudeRange, slots: int, slot_duration_s: float) -> None:
    """The fixed start and end altitudes must be joinable at the climb limit."""
    if spec.start_m is None or spec.end_m is None:
        return
    most = spec.max_climb_mps * slot_duration_s * slots
    if abs(spec.end_m - spec.start_m) > most * (1.0 + 1e-9):
        raise InvalidProblem(
            "uav.end_altitude_m",
            f"is {abs(spec.end_m - spec.start_m):g} m from uav.start_altitude_m but at most "
            f"{most:g} m can be climbed in the horizon",
        )


def altitude_bounds(
    spec: AltitudeRange, slots: int, slot_duration_s: float
) -> tuple[FloatArray, FloatArray]:
    """Per breaking point ``n = 0..N``, the admissible altitudes ``[lo[n], hi[n]]``."""
    step = spec.max_climb_mps * slot_duration_s
    n = np.arange(slots + 1, dtype=np.float64)
    lo = np.full(slots + 1, spec.min_m)
    hi = np.full(slots + 1, spec.max_m)
    if spec.start_m is not None:
        lo = np.maximum(lo, spec.start_m - step * n)
        hi = np.minimum(hi, spec.start_m + step * n)
    if spec.end_m is not None:
        lo = np.maximum(lo, spec.end_m - step * (slots - n))
        hi = np.minimum(hi, spec.end_m + step * (slots - n))
    return lo, np.maximum(hi, lo)


def lowest_profile(spec: AltitudeRange, slots: int, slot_duration_s: float) -> FloatArray:
    """The pointwise lowest admissible profile ``z[0..N]`` (it keeps the climb limit)."""
    return altitude_bounds(spec, slots, slot_duration_s)[0]


def altitude_grid(spec: AltitudeRange, levels: int) -> FloatArray:
    """``levels`` altitudes evenly over the range (both ends included)."""
    if spec.max_m - spec.min_m <= 0.0:
        return np.array([spec.min_m])
    return np.linspace(spec.min_m, spec.max_m, levels)


def best_profile(
    spec: AltitudeRange,
    slots: int,
    slot_duration_s: float,
    slot_values: Callable[[FloatArray], FloatArray],
    levels: int = 241,
) -> FloatArray | None:
    """The profile ``z[0..N]`` maximising :math:`\\sum_n R_n(z[n])` on an altitude grid.

    ``slot_values(z)`` maps a grid ``(Z,)`` to the slot values ``(N, Z)``
    (slot ``n`` at altitude ``z``, ``-inf`` where infeasible).  An exact
    dynamic programme with the climb limit (and the fixed start and end
    altitudes, which are added to the grid); None when no grid profile is
    feasible.
    """
    lo, hi = altitude_bounds(spec, slots, slot_duration_s)
    extra = [v for v in (spec.start_m, spec.end_m) if v is not None]
    grid = np.unique(np.concatenate([altitude_grid(spec, levels), np.array(extra, dtype=float)]))
    step = spec.max_climb_mps * slot_duration_s * (1.0 + 1e-12)
    reach = np.abs(grid[:, None] - grid[None, :]) <= step  # reach[i, j]: j -> i allowed
    values = slot_values(grid)  # (N, Z)
    allowed = (grid[None, :] >= lo[:, None] - 1e-9) & (grid[None, :] <= hi[:, None] + 1e-9)
    if spec.start_m is not None:
        allowed[0] = np.isclose(grid, spec.start_m, rtol=0.0, atol=1e-9)
    if spec.end_m is not None:
        allowed[-1] = np.isclose(grid, spec.end_m, rtol=0.0, atol=1e-9)
    score = np.where(allowed[0], 0.0, -np.inf)  # z[0] earns nothing (slot n uses z[n])
    back = np.zeros((slots + 1, len(grid)), dtype=np.intp)
    for n in range(1, slots + 1):
        total = np.where(reach, score[None, :], -np.inf)
        back[n] = total.argmax(axis=1)
        score = total[np.arange(len(grid)), back[n]] + np.where(allowed[n], values[n - 1], -np.inf)
    pick = int(score.argmax())
    if not np.isfinite(score[pick]):
        return None
    z = np.empty(slots + 1)
    for n in range(slots, -1, -1):
        z[n] = grid[pick]
        pick = int(back[n, pick])
    return z
