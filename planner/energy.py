r"""Propulsion power and energy of a rotary-wing UAV.

The model of Y. Zeng, J. Xu, R. Zhang, "Energy Minimization for Wireless
Communication With Rotary-Wing UAV", IEEE TWC 18(4), 2019 (arXiv 1804.02238),
eq. (12): the power needed to fly straight and level at speed :math:`V` is

.. math:: P(V) = P_0 \Big(1 + \frac{3 V^2}{U_{tip}^2}\Big)
          + P_i \Big(\sqrt{1 + \frac{V^4}{4 v_0^4}} - \frac{V^2}{2 v_0^2}\Big)^{1/2}
          + \tfrac12 d_0 \rho s A V^3,

with the blade profile power :math:`P_0 = \frac{\delta}{8} \rho s A \Omega^3 R^3`,
the induced power in hover :math:`P_i = (1 + k) W^{3/2} / \sqrt{2 \rho A}` and
the mean rotor induced velocity in hover :math:`v_0 = \sqrt{W / (2 \rho A)}`.
The defaults are the paper's Table I (:math:`P(0) \approx 168.5` W, the least
power about 126 W near 10.2 m/s).

A plan's slot ``n`` is flown at the constant horizontal speed
:math:`\lVert q[n] - q[n-1] \rVert / \tau` (a hold slot is hover); when the
altitude varies a climb adds the potential energy :math:`W \max(\Delta h, 0)`
(descents add nothing).  :func:`least_energy_j` is the least energy any plan
of ``N`` slots from start to end can use, and :func:`least_energy_path` a
path that uses exactly that much.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from planner.errors import InvalidProblem
from planner.model import FloatArray
from planner.strict import check_keys

#: Speed grid of the convexity check and of the least-power search (points over [0, V_max]).
_GRID = 4001


@dataclass(frozen=True)
class Propulsion:
    """Rotary-wing parameters (SI units), Zeng, Xu, Zhang (TWC 2019), Table I."""

    weight_n: float = 20.0  # W, aircraft weight
    air_density_kg_m3: float = 1.225  # rho
    rotor_radius_m: float = 0.4  # R
    rotor_disc_area_m2: float = 0.503  # A
    blade_angular_velocity_rad_s: float = 300.0  # Omega
    tip_speed_mps: float = 120.0  # U_tip
    rotor_solidity: float = 0.05  # s
    fuselage_drag_ratio: float = 0.6  # d0
    induced_power_correction: float = 0.1  # k
    profile_drag_coefficient: float = 0.012  # delta

    @property
    def blade_profile_power_w(self) -> float:
        r""":math:`P_0 = \frac{\delta}{8}\rho s A \Omega^3 R^3`."""
        return (
            self.profile_drag_coefficient
            / 8.0
            * self.air_density_kg_m3
            * self.rotor_solidity
            * self.rotor_disc_area_m2
            * (self.blade_angular_velocity_rad_s * self.rotor_radius_m) ** 3
        )

    @property
    def induced_power_w(self) -> float:
        r""":math:`P_i = (1 + k) W^{3/2} / \sqrt{2 \rho A}`."""
        return float(
            (1.0 + self.induced_power_correction)
            * self.weight_n**1.5
            / math.sqrt(2.0 * self.air_density_kg_m3 * self.rotor_disc_area_m2)
        )

    @property
    def hover_induced_velocity_mps(self) -> float:
        r""":math:`v_0 = \sqrt{W / (2 \rho A)}`."""
        return math.sqrt(self.weight_n / (2.0 * self.air_density_kg_m3 * self.rotor_disc_area_m2))

    @property
    def parasite_coefficient(self) -> float:
        r""":math:`\tfrac12 d_0 \rho s A` (W s³/m³)."""
        return (
            0.5
            * self.fuselage_drag_ratio
            * self.air_density_kg_m3
            * self.rotor_solidity
            * self.rotor_disc_area_m2
        )

    def power_w(self, speed_mps: FloatArray | float) -> FloatArray:
        """:math:`P(V)` in watts, elementwise (see module docstring)."""
        v = np.asarray(speed_mps, dtype=np.float64)
        v0 = self.hover_induced_velocity_mps
        x = v**2 / (2.0 * v0**2)
        # sqrt(1 + x^2) - x written as 1 / (sqrt(1 + x^2) + x): no cancellation at high speed.
        induced = np.sqrt(1.0 / (np.sqrt(1.0 + x * x) + x))
        return np.asarray(
            self.blade_profile_power_w * (1.0 + 3.0 * v**2 / self.tip_speed_mps**2)
            + self.induced_power_w * induced
            + self.parasite_coefficient * v**3
        )

    def to_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


DEFAULT_PROPULSION = Propulsion()
PROPULSION_FIELDS = tuple(f.name for f in fields(Propulsion))


def parse_propulsion(value: Any, path: str = "uav.propulsion") -> Propulsion:
    """``uav.propulsion``: any of :data:`PROPULSION_FIELDS`, positive numbers (``k`` may be 0)."""
    if not isinstance(value, Mapping):
        raise InvalidProblem(path, "must be an object")
    check_keys(value, PROPULSION_FIELDS, path)
    given: dict[str, float] = {}
    for name, raw in value.items():
        fpath = f"{path}.{name}"
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise InvalidProblem(fpath, f"must be a number, got {type(raw).__name__}")
        number = float(raw)
        if not math.isfinite(number):
            raise InvalidProblem(fpath, "must be finite")
        if name == "induced_power_correction":
            if number < 0.0:
                raise InvalidProblem(fpath, f"must not be negative, got {number:g}")
        elif number <= 0.0:
            raise InvalidProblem(fpath, f"must be positive, got {number:g}")
        given[name] = number
    return Propulsion(**given)


@dataclass(frozen=True)
class FlightEnergy:
    """Propulsion of a plan: power per slot (W) and the total energy (J)."""

    power_w: FloatArray  # (N,)
    energy_j: float


def slot_speeds_mps(breaking_points_m: FloatArray, slot_duration_s: float) -> FloatArray:
    r"""Horizontal speed of every slot, :math:`\lVert q[n] - q[n-1] \rVert / \tau`."""
    q = np.asarray(breaking_points_m, dtype=np.float64)
    return np.asarray(np.linalg.norm(np.diff(q[:, :2], axis=0), axis=-1) / slot_duration_s)


def flight_energy(
    propulsion: Propulsion,
    breaking_points_m: FloatArray,
    slot_duration_s: float,
    altitudes_m: FloatArray | None = None,
) -> FlightEnergy:
    r"""Power of every slot and the total energy :math:`\sum_n \tau P(V_n) + W \max(\Delta h_n, 0)`.

    ``altitudes_m`` (N+1 values, optional) adds the climbs; the reported
    power of a slot is then its energy over :math:`\tau`.
    """
    power = propulsion.power_w(slot_speeds_mps(breaking_points_m, slot_duration_s))
    energy = power * slot_duration_s
    if altitudes_m is not None:
        climb = np.maximum(np.diff(np.asarray(altitudes_m, dtype=np.float64)), 0.0)
        energy = energy + propulsion.weight_n * climb
        power = energy / slot_duration_s
    return FlightEnergy(power_w=np.asarray(power), energy_j=float(energy.sum()))


def slot_energy_j(
    propulsion: Propulsion, previous_m: FloatArray, point_m: FloatArray, slot_duration_s: float
) -> float:
    """Energy of one slot flown from ``previous_m`` to ``point_m`` (online decisions)."""
    gap = float(np.linalg.norm(np.asarray(point_m, float) - np.asarray(previous_m, float)))
    return float(propulsion.power_w(gap / slot_duration_s)) * slot_duration_s


def least_power_speed_mps(propulsion: Propulsion, max_speed_mps: float) -> float:
    """The speed in ``[0, V_max]`` of least power (golden section after a grid search)."""
    grid = np.linspace(0.0, max_speed_mps, _GRID)
    k = int(np.argmin(propulsion.power_w(grid)))
    lo, hi = float(grid[max(k - 1, 0)]), float(grid[min(k + 1, _GRID - 1)])
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    for _ in range(80):
        a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
        if float(propulsion.power_w(a)) <= float(propulsion.power_w(b)):
            hi = b
        else:
            lo = a
    return 0.5 * (lo + hi)


def _convex_above(propulsion: Propulsion, lo_mps: float, hi_mps: float) -> bool:
    """True when P is convex on ``[lo, hi]`` (second differences on a fine grid)."""
    if hi_mps - lo_mps <= 1e-12:
        return True
    v = np.linspace(lo_mps, hi_mps, _GRID)
    p = propulsion.power_w(v)
    second = p[2:] - 2.0 * p[1:-1] + p[:-2]
    return bool(np.all(second >= -1e-9 * np.abs(p[1:-1])))


def least_energy_speed_mps(
    propulsion: Propulsion,
    distance_m: float,
    slots: int,
    slot_duration_s: float,
    max_speed_mps: float,
) -> float:
    """The common speed of every slot of a least-energy plan (see :func:`least_energy_j`)."""
    needed = distance_m / (slots * slot_duration_s)
    if slots == 1:
        return needed
    return min(max(least_power_speed_mps(propulsion, max_speed_mps), needed), max_speed_mps)


def least_energy_j(
    propulsion: Propulsion,
    distance_m: float,
    slots: int,
    slot_duration_s: float,
    max_speed_mps: float,
) -> float:
    r"""Least propulsion energy of ``N`` level slots from start to end ``distance_m`` apart.

    A path of ``N`` slots with speeds :math:`V_n \le V_{\max}` reaches the end
    iff :math:`\sum_n V_n \tau \ge D` (for ``N >= 2`` any longer path can bend
    to meet it).  With :math:`V^\star` the speed of least power, flying every
    slot at :math:`\max(V^\star, D / (N\tau))` is optimal because ``P`` is
    convex above :math:`V^\star` (checked; a non-convex parameter set falls
    back to the convex envelope, a lower bound).
    """
    speed = least_energy_speed_mps(propulsion, distance_m, slots, slot_duration_s, max_speed_mps)
    if slots == 1 or _convex_above(propulsion, speed, max_speed_mps):
        return float(propulsion.power_w(speed)) * slots * slot_duration_s
    grid = np.linspace(0.0, max_speed_mps, _GRID)
    hull = _lower_hull(grid, propulsion.power_w(grid))
    return float(np.interp(speed, grid, hull)) * slots * slot_duration_s


def _lower_hull(x: FloatArray, y: FloatArray) -> FloatArray:
    """The lower convex envelope of ``(x, y)`` evaluated at ``x`` (monotone chain)."""
    keep: list[int] = []
    for i in range(len(x)):
        while len(keep) >= 2:
            a, b = keep[-2], keep[-1]
            if (y[b] - y[a]) * (x[i] - x[a]) >= (y[i] - y[a]) * (x[b] - x[a]):
                keep.pop()
            else:
                break
        keep.append(i)
    return np.asarray(np.interp(x, x[keep], y[keep]))


def least_energy_path(
    start_m: FloatArray, end_m: FloatArray, slots: int, step_m: float, side: float = 1.0
) -> FloatArray:
    r"""Breaking points ``(N+1, 2)`` from start to end with every move exactly ``step_m`` long.

    Equal chords of one circular arc (for ``step_m * N`` above the gap), the
    straight line otherwise: the least-energy path when ``step_m`` is the
    least-energy speed times :math:`\tau`.  ``side`` (+1 or -1) picks which
    of the two mirror-image arcs.
    """
    start = np.asarray(start_m, dtype=np.float64)
    end = np.asarray(end_m, dtype=np.float64)
    gap = float(np.linalg.norm(end - start))
    t = np.linspace(0.0, 1.0, slots + 1)[:, None]
    if slots == 1 or step_m * slots <= gap * (1.0 + 1e-12):
        q = start + t * (end - start)
        q[-1] = end
        return np.asarray(q)

    def chord_gap(radius: float) -> float:
        angle = 2.0 * math.asin(min(1.0, step_m / (2.0 * radius)))
        return 2.0 * radius * math.sin(0.5 * slots * angle)

    # Radius where N chords close the circle (gap 0) up to very large radii (gap -> N * step).
    lo = step_m / (2.0 * math.sin(math.pi / slots))
    hi = lo * 2.0
    while chord_gap(hi) < gap:
        hi *= 2.0
        if hi > 1e12:
            break
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chord_gap(mid) < gap:
            lo = mid
        else:
            hi = mid
    radius = 0.5 * (lo + hi)
    angle = 2.0 * math.asin(min(1.0, step_m / (2.0 * radius)))
    sweep = slots * angle
    # Circle through start and end: centre on the perpendicular bisector, sweep about it.
    axis = (end - start) / gap if gap > 0 else np.array([1.0, 0.0])
    normal = np.array([-axis[1], axis[0]]) * (1.0 if side >= 0 else -1.0)
    mid_point = 0.5 * (start + end)
    offset = radius * math.cos(0.5 * sweep)  # signed distance of the centre from the chord
    centre = mid_point + normal * offset
    first = math.atan2(*(start - centre)[::-1])
    best: FloatArray | None = None
    for turn in (1.0, -1.0):  # the sweep direction that lands on the end point
        phis = first + turn * np.arange(slots + 1) * angle
        arc = centre + radius * np.stack([np.cos(phis), np.sin(phis)], axis=-1)
        if best is None or np.linalg.norm(arc[-1] - end) < np.linalg.norm(best[-1] - end):
            best = arc
    assert best is not None
    q = best
    q[0], q[-1] = start, end
    return np.asarray(q)


__all__ = [
    "DEFAULT_PROPULSION",
    "FlightEnergy",
    "Propulsion",
    "flight_energy",
    "least_energy_j",
    "least_energy_path",
    "least_power_speed_mps",
    "parse_propulsion",
    "slot_energy_j",
]
