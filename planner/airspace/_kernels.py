r"""Compiled segment and point tests of the airspace (issue 11; see :mod:`planner._jit`).

The planner asks :class:`planner.airspace.zones.AirspaceGeometry` whether a few
thousand short segments keep out of a handful of disks and polygons.  shapely
answers exactly but spends most of its time building one ``LineString`` per
segment; these loops answer the same question from the polygons' edges.

They are *conservative*: a kernel may call an allowed segment blocked, never a
blocked one allowed.  Each test blocks a segment that comes within
:math:`\tau_s = ` :data:`REL_TOL` :math:`\cdot \max(1, |x|_\infty)` of a
piece (the scale of the coordinates involved), where shapely would block only
a segment that meets it.  Why this covers every rounding error:

* two segments that truly cross are reported crossing by the signs of the four
  orientations unless one orientation is wrong, which needs an end point within
  a few ulps (:math:`\approx 10^{-15}` of the scale) of the other segment's line;
  the end point is then within the same distance of the other *segment* or the
  other segment's nearer end is within it of the first one, so one of the four
  end-point distances is :math:`\le \tau_s`;
* a segment inside a polygon without meeting its edges has its first end
  inside; the crossing count (a ray towards +x, half-open in y) errs only for a
  point within a few ulps of an edge, which the distance test blocks;
* a disk is met when the distance of its centre to the segment is at most the
  radius; the kernel blocks it up to the radius plus :math:`\tau_s`;
* a point is in the convex hull (closed) only if it is at least :math:`\tau_s`
  inside every edge's line.

The numpy twins are shapely's exact tests in :mod:`planner.airspace.zones`.
"""

from __future__ import annotations

import math

import numpy as np

from planner import _jit
from planner.model import BoolArray, FloatArray, IntArray

#: Relative tolerance (to the coordinates' scale) by which the kernels err toward "blocked".
REL_TOL = 1e-10


@_jit.kernel
def _closest_on_segment(
    px: float, py: float, ax: float, ay: float, bx: float, by: float
) -> tuple[float, float, float]:
    """The point of the segment ``a -> b`` closest to ``p``, and its distance."""
    dx, dy = bx - ax, by - ay
    dd = dx * dx + dy * dy
    t = 0.0
    if dd > 0.0:
        t = ((px - ax) * dx + (py - ay) * dy) / dd
        t = min(max(t, 0.0), 1.0)
    qx, qy = ax + t * dx, ay + t * dy
    ex, ey = px - qx, py - qy
    return math.sqrt(ex * ex + ey * ey), qx, qy


@_jit.kernel
def _point_segment(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    """Distance from the point ``p`` to the segment ``a -> b``."""
    return _closest_on_segment(px, py, ax, ay, bx, by)[0]


@_jit.kernel
def _crossing(
    ax: float, ay: float, bx: float, by: float, cx: float, cy: float, dx: float, dy: float
) -> float:
    """Where ``a -> b`` strictly crosses ``c -> d`` (each segment's ends strictly on either
    side of the other's line), as the fraction along ``a -> b``; -1.0 when they do not."""
    o1 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    o2 = (bx - ax) * (dy - ay) - (by - ay) * (dx - ax)
    o3 = (dx - cx) * (ay - cy) - (dy - cy) * (ax - cx)
    o4 = (dx - cx) * (by - cy) - (dy - cy) * (bx - cx)
    if ((o1 > 0.0 and o2 < 0.0) or (o1 < 0.0 and o2 > 0.0)) and (
        (o3 > 0.0 and o4 < 0.0) or (o3 < 0.0 and o4 > 0.0)
    ):
        return o3 / (o3 - o4)
    return -1.0


@_jit.kernel
def _segments_near(
    ax: float,
    ay: float,
    bx: float,
    by: float,
    cx: float,
    cy: float,
    dx: float,
    dy: float,
    tol: float,
) -> bool:
    """Segments ``a -> b`` and ``c -> d`` cross or come within ``tol`` (conservative)."""
    if _crossing(ax, ay, bx, by, cx, cy, dx, dy) >= 0.0:
        return True
    if _point_segment(cx, cy, ax, ay, bx, by) <= tol:
        return True
    if _point_segment(dx, dy, ax, ay, bx, by) <= tol:
        return True
    if _point_segment(ax, ay, cx, cy, dx, dy) <= tol:
        return True
    return _point_segment(bx, by, cx, cy, dx, dy) <= tol


@_jit.kernel
def _polygon_blocks(
    ax: float,
    ay: float,
    bx: float,
    by: float,
    edges: FloatArray,
    start: int,
    stop: int,
    tol: float,
) -> bool:
    """The segment meets (or comes within ``tol`` of) the polygon whose ring edges are
    ``edges[start:stop]`` (rows ``x0, y0, x1, y1``; every ring, holes included)."""
    inside = False
    for e in range(start, stop):
        cx, cy, dx, dy = edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3]
        if _segments_near(ax, ay, bx, by, cx, cy, dx, dy, tol):
            return True
        if (cy > ay) != (dy > ay):
            x_cross = cx + (ay - cy) * (dx - cx) / (dy - cy)
            if ax < x_cross:
                inside = not inside
    return inside


@_jit.kernel
def _scale(ax: float, ay: float, bx: float, by: float, base: float) -> float:
    return max(base, abs(ax), abs(ay), abs(bx), abs(by))


@_jit.kernel
def _segments_allowed_loop(
    a: FloatArray,
    b: FloatArray,
    centres: FloatArray,
    radii: FloatArray,
    hull: FloatArray,
    edges: FloatArray,
    starts: IntArray,
    boxes: FloatArray,
    base: float,
    rel: float,
) -> BoolArray:
    """``(S,)``: segment ``a[s] -> b[s]`` keeps out of every disk and polygon (the polygon
    ``k`` has the edges ``starts[k]:starts[k + 1]`` and the box ``boxes[k]``) and both its
    ends lie in the convex hull ``hull`` (edge rows, counter-clockwise; no rows: no hull)."""
    n = a.shape[0]
    ok = np.ones(n, dtype=np.bool_)
    for s in range(n):
        ax, ay, bx, by = a[s, 0], a[s, 1], b[s, 0], b[s, 1]
        tol = rel * _scale(ax, ay, bx, by, base)
        for d in range(centres.shape[0]):
            if _point_segment(centres[d, 0], centres[d, 1], ax, ay, bx, by) <= radii[d] + tol:
                ok[s] = False
                break
        if not ok[s]:
            continue
        for h in range(hull.shape[0]):
            cx, cy, dx, dy = hull[h, 0], hull[h, 1], hull[h, 2], hull[h, 3]
            ex, ey = dx - cx, dy - cy
            length = math.sqrt(ex * ex + ey * ey)
            if length == 0.0:
                continue
            if (ex * (ay - cy) - ey * (ax - cx)) < tol * length or (
                ex * (by - cy) - ey * (bx - cx)
            ) < tol * length:
                ok[s] = False
                break
        if not ok[s]:
            continue
        lox, hix = min(ax, bx) - tol, max(ax, bx) + tol
        loy, hiy = min(ay, by) - tol, max(ay, by) + tol
        for k in range(boxes.shape[0]):
            if lox > boxes[k, 2] or hix < boxes[k, 0] or loy > boxes[k, 3] or hiy < boxes[k, 1]:
                continue
            if _polygon_blocks(ax, ay, bx, by, edges, starts[k], starts[k + 1], tol):
                ok[s] = False
                break
    return ok


@_jit.kernel
def _blocker_clearance_loop(
    p: FloatArray, edges: FloatArray, starts: IntArray, base: float, rel: float
) -> FloatArray:
    """``(P,)`` distance of each point to the nearest polygon (0 inside), less the
    tolerance: never more than the exact distance (a lower bound for clearance tests)."""
    out = np.empty(p.shape[0])
    for i in range(p.shape[0]):
        px, py = p[i, 0], p[i, 1]
        tol = rel * max(base, abs(px), abs(py))
        best = math.inf
        for k in range(starts.shape[0] - 1):
            inside = False
            for e in range(starts[k], starts[k + 1]):
                cx, cy, dx, dy = edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3]
                best = min(best, _point_segment(px, py, cx, cy, dx, dy))
                if (cy > py) != (dy > py) and px < cx + (py - cy) * (dx - cx) / (dy - cy):
                    inside = not inside
            if inside:
                best = 0.0
                break
        out[i] = max(best - tol, 0.0)
    return out


@_jit.kernel
def _point_segment_distance_loop(
    centre: FloatArray, a: FloatArray, b: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """:func:`planner.airspace.zones._point_segment_distance` as loops (the same operations)."""
    n, m = a.shape[0], centre.shape[0]
    dist = np.empty((n, m))
    tt = np.empty((n, m))
    for s in range(n):
        dx, dy = b[s, 0] - a[s, 0], b[s, 1] - a[s, 1]
        dd = dx * dx + dy * dy
        for k in range(m):
            t = 0.0
            if dd > 0.0:
                t = ((centre[k, 0] - a[s, 0]) * dx + (centre[k, 1] - a[s, 1]) * dy) / dd
                t = min(max(t, 0.0), 1.0)
            ex = centre[k, 0] - (a[s, 0] + t * dx)
            ey = centre[k, 1] - (a[s, 1] + t * dy)
            dist[s, k] = math.sqrt(ex * ex + ey * ey)
            tt[s, k] = t
    return dist, tt


@_jit.kernel
def _segment_triangle(
    ax: float, ay: float, bx: float, by: float, tri: FloatArray, t: int
) -> tuple[float, float, float, float, float]:
    """Distance from the segment ``a -> b`` to the triangle ``tri[t]`` (rows ``x0, y0, x1,
    y1, x2, y2``) and a closest pair ``(on the segment, on the triangle)``; 0 (with a common
    point twice) when they meet."""
    x0, y0, x1, y1, x2, y2 = tri[t, 0], tri[t, 1], tri[t, 2], tri[t, 3], tri[t, 4], tri[t, 5]
    for k in range(2):
        px, py = (ax, ay) if k == 0 else (bx, by)
        s0 = (x1 - x0) * (py - y0) - (y1 - y0) * (px - x0)
        s1 = (x2 - x1) * (py - y1) - (y2 - y1) * (px - x1)
        s2 = (x0 - x2) * (py - y2) - (y0 - y2) * (px - x2)
        if (s0 >= 0.0 and s1 >= 0.0 and s2 >= 0.0) or (s0 <= 0.0 and s1 <= 0.0 and s2 <= 0.0):
            return 0.0, px, py, px, py
    best, sx, sy, qx, qy = math.inf, ax, ay, ax, ay
    for e in range(3):
        cx, cy = tri[t, 2 * e], tri[t, 2 * e + 1]
        dx, dy = tri[t, (2 * e + 2) % 6], tri[t, (2 * e + 3) % 6]
        f = _crossing(ax, ay, bx, by, cx, cy, dx, dy)
        if f >= 0.0:
            ux, uy = ax + f * (bx - ax), ay + f * (by - ay)
            return 0.0, ux, uy, ux, uy
        d, ux, uy = _closest_on_segment(cx, cy, ax, ay, bx, by)
        if d < best:
            best, sx, sy, qx, qy = d, ux, uy, cx, cy
        d, ux, uy = _closest_on_segment(dx, dy, ax, ay, bx, by)
        if d < best:
            best, sx, sy, qx, qy = d, ux, uy, dx, dy
        d, ux, uy = _closest_on_segment(ax, ay, cx, cy, dx, dy)
        if d < best:
            best, sx, sy, qx, qy = d, ax, ay, ux, uy
        d, ux, uy = _closest_on_segment(bx, by, cx, cy, dx, dy)
        if d < best:
            best, sx, sy, qx, qy = d, bx, by, ux, uy
    return best, sx, sy, qx, qy


@_jit.kernel
def _triangles_within_loop(
    a: FloatArray, b: FloatArray, tris: FloatArray, reach: float
) -> tuple[IntArray, IntArray, FloatArray, FloatArray]:
    """The pairs (segment, triangle) within ``reach`` of each other, segment-major, with
    their distance and closest points ``(K, 4)``: ``x, y`` on the segment, then on the
    triangle."""
    n, m = a.shape[0], tris.shape[0]
    seg = np.empty(n * m, dtype=np.int64)
    tri = np.empty(n * m, dtype=np.int64)
    dist = np.empty(n * m)
    ends = np.empty((n * m, 4))
    k = 0
    for s in range(n):
        ax, ay, bx, by = a[s, 0], a[s, 1], b[s, 0], b[s, 1]
        for t in range(m):
            d, sx, sy, qx, qy = _segment_triangle(ax, ay, bx, by, tris, t)
            if d <= reach:
                seg[k], tri[k], dist[k] = s, t, d
                ends[k, 0], ends[k, 1], ends[k, 2], ends[k, 3] = sx, sy, qx, qy
                k += 1
    return seg[:k], tri[:k], dist[:k], ends[:k]


@_jit.kernel
def _halfplanes_loop(
    a: FloatArray,
    b: FloatArray,
    centres: FloatArray,
    radii: FloatArray,
    tris: FloatArray,
    reach: float,
    tri_reach: float,
    gap: float,
) -> tuple[IntArray, FloatArray, FloatArray, IntArray]:
    """:meth:`planner.airspace.zones.AirspaceGeometry._halfplanes` as loops: the separating lines
    of the disks (segment-major), then of the triangles (segment-major), and the touching
    segments (in the order found)."""
    n, nd, nt = a.shape[0], centres.shape[0], tris.shape[0]
    size = n * (nd + nt)
    seg = np.empty(size, dtype=np.int64)
    normal = np.empty((size, 2))
    offset = np.empty(size)
    touching = np.empty(size, dtype=np.int64)
    k = 0
    f = 0
    for s in range(n):
        ax, ay = a[s, 0], a[s, 1]
        dx, dy = b[s, 0] - ax, b[s, 1] - ay
        dd = dx * dx + dy * dy
        for c in range(nd):
            t = 0.0
            if dd > 0.0:
                t = ((centres[c, 0] - ax) * dx + (centres[c, 1] - ay) * dy) / dd
                t = min(max(t, 0.0), 1.0)
            ex = centres[c, 0] - (ax + t * dx)
            ey = centres[c, 1] - (ay + t * dy)
            g = math.sqrt(ex * ex + ey * ey) - radii[c]
            if not g <= reach:
                continue
            if g <= 1e-12:
                touching[f] = s
                f += 1
                continue
            nx = (ax + t * dx) - centres[c, 0]
            ny = (ay + t * dy) - centres[c, 1]
            length = math.sqrt(nx * nx + ny * ny)
            nx, ny = nx / length, ny / length
            seg[k], normal[k, 0], normal[k, 1] = s, nx, ny
            offset[k] = (nx * centres[c, 0] + ny * centres[c, 1]) + radii[c] + min(gap, 0.5 * g)
            k += 1
    for s in range(n):
        ax, ay, bx, by = a[s, 0], a[s, 1], b[s, 0], b[s, 1]
        for t in range(nt):
            d, sx, sy, qx, qy = _segment_triangle(ax, ay, bx, by, tris, t)
            if not d <= tri_reach:
                continue
            nx, ny = sx - qx, sy - qy
            length = math.sqrt(nx * nx + ny * ny)
            if length <= 1e-12:
                touching[f] = s
                f += 1
                continue
            nx, ny = nx / length, ny / length
            seg[k], normal[k, 0], normal[k, 1] = s, nx, ny
            offset[k] = (nx * qx + ny * qy) + min(gap, 0.5 * length)
            k += 1
    return seg[:k], normal[:k], offset[:k], touching[:f]


def halfplanes(
    a: FloatArray,
    b: FloatArray,
    centres: FloatArray,
    radii: FloatArray,
    tris: FloatArray,
    reach_m: float,
    gap_m: float,
) -> tuple[IntArray, FloatArray, FloatArray, IntArray]:
    """The kernel of the separating lines (see :func:`_halfplanes_loop`); the triangles'
    reach is widened by a hair as in :func:`triangles_within`."""
    seg, normal, offset, touching = _halfplanes_loop(
        _plain(a),
        _plain(b),
        centres,
        radii,
        tris,
        float(reach_m),
        _widened(reach_m),
        float(gap_m),
    )
    return np.asarray(seg), np.asarray(normal), np.asarray(offset), np.asarray(touching)


def _widened(reach_m: float) -> float:
    return float(reach_m) * (1.0 + 1e-12) + 1e-12


def triangles_within(
    a: FloatArray, b: FloatArray, tris: FloatArray, reach_m: float
) -> tuple[IntArray, IntArray, FloatArray, FloatArray]:
    """The pairs of :func:`_triangles_within_loop` (the triangle distances of
    :func:`_halfplanes_loop`, which the tests compare with shapely's); ``reach_m`` is
    widened by a hair (a piece more is one valid constraint more)."""
    seg, tri, dist, ends = _triangles_within_loop(_plain(a), _plain(b), tris, _widened(reach_m))
    return np.asarray(seg), np.asarray(tri), np.asarray(dist), np.asarray(ends)


# --------------------------------------------------------------------------- packing


def ring_edges(rings: list[FloatArray]) -> FloatArray:
    """``(E, 4)`` edge rows ``x0, y0, x1, y1`` of closed rings (last vertex = first)."""
    rows = [np.hstack([r[:-1], r[1:]]) for r in rings if len(r) > 1]
    if not rows:
        return np.zeros((0, 4))
    return np.ascontiguousarray(np.vstack(rows), dtype=np.float64)


def ccw_ring(ring: FloatArray) -> FloatArray:
    """The closed ring ``ring`` counter-clockwise (shoelace sign)."""
    x, y = ring[:, 0], ring[:, 1]
    area2 = float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))
    return ring if area2 >= 0.0 else ring[::-1].copy()


def _plain(x: FloatArray) -> FloatArray:
    """``x`` as a writeable C-contiguous float64 array: the one layout the kernels are
    compiled for (a read-only view, e.g. from ``np.broadcast_to``, would compile anew)."""
    if x.dtype == np.float64 and x.flags.c_contiguous and x.flags.writeable:
        return x
    return np.array(x, dtype=np.float64, order="C")


class Packed:
    """An airspace's planning pieces as contiguous float64 arrays for the kernels."""

    def __init__(
        self,
        centres: FloatArray,
        radii: FloatArray,
        hull_ring: FloatArray | None,
        blocker_rings: list[list[FloatArray]],
        blocker_boxes: FloatArray,
    ) -> None:
        self.centres = np.ascontiguousarray(centres, dtype=np.float64).reshape(-1, 2)
        self.radii = np.ascontiguousarray(radii, dtype=np.float64).reshape(-1)
        self.hull = np.zeros((0, 4)) if hull_ring is None else ring_edges([ccw_ring(hull_ring)])
        per = [ring_edges(rings) for rings in blocker_rings]
        self.edges = (
            np.ascontiguousarray(np.vstack(per)) if per else np.zeros((0, 4), dtype=np.float64)
        )
        self.starts = np.concatenate([[0], np.cumsum([len(e) for e in per])]).astype(np.int64)
        self.boxes = np.ascontiguousarray(blocker_boxes, dtype=np.float64).reshape(-1, 4)
        coords = [self.centres.ravel(), self.edges.ravel(), self.hull.ravel()]
        self.base = max(1.0, float(np.max(np.abs(np.concatenate(coords)), initial=0.0)))
        self.no_disks = (np.zeros((0, 2)), np.zeros(0))
        self.no_hull = np.zeros((0, 4))
        self.no_blockers = (np.zeros((0, 4)), np.zeros(1, dtype=np.int64), np.zeros((0, 4)))

    def blocker_clearance(self, p: FloatArray) -> FloatArray:
        """The kernel's lower bound of the distance to the polygon blockers."""
        return np.asarray(
            _blocker_clearance_loop(
                _plain(p).reshape(-1, 2), self.edges, self.starts, self.base, REL_TOL
            )
        )

    def segments_allowed(
        self,
        a: FloatArray,
        b: FloatArray,
        disks: bool = True,
        hull: bool = True,
        blockers: bool = True,
    ) -> BoolArray:
        """The kernel's test of the chosen pieces (see :func:`_segments_allowed_loop`)."""
        a, b = _plain(a).reshape(-1, 2), _plain(b).reshape(-1, 2)
        centres, radii = (self.centres, self.radii) if disks else self.no_disks
        edges, starts, boxes = (
            (self.edges, self.starts, self.boxes) if blockers else self.no_blockers
        )
        return np.asarray(
            _segments_allowed_loop(
                a,
                b,
                centres,
                radii,
                self.hull if hull else self.no_hull,
                edges,
                starts,
                boxes,
                self.base,
                REL_TOL,
            )
        )


def point_segment_distance(
    centre: FloatArray, a: FloatArray, b: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The kernel of :func:`planner.airspace.zones._point_segment_distance`."""
    dist, t = _point_segment_distance_loop(_plain(centre), _plain(a), _plain(b))
    return np.asarray(dist), np.asarray(t)
