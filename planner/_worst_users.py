r"""Which users can be a group's worst inside the trajectory step's region (exact pruning).

The step's epigraph :math:`L \ge H^2 + \max_u \lVert q - r_u \rVert^2` needs a
cone for user ``u`` only if ``u`` can be the farthest user at some point
``q`` the step may reach.  A user is left out when it provably cannot:

* it repeats the position of a user listed before it (padding, co-located users);
* (any region) it lies strictly inside the convex hull of the others: a convex
  function's maximum over a polygon is attained at a vertex, so
  :math:`\lVert q - r_u \rVert \le \max_v \lVert q - r_v \rVert` for every
  ``q``; in the plane, ``u`` is inside when the directions :math:`r_v - r_u`
  leave no angular gap of :math:`\pi` or more;
* (trust region :math:`\lVert q - q^0 \rVert \le \rho`) one other user ``v`` is
  at least as far from every point of the disk:
  :math:`\lVert q - r_v \rVert^2 - \lVert q - r_u \rVert^2 = d_v^2 - d_u^2 - 2
  (q - q^0) \cdot (r_u - r_v)` (:math:`d` the distances from :math:`q^0`) is
  at least :math:`d_v^2 - d_u^2 - 2 \rho \lVert r_u - r_v \rVert`, so ``u`` is
  dominated when that is positive.

Each relation implies a strictly larger distance from :math:`q^0` or a
strictly earlier index (hull members: at a point where a non-vertex were the
farthest, strict convexity of :math:`\lVert\cdot\rVert^2` would make a vertex
farther still), so chains of left-out users end at a kept one: the maximum
over the kept users equals the maximum over all on the whole region, and the
cone programme has the same optimum.  Margins err towards keeping a user.
"""

from __future__ import annotations

import math

import numpy as np

from planner import _jit
from planner.model import BoolArray, FloatArray

#: Relative margin on the trust radius and on the squared distances (keeps users near a tie).
_RADIUS_MARGIN = 1e-6
_ROUND_MARGIN = 1e-12
#: Angular margin (rad) of the hull test: a user on or near the hull's boundary is kept.
_ANGLE_MARGIN = 1e-9


def worst_candidates(
    users_m: FloatArray, points_m: FloatArray, wanted: BoolArray, trust_radius_m: float | None
) -> BoolArray:
    """The users (``(M, U)`` mask, a subset of ``wanted``) whose cones the step needs.

    ``users_m`` is ``(M, U, 2)`` (one row per group and slot), ``points_m`` the
    current point of each row ``(M, 2)``; ``wanted`` marks the users that
    exist (every row has at least one).  See the module docstring.  With the
    compiled kernels on, :func:`_candidates_loop` does the same arithmetic.
    """
    if _jit.enabled():
        return _candidates_loop(
            np.ascontiguousarray(users_m, dtype=np.float64),
            np.ascontiguousarray(points_m, dtype=np.float64),
            np.ascontiguousarray(wanted, dtype=np.bool_),
            -1.0 if trust_radius_m is None else float(trust_radius_m),
        )
    keep = wanted.copy()
    n_rows, width = keep.shape
    if width < 2 or n_rows == 0:
        return keep
    delta = users_m[:, :, None, :] - users_m[:, None, :, :]  # [m, u, v]: r_u - r_v
    sep2 = np.einsum("muvk,muvk->muv", delta, delta)
    both = keep[:, :, None] & keep[:, None, :]
    earlier = np.tri(width, k=-1, dtype=bool)  # [u, v]: v < u
    keep &= ~np.any(both & (sep2 == 0.0) & earlier, axis=2)
    if trust_radius_m is not None:
        offset = users_m - points_m[:, None, :]
        d2 = np.einsum("muk,muk->mu", offset, offset)
        lead = d2[:, None, :] - d2[:, :, None]  # [m, u, v]: d_v^2 - d_u^2
        reach = 2.0 * trust_radius_m * (1.0 + _RADIUS_MARGIN) * np.sqrt(sep2)
        slack = _ROUND_MARGIN * (d2[:, None, :] + d2[:, :, None])
        both = keep[:, :, None] & keep[:, None, :]
        keep &= ~np.any(both & (sep2 > 0.0) & (lead > reach + slack), axis=2)
    rows = np.flatnonzero(keep.sum(axis=1) >= 4)  # strictly inside a hull: three others or more
    if len(rows):
        keep[rows] &= ~_inside_hull(users_m[rows], keep[rows])
    return keep


def _inside_hull(users_m: FloatArray, keep: BoolArray) -> BoolArray:
    """``(M, U)``: kept users strictly inside the convex hull of the other kept users."""
    width = keep.shape[1]
    delta = users_m[:, None, :, :] - users_m[:, :, None, :]  # [m, u, v]: r_v - r_u
    angle = np.arctan2(delta[..., 1], delta[..., 0])
    other = keep[:, :, None] & keep[:, None, :] & ~np.eye(width, dtype=bool)
    # An invalid direction repeats a valid one (a zero gap): the rows have three or more
    # kept users, so every kept user has a kept other.
    first = np.argmax(other, axis=2)
    fill = np.take_along_axis(angle, first[..., None], axis=2)
    angle = np.sort(np.where(other, angle, fill), axis=2)
    gaps = np.diff(angle, axis=2)
    wrap = angle[..., 0] + 2.0 * math.pi - angle[..., -1]
    widest = np.maximum(gaps.max(axis=2), wrap) if width > 1 else wrap
    enough = other.sum(axis=2) >= 3
    inside: BoolArray = keep & enough & (widest < math.pi - _ANGLE_MARGIN)
    return inside


@_jit.kernel
def _candidates_loop(
    users_m: FloatArray, points_m: FloatArray, wanted: BoolArray, trust_radius_m: float
) -> BoolArray:
    """:func:`worst_candidates` row by row (``trust_radius_m < 0``: no trust region)."""
    n_rows, width = wanted.shape
    keep = wanted.copy()
    if width < 2 or n_rows == 0:
        return keep
    distinct = np.empty(width, dtype=np.bool_)
    free = np.empty(width, dtype=np.bool_)
    d2 = np.empty(width)
    angles = np.empty(width)
    for m in range(n_rows):
        for u in range(width):  # a repeat of an earlier wanted user
            distinct[u] = wanted[m, u]
            for v in range(u):
                if wanted[m, u] and wanted[m, v]:
                    dx = users_m[m, u, 0] - users_m[m, v, 0]
                    dy = users_m[m, u, 1] - users_m[m, v, 1]
                    if dx * dx + dy * dy == 0.0:
                        distinct[u] = False
        for u in range(width):
            free[u] = distinct[u]
        if trust_radius_m >= 0.0:
            for u in range(width):
                ox = users_m[m, u, 0] - points_m[m, 0]
                oy = users_m[m, u, 1] - points_m[m, 1]
                d2[u] = ox * ox + oy * oy
            for u in range(width):
                if not distinct[u]:
                    continue
                for v in range(width):
                    if not distinct[v]:
                        continue
                    dx = users_m[m, u, 0] - users_m[m, v, 0]
                    dy = users_m[m, u, 1] - users_m[m, v, 1]
                    sep2 = dx * dx + dy * dy
                    reach = 2.0 * trust_radius_m * (1.0 + _RADIUS_MARGIN) * math.sqrt(sep2)
                    slack = _ROUND_MARGIN * (d2[v] + d2[u])
                    if sep2 > 0.0 and d2[v] - d2[u] > reach + slack:
                        free[u] = False
                        break
        count = 0
        for u in range(width):
            keep[m, u] = free[u]
            if free[u]:
                count += 1
        if count < 4:
            continue
        for u in range(width):  # strictly inside the hull of the other kept users
            if not free[u]:
                continue
            k = 0
            unknown = False  # a NaN direction (non-finite positions): the twin keeps the user
            for v in range(width):
                if free[v] and v != u:
                    angles[k] = math.atan2(
                        users_m[m, v, 1] - users_m[m, u, 1], users_m[m, v, 0] - users_m[m, u, 0]
                    )
                    unknown |= math.isnan(angles[k])
                    k += 1
            if unknown:
                continue
            ordered = np.sort(angles[:k])
            widest = ordered[0] + 2.0 * math.pi - ordered[k - 1]
            for j in range(1, k):
                widest = max(widest, ordered[j] - ordered[j - 1])
            if widest < math.pi - _ANGLE_MARGIN:
                keep[m, u] = False
    return keep
