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
  farther from every point of the disk:
  :math:`\lVert q - r_v \rVert^2 - \lVert q - r_u \rVert^2 = d_v^2 - d_u^2 - 2
  (q - q^0) \cdot (r_u - r_v)` (:math:`d` the distances from :math:`q^0`) is
  at least :math:`d_v^2 - d_u^2 - 2 \rho \lVert r_u - r_v \rVert`, so ``u`` is
  dominated when that is positive;
* (no trust region) the same over the lens that the speed limit leaves the
  point, :math:`\lVert q[n] - q[0] \rVert \le n S_{\max}`,
  :math:`\lVert q[n] - q[N] \rVert \le (N - n) S_{\max}`: the difference is
  linear in ``q``, so its minimum over the lens is at a disk's own minimiser
  (where that lies in the other disk) or at a corner.

Why the maximum over the kept users is the maximum over all, at every point
``q`` of the region: a user dominated there is strictly nearer than another,
and a user strictly inside the hull of others is strictly nearer than one of
them (strict convexity of :math:`\lVert q - \cdot \rVert^2`), so neither is a
farthest user at ``q``; a repeat is as far as the user it repeats.  The cone
programme therefore has the same optimum.  Margins err towards keeping a user.
"""

from __future__ import annotations

import math

import numpy as np

from planner import _jit
from planner.model import BoolArray, FloatArray

#: Relative margin on the trust radius and on the squared distances (keeps users near a tie).
_RADIUS_MARGIN = 1e-6
_ROUND_MARGIN = 1e-12
#: Relative margin of the lens test (its corners are computed, not given).
_LENS_MARGIN = 1e-9
#: Angular margin (rad) of the hull test: a user on or near the hull's boundary is kept.
_ANGLE_MARGIN = 1e-9


Lens = tuple[FloatArray, FloatArray, FloatArray, FloatArray]


def worst_candidates(
    users_m: FloatArray,
    points_m: FloatArray,
    wanted: BoolArray,
    trust_radius_m: float | None,
    lens: Lens | None = None,
) -> BoolArray:
    """The users (``(M, U)`` mask, a subset of ``wanted``) whose cones the step needs.

    ``users_m`` is ``(M, U, 2)`` (one row per group and slot), ``points_m`` the
    current point of each row ``(M, 2)``; ``wanted`` marks the users that
    exist (every row has at least one).  Without a trust region, ``lens =
    (centre_a, radius_a, centre_b, radius_b)`` (``(M, 2)``, ``(M,)`` each) may
    say that each row's point stays in the intersection of two disks (the
    speed limit's reach from both ends).  See the module docstring.  With the
    compiled kernels on, :func:`_candidates_loop` does the same arithmetic (in the C
    extension ``planner/_native.pyx`` where it was built, else numba).
    """
    n_rows = len(wanted)
    if lens is None or trust_radius_m is not None:
        lens = (
            np.zeros((n_rows, 2)),
            np.full(n_rows, -1.0),
            np.zeros((n_rows, 2)),
            np.ones(n_rows),
        )
    if _jit.enabled():
        return _candidates_loop(
            np.ascontiguousarray(users_m, dtype=np.float64),
            np.ascontiguousarray(points_m, dtype=np.float64),
            np.ascontiguousarray(wanted, dtype=np.bool_),
            -1.0 if trust_radius_m is None else float(trust_radius_m),
            *(np.ascontiguousarray(x, dtype=np.float64) for x in lens),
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
    elif np.any(lens[1] >= 0.0):
        with np.errstate(invalid="ignore", divide="ignore"):
            keep &= ~_lens_dominated(users_m - points_m[:, None, :], keep, lens, points_m)
    rows = np.flatnonzero(keep.sum(axis=1) >= 4)  # strictly inside a hull: three others or more
    if len(rows):
        keep[rows] &= ~_inside_hull(users_m[rows], keep[rows])
    return keep


def _lens_dominated(
    users: FloatArray, keep: BoolArray, lens: Lens, origin: FloatArray
) -> BoolArray:
    r"""``(M, U)``: kept users that another kept user is farther than on the whole lens.

    :math:`\lVert q - r_v \rVert^2 - \lVert q - r_u \rVert^2 = g \cdot q + c` with
    :math:`g = 2 (r_u - r_v)`, :math:`c = |r_v|^2 - |r_u|^2` is linear in ``q``; its
    minimum over the intersection of two disks is at a disk's own minimiser where that
    lies in the other disk, else at a corner.  Coordinates relative to ``origin``;
    rows with a negative ``radius_a`` have no lens.
    """
    centre_a, radius_a, centre_b, radius_b = lens
    ca, cb = centre_a - origin, centre_b - origin
    ra, rb = radius_a * (1.0 + _RADIUS_MARGIN), radius_b * (1.0 + _RADIUS_MARGIN)
    x, y = users[..., 0], users[..., 1]
    gx = 2.0 * (x[:, :, None] - x[:, None, :])  # [m, u, v]
    gy = 2.0 * (y[:, :, None] - y[:, None, :])
    n2 = x * x + y * y
    const = n2[:, None, :] - n2[:, :, None]
    norm = np.sqrt(gx * gx + gy * gy)
    hx, hy = gx / norm, gy / norm
    best = np.full(gx.shape, np.inf)
    for c1, r1, c2, r2 in ((ca, ra, cb, rb), (cb, rb, ca, ra)):
        qx = c1[:, 0, None, None] - r1[:, None, None] * hx
        qy = c1[:, 1, None, None] - r1[:, None, None] * hy
        ex, ey = qx - c2[:, 0, None, None], qy - c2[:, 1, None, None]
        inside = ex * ex + ey * ey <= (r2 * r2)[:, None, None]
        value = gx * qx + gy * qy
        best = np.where(inside & (value < best), value, best)
    dx, dy = cb[:, 0] - ca[:, 0], cb[:, 1] - ca[:, 1]
    d = np.sqrt(dx * dx + dy * dy)
    meet = (d > 0.0) & (d <= ra + rb) & (d >= np.abs(ra - rb))
    a = (ra * ra - rb * rb + d * d) / (2.0 * d)
    h = np.sqrt(np.maximum(ra * ra - a * a, 0.0))
    ux, uy = dx / d, dy / d
    for sign in (1.0, -1.0):
        px = ca[:, 0] + a * ux - sign * h * uy
        py = ca[:, 1] + a * uy + sign * h * ux
        value = gx * px[:, None, None] + gy * py[:, None, None]
        best = np.where(meet[:, None, None] & (value < best), value, best)
    far = np.maximum(
        np.sqrt(ca[:, 0] * ca[:, 0] + ca[:, 1] * ca[:, 1]) + ra,
        np.sqrt(cb[:, 0] * cb[:, 0] + cb[:, 1] * cb[:, 1]) + rb,
    )
    slack = _LENS_MARGIN * (n2[:, None, :] + n2[:, :, None] + (far * far)[:, None, None])
    both = keep[:, :, None] & keep[:, None, :] & (radius_a >= 0.0)[:, None, None]
    beaten = both & (norm > 0.0) & (best < np.inf) & (best + const > slack)
    dominated: BoolArray = np.any(beaten, axis=2)
    return dominated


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
def _lens_min(gx: float, gy: float, ca: FloatArray, ra: float, cb: FloatArray, rb: float) -> float:
    """The minimum of ``gx x + gy y`` over the lens, as :func:`_lens_dominated` finds it."""
    norm = math.sqrt(gx * gx + gy * gy)
    hx, hy = gx / norm, gy / norm
    best = np.inf
    for order in range(2):
        c1x, c1y, r1 = (ca[0], ca[1], ra) if order == 0 else (cb[0], cb[1], rb)
        c2x, c2y, r2 = (cb[0], cb[1], rb) if order == 0 else (ca[0], ca[1], ra)
        qx = c1x - r1 * hx
        qy = c1y - r1 * hy
        ex, ey = qx - c2x, qy - c2y
        value = gx * qx + gy * qy
        if ex * ex + ey * ey <= r2 * r2 and value < best:
            best = value
    dx, dy = cb[0] - ca[0], cb[1] - ca[1]
    d = math.sqrt(dx * dx + dy * dy)
    if d > 0.0 and d <= ra + rb and d >= abs(ra - rb):
        a = (ra * ra - rb * rb + d * d) / (2.0 * d)
        h = math.sqrt(max(ra * ra - a * a, 0.0))
        ux, uy = dx / d, dy / d
        for sign in (1.0, -1.0):
            px = ca[0] + a * ux - sign * h * uy
            py = ca[1] + a * uy + sign * h * ux
            value = gx * px + gy * py
            if value < best:  # noqa: PLR1730 - not min(): a NaN must not replace it (the twin)
                best = value
    return best


@_jit.kernel
def _candidates_loop(
    users_m: FloatArray,
    points_m: FloatArray,
    wanted: BoolArray,
    trust_radius_m: float,
    centre_a: FloatArray,
    radius_a: FloatArray,
    centre_b: FloatArray,
    radius_b: FloatArray,
) -> BoolArray:
    """:func:`worst_candidates` row by row (``trust_radius_m < 0``: no trust region,
    ``radius_a[m] < 0``: no lens)."""
    n_rows, width = wanted.shape
    keep = wanted.copy()
    if width < 2 or n_rows == 0:
        return keep
    distinct = np.empty(width, dtype=np.bool_)
    free = np.empty(width, dtype=np.bool_)
    d2 = np.empty(width)
    angles = np.empty(width)
    ca = np.empty(2)
    cb = np.empty(2)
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
        elif radius_a[m] >= 0.0:
            ca[0], ca[1] = centre_a[m, 0] - points_m[m, 0], centre_a[m, 1] - points_m[m, 1]
            cb[0], cb[1] = centre_b[m, 0] - points_m[m, 0], centre_b[m, 1] - points_m[m, 1]
            ra = radius_a[m] * (1.0 + _RADIUS_MARGIN)
            rb = radius_b[m] * (1.0 + _RADIUS_MARGIN)
            far = max(
                math.sqrt(ca[0] * ca[0] + ca[1] * ca[1]) + ra,
                math.sqrt(cb[0] * cb[0] + cb[1] * cb[1]) + rb,
            )
            for u in range(width):
                if not distinct[u]:
                    continue
                xu = users_m[m, u, 0] - points_m[m, 0]
                yu = users_m[m, u, 1] - points_m[m, 1]
                for v in range(width):
                    if not distinct[v]:
                        continue
                    xv = users_m[m, v, 0] - points_m[m, 0]
                    yv = users_m[m, v, 1] - points_m[m, 1]
                    gx = 2.0 * (xu - xv)
                    gy = 2.0 * (yu - yv)
                    if not math.sqrt(gx * gx + gy * gy) > 0.0:
                        continue
                    best = _lens_min(gx, gy, ca, ra, cb, rb)
                    n2u = xu * xu + yu * yu
                    n2v = xv * xv + yv * yv
                    slack = _LENS_MARGIN * (n2v + n2u + far * far)
                    if best < np.inf and best + (n2v - n2u) > slack:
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
