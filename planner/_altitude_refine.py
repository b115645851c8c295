r"""Issue 26: the altitude profile refined past the grid of :func:`planner.altitude.best_profile`.

For a fixed horizontal path the altitude step maximises

.. math:: \sum_{n=1}^{N} R_n(z[n]) \quad \text{s.t.} \quad
          lo[n] \le z[n] \le hi[n], \quad |z[n] - z[n-1]| \le c_{\max} \tau,

with every :math:`R_n` smooth in :math:`z` under ``probabilistic_los``.  The
grid programme leaves each altitude within a grid spacing of its optimum
(a 1.2 m spacing on 10-300 m); this module closes that gap with a zoomed
dynamic programme: every breaking point gets a small window of levels
around its current altitude (clipped to its admissible interval), the exact
programme over these per-point levels is solved with the climb limit, and
each window shrinks around the new altitude, except where the choice sits
on the window's edge (the optimum lies further out: the window moves there
at its size).

Why a programme, not one bounded 1-D search per breaking point: where the
climb limit binds between two breaking points that both want to move the
same way (one pulled up, the other held by it), a search over one altitude
at a time, the others fixed, cannot move either, while the programme moves
both together.  Every pass keeps the current profile among its candidates,
so the value never falls; the window is the search's bracket, and it ends
below ``tol_m``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np

from planner.altitude import AltitudeRange, altitude_bounds
from planner.model import FloatArray

#: Levels per breaking point and pass (odd: the centre is the current altitude).
LEVELS = 17
#: Window half-width after a pass, relative to before, where the choice is inside it:
#: the optimum is then within one level spacing (2 / (LEVELS - 1) of the half-width).
SHRINK = 4.0 / (LEVELS - 1)
#: The refinement ends when every window is narrower than this (m), or after MAX_PASSES.
TOL_M = 1e-7
MAX_PASSES = 60

#: The switch of :func:`switched` (a mutable cell: no module-level ``global``).
_SWITCH = {"on": True}


def enabled() -> bool:
    """Whether :func:`planner.altitude_plan.profile_for` refines the grid profile."""
    return _SWITCH["on"]


@contextmanager
def switched(on: bool) -> Iterator[None]:
    """The refinement on (or off) for the duration of a ``with`` block (benchmarks, tests)."""
    previous, _SWITCH["on"] = _SWITCH["on"], on
    try:
        yield
    finally:
        _SWITCH["on"] = previous


def refine_profile(
    spec: AltitudeRange,
    slots: int,
    slot_duration_s: float,
    slot_values: Callable[[FloatArray], FloatArray],
    z_m: FloatArray,
    half_width_m: float,
    *,
    tol_m: float = TOL_M,
    max_passes: int = MAX_PASSES,
) -> FloatArray:
    r"""A profile ``z[0..N]`` at least as good as ``z_m`` under ``slot_values``, locally optimal.

    Parameters
    ----------
    slot_values
        ``(N, K)`` altitudes (row ``n - 1``: candidates of slot ``n``) to the slot
        values ``(N, K)`` (``-inf`` where infeasible).
    z_m
        A feasible profile ``(N + 1,)`` (the grid programme's).
    half_width_m
        The first window's half-width (the grid spacing: the optimum is within it
        unless the climb limit couples the points).
    """
    lo, hi = altitude_bounds(spec, slots, slot_duration_s)
    step = spec.max_climb_mps * slot_duration_s * (1.0 + 1e-12)
    z = np.clip(np.asarray(z_m, dtype=np.float64), lo, hi)
    width = np.full(slots + 1, float(half_width_m))
    # Nearest first: among equal values (z[0] earns nothing) argmax keeps the current altitude.
    spread = np.linspace(-1.0, 1.0, LEVELS)
    offsets = spread[np.argsort(np.abs(spread), kind="stable")]
    offsets[0] = 0.0
    rows = np.arange(LEVELS)
    for _ in range(max_passes):
        if width.max() < tol_m:
            break
        levels = np.clip(z[:, None] + width[:, None] * offsets[None, :], lo[:, None], hi[:, None])
        levels[:, 0] = z  # the current profile is always a candidate
        values = slot_values(levels[1:])  # (N, K)
        score = np.zeros(LEVELS)  # z[0] earns nothing (slot n flies at z[n])
        back = np.zeros((slots + 1, LEVELS), dtype=np.intp)
        for n in range(1, slots + 1):
            reach = np.abs(levels[n][:, None] - levels[n - 1][None, :]) <= step
            total = np.where(reach, score[None, :], -np.inf)
            back[n] = total.argmax(axis=1)
            score = total[rows, back[n]] + values[n - 1]
        pick = int(score.argmax())
        if not np.isfinite(score[pick]):
            # Not from a feasible profile (its clipping moved it off a climb limit): keep it.
            return np.asarray(z_m, dtype=np.float64)
        chosen = np.empty(slots + 1, dtype=np.intp)
        for n in range(slots, -1, -1):
            chosen[n] = pick
            pick = int(back[n, pick])
        new = levels[np.arange(slots + 1), chosen]
        # On the window's edge and free to go further: the optimum may lie beyond; move there.
        side = offsets[chosen]
        edge = ((side == -1.0) & (new > lo)) | ((side == 1.0) & (new < hi))
        width = np.where(edge & (new != z), width, width * SHRINK)
        z = new
    return z
