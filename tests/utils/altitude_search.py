"""An independent fine search of the best altitude under the probabilistic LoS model.

Written from the model's equations (Al-Hourani, Kandeepan, Lardner, IEEE WCL
3(6), 2014, as the planner's README states them), not from the planner's
code: the mean gain at altitude ``h`` and horizontal distance ``r`` is

    theta = atan(h / r) in degrees,  P = 1 / (1 + a exp(-b (theta - a))),
    g = mu0 / (h^2 + r^2) * 10^(-(eta_LoS P + eta_NLoS (1 - P)) / 10) / sigma^2,

and a slot that serves one group at full power ``P_max`` earns
``log2(1 + P_max g)``.  The search scans the range on a fine grid (every local
maximum of a smooth function is then bracketed by the grid's neighbours of
its best point) and polishes the best point with scipy's bounded Brent search
inside that bracket.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize_scalar

#: (a, b, eta_LoS dB, eta_NLoS dB) of Al-Hourani et al. (2014), Table I, written out here.
LOS_PARAMETERS = {
    "suburban": (4.88, 0.43, 0.1, 21.0),
    "urban": (9.61, 0.16, 1.0, 20.0),
    "dense_urban": (12.08, 0.11, 1.6, 23.0),
    "highrise": (27.23, 0.08, 2.3, 34.0),
}


def los_gain(
    h_m: float | np.ndarray,
    r_m: float,
    environment: str,
    ref_gain_db: float = -30.0,
    noise_power_dbw: float = -90.0,
) -> np.ndarray:
    """The normalised mean gain ``g`` at altitude ``h_m`` and horizontal distance ``r_m``."""
    a, b, eta_los, eta_nlos = LOS_PARAMETERS[environment]
    h = np.asarray(h_m, dtype=np.float64)
    theta_deg = np.degrees(np.arctan2(h, r_m))
    p_los = 1.0 / (1.0 + a * np.exp(-b * (theta_deg - a)))
    excess_db = eta_los * p_los + eta_nlos * (1.0 - p_los)
    return np.asarray(
        10.0 ** ((ref_gain_db - noise_power_dbw - excess_db) / 10.0) / (h * h + r_m**2)
    )


def slot_rate(h_m: float | np.ndarray, r_m: float, environment: str, power_w: float) -> np.ndarray:
    """``log2(1 + P g)``: one group served at full power."""
    return np.asarray(np.log2(1.0 + power_w * los_gain(h_m, r_m, environment)))


def best_altitude(
    r_m: float, lo_m: float, hi_m: float, environment: str, power_w: float, step_m: float = 0.005
) -> tuple[float, float]:
    """The altitude in ``[lo_m, hi_m]`` with the highest :func:`slot_rate`, and that rate."""
    count = max(3, math.ceil((hi_m - lo_m) / step_m) + 1)
    grid = np.linspace(lo_m, hi_m, count)
    values = slot_rate(grid, r_m, environment, power_w)
    k = int(np.argmax(values))
    best_z, best_rate = float(grid[k]), float(values[k])
    left, right = float(grid[max(k - 1, 0)]), float(grid[min(k + 1, count - 1)])
    polished = minimize_scalar(
        lambda z: -float(slot_rate(z, r_m, environment, power_w)),
        bounds=(left, right),
        method="bounded",
        options={"xatol": 1e-10},
    )
    if -polished.fun > best_rate:
        best_z, best_rate = float(polished.x), float(-polished.fun)
    return best_z, best_rate
