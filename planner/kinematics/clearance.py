r"""Airspace clearance of the one trajectory representation (issue 21), offline and online.

Two pieces, shared by :mod:`planner.kinematic_plan` (offline plans) and
:mod:`planner.online.decision` (each online decision's piece):

* :func:`separating_halfplanes`: the separating lines of a polyline's segments from
  the zones' convex pieces, for :func:`planner.kinematics.fit.fit` (every Bezier
  control point of a slot's piece on the free side: the whole piece, its convex
  hull, clear).  Each line is moved :math:`2 A d^2 / 8` further out so that the
  sampled chords keep the check of :func:`sampled_clearance_m`.
* :func:`sampled_clearance_m`: the sampled path's clearance.  Between two samples
  ``d`` apart the curve leaves their chord by at most :math:`A d^2 / 8`
  (:math:`\lVert p''\rVert \le A`), so a sampled polyline that clears the zones
  (grown by the margin) by that much keeps every point of the trajectory out of them.

The airspace stack (shapely, scipy) is imported here only when called (issue 22).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from planner.model import FloatArray

if TYPE_CHECKING:
    from planner.airspace.zones import Airspace

#: Reach of the separating lines, in slots of S_max (zones farther off need none).
REACH_STEPS = 4.0


def chord_sag_m(max_accel_mps2: float, dt_s: float) -> float:
    r""":math:`A d^2 / 8`: how far the curve may leave the chord of two samples ``dt_s`` apart."""
    return max_accel_mps2 * dt_s**2 / 8.0


def separating_halfplanes(
    airspace: Airspace, step_m: float, max_accel_mps2: float, dt_s: float, q: FloatArray
) -> tuple[np.ndarray, FloatArray, FloatArray]:
    """``(segment, normal, offset)`` of :func:`planner.kinematics.fit.fit` for the polyline
    ``q`` (unit normals, offsets moved out by twice the chord sag)."""
    from planner.airspace.zones import geometry

    geom = geometry(airspace, step_m)
    segment, normal, offset, _ = geom.separating_halfplanes(q, REACH_STEPS * step_m)
    sag = chord_sag_m(max_accel_mps2, dt_s)
    norms = np.linalg.norm(normal, axis=1)
    return segment, normal / norms[:, None], offset / norms + 2.0 * sag


def sampled_clearance_m(
    airspace: Airspace, position_m: FloatArray, max_accel_mps2: float, dt_s: float
) -> tuple[float, float] | None:
    """``(clearance, needed)``: the sampled polyline's smallest distance to a zone or the
    boundary, and the distance it needs (the margin plus the chord sag); None without
    zones or a boundary.  Every point of the curve keeps the margin iff clearance >= needed
    (sufficient); ``clearance - sag`` is the curve's certified clearance."""
    from planner.airspace.zones import path_clearance_m

    clearance = path_clearance_m(airspace, position_m)
    if clearance is None:
        return None
    return clearance, airspace.margin_m + chord_sag_m(max_accel_mps2, dt_s)
