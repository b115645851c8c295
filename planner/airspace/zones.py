r"""Airspace: an operating boundary and no-fly zones (the only module that touches shapely).

The request's ``airspace`` object (README, section *Airspace*)::

    {"boundary_m": [[x, y], ...],                 # optional: stay inside (simple polygon)
     "no_fly": [{"name": "school", "polygon_m": [[x, y], ...]},   # stay out (simple polygon)
                {"name": "mast", "center_m": [x, y], "radius_m": r}],  # stay out (disk)
     "margin_m": 2}                                # keep this far from zones and boundary

is parsed by :func:`parse_airspace` into :class:`Airspace` (plain, hashable
data that echoes back as the same JSON with :meth:`Airspace.to_dict`).  Every
geometric question the planner asks goes through :func:`geometry`, which
builds an :class:`AirspaceGeometry` once per airspace (cached) and answers
with numpy arrays: plain coordinates in, plain coordinates out.

Three versions of the forbidden set, from tight to loose:

*exact*
    the zones grown by ``margin_m`` (disks exactly) and the outside of the
    boundary shrunk by it; :func:`path_clearance_m` measures against the
    true zones and boundary, so what is reported is the real clearance.
*planning*
    what every planner test uses (points, segments, separating lines):
    disks of radius :math:`r + m - \tau` exactly, polygons grown by
    :math:`m - \tau` with mitred corners (edges offset exactly, corners
    covered: a superset of the true offset), the boundary shrunk by
    :math:`m - \tau` with mitred corners; :math:`\tau` =
    :data:`TOUCH_TOL_M` lets a path touch a zone (and a start on a zone's
    edge leave it) while its clearance stays :math:`\ge m - \tau`.
*graph*
    the vertices of the visibility graph lie on rings around the planning
    set: at :data:`GRAPH_GAP_M` (circles as circumscribed polygons, polygons
    and the boundary offset with mitred corners) and, with a step, at
    :data:`RING_STEPS` times :math:`S_{\max}`; two vertices are joined where
    the segment between them is allowed.  The vertices lie strictly in the
    planning free space, so a path along the graph keeps a positive distance
    to the planning pieces except where an edge grazes one (the separating
    lines of the trajectory step need a positive distance; a grazing segment's
    points are frozen instead), and moves of length :math:`S_{\max}` can round
    a zone on the outer rings.

Reachability (eq. ``qmobile`` with zones): the UAV can fly from ``q`` to the
end in ``m`` slots if the slots needed along a visibility-graph path, with
a breaking point at every bend, :math:`\sum_k \lceil \ell_k / S_{\max}
\rceil`, is at most ``m`` (a chord that skips a bend could cut the zone's
corner, so bends are flown through).  :meth:`AirspaceGeometry.slots_to_end`
computes the least such count with a shortest path over integer edge
weights (from the end, once per end point and step).  The rule is
sufficient: the path it counts can always be flown, so a decision that
keeps it never strands the UAV.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry import LineString, Point, Polygon, box
from shapely.validation import explain_validity

from planner import _jit
from planner.airspace import _kernels as _airspace_kernels
from planner.errors import InvalidProblem
from planner.model import BoolArray, FloatArray, IntArray
from planner.strict import check_keys

#: The keys of ``airspace`` and of each of its ``no_fly`` zones (planner.strict).
AIRSPACE_KEYS = frozenset({"boundary_m", "no_fly", "margin_m"})
ZONE_KEYS = frozenset({"name", "polygon_m", "center_m", "radius_m"})

#: How far inside its margin a path may come (m): a path may touch a zone.
TOUCH_TOL_M = 1e-7
#: Extra growth of the visibility graph's obstacles over the planning ones (m).
GRAPH_GAP_M = 1e-3
#: Extra growth of the pieces behind the separating lines of the trajectory step over
#: the true zones grown by the margin (m).  The interior-point solver meets a half-plane
#: only to its tolerance, and a path that hugs a zone converges onto the zone's edge, so
#: without this gap an accepted step could cut a corner by a fraction of a micrometre
#: (found by the property test: 3.5e-7 m of an L-shaped zone's corner, asm, seed 19).
SEPARATION_GAP_M = 1e-5
#: Extra rings of graph vertices around the zones, in units of S_max (see :func:`geometry`).
RING_STEPS = (0.15, 0.35)
#: Vertices of the circumscribed polygon of a circle in the visibility graph.
CIRCLE_VERTICES = 16
#: Mitre limit of the polygon offsets (ratio to the distance; corners beyond are bevelled
#: at that distance, which still covers the round offset).
MITRE_LIMIT = 5.0
#: Slack of the slot count along a path (a piece of exactly k * S_max needs k slots).
SLOT_RTOL = 1e-9

Coords = tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class NoFlyZone:
    """One no-fly zone: a simple polygon (``polygon_m``) or a disk (``center_m``, ``radius_m``)."""

    name: str
    polygon_m: Coords | None = None
    center_m: tuple[float, float] | None = None
    radius_m: float | None = None

    def to_dict(self) -> dict[str, Any]:
        if self.polygon_m is not None:
            return {"name": self.name, "polygon_m": [list(p) for p in self.polygon_m]}
        assert self.center_m is not None and self.radius_m is not None
        return {"name": self.name, "center_m": list(self.center_m), "radius_m": self.radius_m}


@dataclass(frozen=True)
class Airspace:
    """The allowed airspace of a request (plain data; hashable, so geometry can be cached)."""

    boundary_m: Coords | None
    no_fly: tuple[NoFlyZone, ...]
    margin_m: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """The normalised request object (a valid ``airspace`` request itself)."""
        return {
            "boundary_m": None if self.boundary_m is None else [list(p) for p in self.boundary_m],
            "no_fly": [zone.to_dict() for zone in self.no_fly],
            "margin_m": self.margin_m,
        }


# --------------------------------------------------------------------------- parsing


def _number(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidProblem(path, f"must be a number, got {type(value).__name__}")
    if not math.isfinite(float(value)):
        raise InvalidProblem(path, "must be finite")
    return float(value)


def _point(value: Any, path: str) -> tuple[float, float]:
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != 2:
        raise InvalidProblem(path, "must be a point [east_m, north_m]")
    return (_number(value[0], f"{path}[0]"), _number(value[1], f"{path}[1]"))


def _polygon(value: Any, path: str) -> Coords:
    if not isinstance(value, Sequence) or isinstance(value, str):
        raise InvalidProblem(path, "must be a list of points [[east_m, north_m], ...]")
    points = [_point(p, f"{path}[{i}]") for i, p in enumerate(value)]
    if len(points) > 1 and points[0] == points[-1]:
        points = points[:-1]  # a closed ring: the repeated first vertex is dropped
    if len(set(points)) < 3:
        raise InvalidProblem(path, "must have at least 3 distinct vertices")
    shape = Polygon(points)
    if not shape.is_valid:
        raise InvalidProblem(path, f"must be a simple polygon: {explain_validity(shape)}")
    if shape.area <= 0.0:
        raise InvalidProblem(path, "is degenerate (zero area)")
    return tuple(points)


def parse_airspace(value: Any, path: str = "airspace") -> Airspace | None:
    """Validate the ``airspace`` object (see module docstring); None for ``null``.

    Raises
    ------
    InvalidProblem
        naming the field, e.g. ``airspace.no_fly[1].radius_m``.
    """
    if value is None:
        return None
    if not isinstance(value, Mapping):
        raise InvalidProblem(path, "must be an object")
    check_keys(value, AIRSPACE_KEYS, path)
    boundary_raw = value.get("boundary_m")
    boundary = None if boundary_raw is None else _polygon(boundary_raw, f"{path}.boundary_m")
    margin = _number(value.get("margin_m", 0.0), f"{path}.margin_m")
    if margin < 0.0:
        raise InvalidProblem(f"{path}.margin_m", f"must not be negative, got {margin:g}")
    zones_raw = value.get("no_fly", [])
    if zones_raw is None:
        zones_raw = []
    if not isinstance(zones_raw, Sequence) or isinstance(zones_raw, str):
        raise InvalidProblem(f"{path}.no_fly", "must be a list of zones")
    zones: list[NoFlyZone] = []
    names: set[str] = set()
    for i, raw in enumerate(zones_raw):
        zpath = f"{path}.no_fly[{i}]"
        if not isinstance(raw, Mapping):
            raise InvalidProblem(zpath, "must be an object")
        check_keys(raw, ZONE_KEYS, zpath)
        name = raw.get("name", f"zone {i + 1}")
        if not isinstance(name, str) or not name.strip():
            raise InvalidProblem(f"{zpath}.name", "must be a non-empty string")
        if name in names:
            raise InvalidProblem(f"{zpath}.name", f"duplicate zone name {name!r}")
        names.add(name)
        is_polygon = "polygon_m" in raw
        is_circle = "center_m" in raw or "radius_m" in raw
        if is_polygon == is_circle:
            raise InvalidProblem(zpath, "needs either polygon_m, or center_m and radius_m")
        if is_polygon:
            polygon = _polygon(raw["polygon_m"], f"{zpath}.polygon_m")
            zones.append(NoFlyZone(name, polygon_m=polygon))
            continue
        for key in ("center_m", "radius_m"):
            if key not in raw:
                raise InvalidProblem(f"{zpath}.{key}", "is required for a circular zone")
        centre = _point(raw["center_m"], f"{zpath}.center_m")
        radius = _number(raw["radius_m"], f"{zpath}.radius_m")
        if radius <= 0.0:
            raise InvalidProblem(f"{zpath}.radius_m", f"must be positive, got {radius:g}")
        zones.append(NoFlyZone(name, center_m=centre, radius_m=radius))
    return Airspace(boundary_m=boundary, no_fly=tuple(zones), margin_m=margin)


def check_endpoint(airspace: Airspace, point_m: FloatArray, path: str) -> None:
    """Raise :class:`InvalidProblem` at ``path`` when the point is outside the allowed airspace."""
    x, y = float(point_m[0]), float(point_m[1])
    here = Point(x, y)
    margin = airspace.margin_m
    if airspace.boundary_m is not None:
        ring = Polygon(airspace.boundary_m)
        if not ring.covers(here):
            raise InvalidProblem(path, "is outside airspace.boundary_m")
        if ring.exterior.distance(here) < margin - TOUCH_TOL_M:
            raise InvalidProblem(
                path, f"is closer than airspace.margin_m = {margin:g} m to airspace.boundary_m"
            )
    for i, zone in enumerate(airspace.no_fly):
        where = f"no-fly zone {zone.name!r} (airspace.no_fly[{i}])"
        if _signed_distance(zone, here) < margin - TOUCH_TOL_M:
            within = f" or within airspace.margin_m = {margin:g} m of it" if margin else ""
            raise InvalidProblem(path, f"is inside {where}{within}")


def _signed_distance(zone: NoFlyZone, here: Point) -> float:
    """Distance (m) from a point to a zone, negative inside (circles exactly)."""
    if zone.polygon_m is not None:
        shape = Polygon(zone.polygon_m)
        inside = shape.contains(here)
        return float(-shape.exterior.distance(here) if inside else shape.distance(here))
    assert zone.center_m is not None and zone.radius_m is not None
    return float(Point(zone.center_m).distance(here) - zone.radius_m)


def path_clearance_m(airspace: Airspace, breaking_points_m: FloatArray) -> float | None:
    """Smallest distance (m) of the flown path q[0..N] to a no-fly zone or the boundary.

    Circles are measured exactly (distance to the centre minus the radius);
    the path is the polyline of its breaking points.  A path that enters a
    zone has clearance 0.  None when the airspace has neither zones nor a boundary.
    """
    if airspace.boundary_m is None and not airspace.no_fly:
        return None
    q = np.asarray(breaking_points_m, dtype=np.float64)
    path = LineString(q) if len(q) > 1 and np.any(q[1:] != q[:1]) else Point(q[0])
    best = math.inf
    if airspace.boundary_m is not None:
        ring = Polygon(airspace.boundary_m)
        best = 0.0 if not ring.covers(path) else ring.exterior.distance(path)
    for zone in airspace.no_fly:
        if zone.polygon_m is not None:
            best = min(best, Polygon(zone.polygon_m).distance(path))
        else:
            assert zone.center_m is not None and zone.radius_m is not None
            best = min(best, max(0.0, Point(zone.center_m).distance(path) - zone.radius_m))
    return float(best)


# --------------------------------------------------------------------------- geometry


def _mitre(shape: shapely.Geometry, distance: float) -> shapely.Geometry:
    if distance == 0.0:
        return shape
    return shape.buffer(distance, join_style="mitre", mitre_limit=MITRE_LIMIT)


def _point_segment_distance(
    centre: FloatArray, a: FloatArray, b: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Distance ``(S, D)`` from segments ``a->b (S, 2)`` to points ``centre (D, 2)``, and the
    parameter ``t (S, D)`` of the closest point ``a + t (b - a)``."""
    if _jit.enabled():
        return _airspace_kernels.point_segment_distance(centre, a, b)
    d = b - a
    dd = np.einsum("sk,sk->s", d, d)
    rel = centre[None, :, :] - a[:, None, :]
    t = np.einsum("sdk,sk->sd", rel, d) / np.where(dd > 0.0, dd, 1.0)[:, None]
    t = np.clip(np.where(dd[:, None] > 0.0, t, 0.0), 0.0, 1.0)
    near = a[:, None, :] + t[..., None] * d[:, None, :]
    return np.linalg.norm(centre[None] - near, axis=-1), t


@dataclass(frozen=True)
class EndReach:
    """What :meth:`AirspaceGeometry.slots_to_end` precomputes for one end point and ``S_max``."""

    end_m: FloatArray
    step_m: float
    nodes_m: FloatArray  # (V, 2) graph vertices
    node_slots: FloatArray  # (V,) least slots from each vertex to the end (inf: cut off)
    node_length_m: FloatArray  # (V,) shortest allowed path length to the end


class AirspaceGeometry:
    """Shapely objects of one airspace, prepared once (see module docstring)."""

    def __init__(self, airspace: Airspace, ring_offsets_m: tuple[float, ...] = ()) -> None:
        self.airspace = airspace
        self._extra_rings = ring_offsets_m
        margin = airspace.margin_m
        grow = margin - TOUCH_TOL_M
        disks = [z for z in airspace.no_fly if z.center_m is not None]
        self.disk_centres_m = np.array([z.center_m for z in disks], dtype=np.float64).reshape(-1, 2)
        radii = np.array([z.radius_m for z in disks], dtype=np.float64)
        self.disk_radii_m = radii + grow
        polygons = [Polygon(z.polygon_m) for z in airspace.no_fly if z.polygon_m is not None]
        self.zone_shapes = [_mitre(p, grow) for p in polygons]
        outer = None if airspace.boundary_m is None else Polygon(airspace.boundary_m)
        self.inside = None if outer is None else _mitre(outer, -grow)
        if self.inside is not None and self.inside.is_empty:
            raise InvalidProblem(
                "airspace.margin_m", "leaves no allowed airspace inside airspace.boundary_m"
            )
        # Polygons: a convex hull to stay in (the boundary's inset, if convex, is its own
        # hull) and blockers to stay off (the zones, the pockets of the hull outside the
        # inset).  A segment is allowed when both ends are in the hull (convex) and it
        # meets no blocker; the blockers' boxes pick which segments shapely must test.
        self.hull = None if self.inside is None else self.inside.convex_hull
        blockers = list(self.zone_shapes)
        if self.inside is not None and self.hull is not None:
            pockets = self.hull.difference(self.inside)
            blockers += [p for p in shapely.get_parts(pockets) if p.area > 0.0]
        self.blockers = blockers
        self.blocker_boxes = np.array([b.bounds for b in blockers]).reshape(-1, 4)
        for shape in [self.hull, *blockers]:
            if shape is not None:
                shapely.prepare(shape)
        self._blocker_union = shapely.union_all(blockers) if blockers else None
        if self._blocker_union is not None:
            shapely.prepare(self._blocker_union)
        edges = [b.boundary for b in blockers]
        if self.hull is not None:
            edges.append(self.hull.exterior)
        self.region_edges = shapely.union_all(edges) if edges else None
        if self.region_edges is not None:
            shapely.prepare(self.region_edges)
        self._packed = _airspace_kernels.Packed(
            self.disk_centres_m,
            self.disk_radii_m,
            None if self.hull is None else np.asarray(self.hull.exterior.coords),
            # every ring of every part: a zone shrunk by TOUCH_TOL_M (margin 0) may split
            [
                [np.asarray(r.coords) for r in shapely.get_rings(shapely.get_parts(b))]
                for b in blockers
            ],
            self.blocker_boxes,
        )
        self._graph = self._visibility_graph()

    @functools.cached_property
    def _piece_coords(self) -> dict[bool, FloatArray]:
        """``(T, 3, 2)`` triangles behind the separating lines, ``safe`` or not (see
        :meth:`_convex_pieces`); built on first use (only a step asks for them)."""
        return {safe: self._convex_pieces(safe) for safe in (True, False)}

    @functools.cached_property
    def _piece_shapes(self) -> dict[bool, Any]:
        """The triangles as shapely polygons (None without any), for the numpy twin."""
        return {
            safe: shapely.polygons(tris) if len(tris) else None
            for safe, tris in self._piece_coords.items()
        }

    @functools.cached_property
    def _piece_rows(self) -> dict[bool, FloatArray]:
        """The triangles as rows ``x0, y0, x1, y1, x2, y2`` for the kernels."""
        return {
            safe: np.ascontiguousarray(tris.reshape(-1, 6), dtype=np.float64)
            for safe, tris in self._piece_coords.items()
        }

    def with_rings(self, ring_offsets_m: tuple[float, ...]) -> AirspaceGeometry:
        """This geometry with the extra rings ``ring_offsets_m`` in its visibility graph.

        The same as ``AirspaceGeometry(self.airspace, ring_offsets_m)``; the shapely
        objects and the kernels' arrays (read-only after construction) are shared.
        """
        other = copy.copy(self)
        other._extra_rings = ring_offsets_m
        other._graph = other._visibility_graph()
        return other

    @property
    def graph_vertices_m(self) -> FloatArray:
        """``(V, 2)`` vertices of the visibility graph (all in the free space)."""
        return self._graph[0]

    # ---- points and segments (planning set)

    def points_allowed(self, points_m: FloatArray) -> BoolArray:
        """``(P,)``: the points lie in the planning free space (touching allowed)."""
        p = np.asarray(points_m, dtype=np.float64).reshape(-1, 2)
        if _jit.enabled():  # a point is a segment of length zero (conservative, see the kernels)
            return self._packed.segments_allowed(p, p)
        ok = np.ones(len(p), dtype=bool)
        if len(self.disk_radii_m):
            d = np.linalg.norm(p[:, None, :] - self.disk_centres_m[None], axis=-1)
            ok &= np.all(d >= self.disk_radii_m, axis=1)
        if self.hull is not None:
            ok &= shapely.intersects_xy(self.hull, p[:, 0], p[:, 1])
        for shape, bbox in zip(self.blockers, self.blocker_boxes, strict=True):
            near = np.flatnonzero(
                ok & np.all(p >= bbox[:2], axis=1) & np.all(p <= bbox[2:], axis=1)
            )
            if len(near):
                ok[near] = ~shapely.intersects_xy(shape, p[near, 0], p[near, 1])
        return ok

    def cells_forbidden(self, centre_m: FloatArray, half_m: FloatArray) -> BoolArray:
        """``(C,)``: the whole box ``centre +- half`` is forbidden (inside one disk or one
        polygon blocker, or outside the hull), by the depth of its centre."""
        c = np.asarray(centre_m, dtype=np.float64).reshape(-1, 2)
        reach = np.hypot(half_m[:, 0], half_m[:, 1])
        out = np.zeros(len(c), dtype=bool)
        if len(self.disk_radii_m):
            d = np.linalg.norm(c[:, None, :] - self.disk_centres_m[None], axis=-1)
            out |= np.any(self.disk_radii_m - d >= reach[:, None], axis=1)
        pts = shapely.points(c)
        if self.hull is not None:
            outside = ~shapely.intersects_xy(self.hull, c[:, 0], c[:, 1])
            out |= outside & (shapely.distance(self.hull, pts) >= reach)
        for shape in self.blockers:
            inside = shapely.contains_xy(shape, c[:, 0], c[:, 1])
            if inside.any():
                depth = shapely.distance(shape.boundary, pts[inside])
                out[np.flatnonzero(inside)[depth >= reach[inside]]] = True
        return out

    def clearance_m(self, points_m: FloatArray) -> FloatArray:
        """``(P,)`` distance to the planning forbidden set (0 for points in it).

        A segment from ``a`` to ``b`` is allowed whenever ``c(a) + c(b) >= |b - a|``:
        the two disks then cover it.
        """
        p = np.asarray(points_m, dtype=np.float64).reshape(-1, 2)
        out = np.full(len(p), np.inf)
        if len(self.disk_radii_m):
            d = np.linalg.norm(p[:, None, :] - self.disk_centres_m[None], axis=-1)
            out = np.minimum(out, np.min(d - self.disk_radii_m, axis=1))
        if self.region_edges is not None:
            out = np.minimum(out, shapely.distance(self.region_edges, shapely.points(p)))
        return np.where(self.points_allowed(p), np.maximum(out, 0.0), 0.0)

    def segments_allowed(self, a_m: FloatArray, b_m: FloatArray) -> BoolArray:
        """``(S,)``: every segment ``a[s] -> b[s]`` lies in the planning free space."""
        a = np.asarray(a_m, dtype=np.float64).reshape(-1, 2)
        b = np.asarray(b_m, dtype=np.float64).reshape(-1, 2)
        ok = np.ones(len(a), dtype=bool)
        if len(a) == 0:
            return ok
        if _jit.enabled():
            return self._packed.segments_allowed(a, b)
        if len(self.disk_radii_m):
            ok &= self.segments_clear_of_disks(a, b)
        if self.hull is not None:
            ends = np.vstack([a, b])
            inside = shapely.intersects_xy(self.hull, ends[:, 0], ends[:, 1])
            ok &= inside[: len(a)] & inside[len(a) :]
        if self.blockers:
            idx = np.flatnonzero(ok)
            ok[idx] = self.segments_clear_of_blockers(a[idx], b[idx])
        return ok

    def segments_clear_of_disks(self, a: FloatArray, b: FloatArray) -> BoolArray:
        """``(S,)``: the segments keep out of every (planning) disk; exact."""
        if not len(self.disk_radii_m) or not len(a):
            return np.ones(len(a), dtype=bool)
        if _jit.enabled():  # conservative by a hair (see planner.airspace._kernels)
            return self._packed.segments_allowed(a, b, hull=False, blockers=False)
        dist, _ = _point_segment_distance(self.disk_centres_m, a, b)
        return np.asarray(np.all(dist >= self.disk_radii_m, axis=1))

    def segments_clear_of_blockers(self, a: FloatArray, b: FloatArray) -> BoolArray:
        """``(S,)``: the segments meet no polygon blocker (zones, pockets of the boundary).

        Only the segments whose box meets a blocker's box are handed to shapely.
        """
        ok = np.ones(len(a), dtype=bool)
        if not self.blockers or not len(a):
            return ok
        if _jit.enabled():  # conservative by a hair (see planner.airspace._kernels)
            return self._packed.segments_allowed(a, b, disks=False, hull=False)
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        boxes = self.blocker_boxes
        meets = np.all(lo[:, None, :] <= boxes[None, :, 2:], axis=2) & np.all(
            hi[:, None, :] >= boxes[None, :, :2], axis=2
        )
        todo = np.flatnonzero(meets.any(axis=1))
        if not len(todo):
            return ok
        lines = np.empty(len(a), dtype=object)
        moved = np.any(a[todo] != b[todo], axis=1)
        lines[todo[moved]] = shapely.linestrings(np.stack([a[todo[moved]], b[todo[moved]]], axis=1))
        lines[todo[~moved]] = shapely.points(a[todo[~moved]])
        for k, shape in enumerate(self.blockers):
            rows = np.flatnonzero(meets[:, k] & ok)
            if len(rows):
                ok[rows] = ~shapely.intersects(shape, lines[rows])
        return ok

    def disk_clearance_m(self, points_m: FloatArray) -> FloatArray:
        """``(P,)`` distance to the nearest planning disk (``inf`` without disks)."""
        p = np.asarray(points_m, dtype=np.float64).reshape(-1, 2)
        if not len(self.disk_radii_m):
            return np.full(len(p), np.inf)
        d = np.linalg.norm(p[:, None, :] - self.disk_centres_m[None], axis=-1)
        return np.asarray(np.maximum(np.min(d - self.disk_radii_m, axis=1), 0.0))

    def blocker_clearance_m(self, points_m: FloatArray) -> FloatArray:
        """``(P,)`` distance to the nearest polygon blocker (``inf`` without any; with the
        kernels less a hair: never more than the exact distance)."""
        p = np.asarray(points_m, dtype=np.float64).reshape(-1, 2)
        if not self.blockers:
            return np.full(len(p), np.inf)
        if _jit.enabled():  # at most the exact distance, by a hair (see the kernels)
            return self._packed.blocker_clearance(p)
        return np.asarray(shapely.distance(self._blocker_union, shapely.points(p)))

    def segment_clearance_m(self, a_m: FloatArray, b_m: FloatArray) -> FloatArray:
        """``(S,)`` distance of each segment ``a -> b`` to the planning forbidden set (0 if it
        enters it)."""
        a = np.asarray(a_m, dtype=np.float64).reshape(-1, 2)
        b = np.asarray(b_m, dtype=np.float64).reshape(-1, 2)
        out = np.full(len(a), np.inf)
        if len(self.disk_radii_m):
            dist, _ = _point_segment_distance(self.disk_centres_m, a, b)
            out = np.minimum(out, np.min(dist - self.disk_radii_m, axis=1))
        if self.region_edges is not None and len(a):
            lines = shapely.linestrings(np.stack([a, b], axis=1))
            out = np.minimum(out, shapely.distance(self.region_edges, lines))
        return np.where(self.segments_allowed(a, b), np.maximum(out, 0.0), 0.0)

    def path_allowed(self, breaking_points_m: FloatArray) -> bool:
        """Every breaking point and every segment of q[0..N] is allowed (planning set)."""
        q = np.asarray(breaking_points_m, dtype=np.float64)
        if len(q) < 2:
            return bool(self.points_allowed(q).all())
        return bool(self.segments_allowed(q[:-1], q[1:]).all())

    # ---- separating lines (for the trajectory step)

    def _convex_pieces(self, safe: bool) -> FloatArray:
        """Triangles of the zones and of the outside of the boundary, grown by the margin
        plus :data:`SEPARATION_GAP_M` (``safe``: so the separating lines keep a true
        clearance) or by the planning growth (margin less :data:`TOUCH_TOL_M`)."""
        grow = self.airspace.margin_m + (SEPARATION_GAP_M if safe else -TOUCH_TOL_M)
        shapes = [_mitre(Polygon(z.polygon_m), grow) for z in self.airspace.no_fly if z.polygon_m]
        if self.airspace.boundary_m is not None:
            inside = _mitre(Polygon(self.airspace.boundary_m), -grow)
            x0, y0, x1, y1 = inside.bounds
            pad = 10.0 * max(x1 - x0, y1 - y0, 1.0)
            shapes.append(box(x0 - pad, y0 - pad, x1 + pad, y1 + pad).difference(inside))
        pieces: list[FloatArray] = []
        for shape in shapes:
            tris = shapely.get_parts(shapely.constrained_delaunay_triangles(shape))
            if not len(tris):
                continue
            coords = shapely.get_coordinates(tris).reshape(-1, 4, 2)[:, :3]
            pieces.append(coords[np.abs(shapely.area(shapely.polygons(coords))) > 0.0])
        return np.concatenate(pieces) if pieces else np.zeros((0, 3, 2))

    def separating_halfplanes(
        self, breaking_points_m: FloatArray, reach_m: float, gap_m: float = GRAPH_GAP_M
    ) -> tuple[IntArray, FloatArray, FloatArray, IntArray]:
        r"""Linear constraints that keep every segment of a feasible path off every nearby piece.

        For each segment :math:`q[n-1] \to q[n]` and each convex piece (a disk, or
        a triangle of a zone or of the outside of the boundary) within ``reach_m``
        of it, the line through the closest points of the two separates them; the
        constraints :math:`a^\top q[k] \ge b + \min(g, d/2)` for ``k = n-1, n``
        keep the whole segment on the free side (a half-plane is convex).  The
        current path satisfies them.  A segment that touches a piece (d = 0, e.g.
        a start on a zone's edge) has no such line: its movable ends are returned
        in ``frozen`` and must not move.

        Returns ``(segment, normal, offset, frozen)``: ``normal[k] . q[s] >= offset[k]``
        for both ends ``s = segment[k], segment[k] + 1`` of the segment, and the
        breaking-point indices ``frozen`` (0..N).
        """
        q = np.asarray(breaking_points_m, dtype=np.float64)
        seg, normal, offset, touching = self._halfplanes(q, reach_m, gap_m, safe=True)
        if len(touching) == 0:
            return seg, normal, offset, touching
        # A segment that touches the grown pieces (a start on a zone's edge) is separated
        # from the planning pieces instead, as before the extra gap; only if it touches
        # those too are its ends frozen.
        old_seg, old_normal, old_offset, old_touching = self._halfplanes(
            q, reach_m, gap_m, safe=False
        )
        keep = ~np.isin(seg, touching)
        take = np.isin(old_seg, touching)
        frozen = np.unique(np.concatenate([old_touching, old_touching + 1])).astype(np.intp)
        return (
            np.concatenate([seg[keep], old_seg[take]]).astype(np.intp),
            np.concatenate([normal[keep], old_normal[take]]),
            np.concatenate([offset[keep], old_offset[take]]),
            frozen,
        )

    def _halfplanes(
        self, q: FloatArray, reach_m: float, gap_m: float, safe: bool
    ) -> tuple[IntArray, FloatArray, FloatArray, IntArray]:
        """:meth:`separating_halfplanes` against one set of pieces; the last array holds
        the segments that touch a piece (no separating line)."""
        a, b = q[:-1], q[1:]
        if _jit.enabled():
            radii = self.disk_radii_m + ((TOUCH_TOL_M + SEPARATION_GAP_M) if safe else 0.0)
            seg, normal, offset, touch = _airspace_kernels.halfplanes(
                a, b, self._packed.centres, radii, self._piece_rows[safe], reach_m, gap_m
            )
            return seg.astype(np.intp), normal, offset, np.unique(touch).astype(np.intp)
        idx: list[IntArray] = []
        normals: list[FloatArray] = []
        offsets: list[FloatArray] = []
        frozen: list[int] = []
        if len(self.disk_radii_m):
            dist, t = _point_segment_distance(self.disk_centres_m, a, b)
            radii = self.disk_radii_m + ((TOUCH_TOL_M + SEPARATION_GAP_M) if safe else 0.0)
            gap = dist - radii
            seg, disk = np.nonzero(gap <= reach_m)
            near = a[seg] + t[seg, disk, None] * (b[seg] - a[seg])
            normal = near - self.disk_centres_m[disk]
            length = np.linalg.norm(normal, axis=1)
            touching = gap[seg, disk] <= 1e-12
            frozen += [int(s) for s in seg[touching]]
            keep = ~touching
            seg, disk, normal = seg[keep], disk[keep], normal[keep] / length[keep, None]
            off = (
                np.einsum("sk,sk->s", normal, self.disk_centres_m[disk])
                + radii[disk]
                + np.minimum(gap_m, 0.5 * gap[seg, disk])
            )
            idx.append(seg)
            normals.append(normal)
            offsets.append(off)
        seg, ends = self._triangle_pairs(a, b, reach_m, safe)
        if len(seg):
            normal = ends[:, 0] - ends[:, 1]
            length = np.linalg.norm(normal, axis=1)
            touching = length <= 1e-12
            frozen += [int(s) for s in seg[touching]]
            keep = ~touching
            seg, normal, length = seg[keep], normal[keep], length[keep]
            normal = normal / length[:, None]
            off = np.einsum("sk,sk->s", normal, ends[keep, 1]) + np.minimum(gap_m, 0.5 * length)
            idx.append(seg)
            normals.append(normal)
            offsets.append(off)
        if not idx:
            return (
                np.zeros(0, dtype=np.intp),
                np.zeros((0, 2)),
                np.zeros(0),
                np.array(sorted(set(frozen)), dtype=np.intp),
            )
        return (
            np.concatenate(idx).astype(np.intp),
            np.concatenate(normals),
            np.concatenate(offsets),
            np.array(sorted(set(frozen)), dtype=np.intp),
        )

    def _triangle_pairs(
        self, a: FloatArray, b: FloatArray, reach_m: float, safe: bool
    ) -> tuple[IntArray, FloatArray]:
        """The (segment, triangle) pairs within ``reach_m`` (segment-major): the segments
        and the closest points ``(K, 2, 2)``, on the segment then on the triangle (shapely;
        the kernel's twin)."""
        tris = self._piece_shapes[safe]
        if tris is None:
            return np.zeros(0, dtype=np.intp), np.zeros((0, 2, 2))
        lines = shapely.linestrings(np.stack([a, b], axis=1))
        moved = np.any(a != b, axis=1)
        if not moved.all():
            lines[~moved] = shapely.points(a[~moved])
        dist = shapely.distance(lines[:, None], tris[None, :])
        seg, tri = np.nonzero(dist <= reach_m)
        if not len(seg):
            return seg, np.zeros((0, 2, 2))
        short = shapely.shortest_line(lines[seg], tris[tri])
        return seg, shapely.get_coordinates(short).reshape(-1, 2, 2)

    # ---- shortest allowed paths (visibility graph)

    def _visibility_graph(self) -> tuple[FloatArray, FloatArray]:
        """Vertices around every zone (and inside the boundary) on rings at
        ``GRAPH_GAP_M`` and the extra offsets, joined where the segment between
        them is allowed."""
        margin = self.airspace.margin_m
        vertices: list[FloatArray] = []
        k = CIRCLE_VERTICES
        angles = 2.0 * math.pi * (np.arange(k) + 0.5) / k
        unit = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        outer = None if self.airspace.boundary_m is None else Polygon(self.airspace.boundary_m)
        polygons = [Polygon(z.polygon_m) for z in self.airspace.no_fly if z.polygon_m]
        for offset in (GRAPH_GAP_M, *self._extra_rings):
            for centre, radius in zip(self.disk_centres_m, self.disk_radii_m, strict=True):
                r_out = (radius + TOUCH_TOL_M + offset) / math.cos(math.pi / k)
                vertices.append(centre + unit * r_out)
            shapes = [_mitre(p, margin + offset) for p in polygons]
            if outer is not None:
                shapes.append(_mitre(outer, -(margin + offset)))
            for shape in shapes:
                for part in shapely.get_parts(shape):
                    if part.is_empty:
                        continue
                    for ring in [part.exterior, *part.interiors]:
                        vertices.append(np.asarray(ring.coords)[:-1])
        nodes = np.vstack(vertices) if vertices else np.zeros((0, 2))
        if len(nodes):
            nodes = nodes[self.points_allowed(nodes)]
        i, j = np.triu_indices(len(nodes), k=1)
        visible = self.segments_allowed(nodes[i], nodes[j])
        i, j = i[visible], j[visible]
        lengths = np.linalg.norm(nodes[i] - nodes[j], axis=1)
        self._edges = (i, j, lengths)
        return nodes, lengths

    def _search(
        self, source_m: FloatArray, targets_m: FloatArray, weight: str, step_m: float
    ) -> tuple[FloatArray, FloatArray]:
        """Dijkstra from ``source`` over the graph plus ``source``: (values at nodes, predecessors).

        ``weight`` is ``"length"`` (metres) or ``"slots"`` (ceil(length / step) per edge).
        """
        nodes = self._graph[0]
        v = len(nodes)
        i, j, lengths = self._edges
        src = np.asarray(source_m, dtype=np.float64)
        seen = self.segments_allowed(np.broadcast_to(src, (v, 2)), nodes)
        si = np.flatnonzero(seen)
        rows = np.concatenate([i, j, np.full(len(si), v), si])
        cols = np.concatenate([j, i, si, np.full(len(si), v)])
        lens = np.concatenate([lengths, lengths, *[np.linalg.norm(nodes[si] - src, axis=1)] * 2])
        # Slots, ties broken by length (a hair per metre) so the path is also short.
        w = lens if weight == "length" else _slots(lens, step_m) + 1e-6 * lens / step_m
        # csgraph treats explicit zeros as missing edges: zero-length edges get a hair.
        graph = csr_matrix((np.maximum(w, 1e-300), (rows, cols)), shape=(v + 1, v + 1))
        # Every edge is given both ways with the same weight, so the directed search is the
        # undirected one (whose second scan of each vertex, over the transpose, never
        # improves a value) at a third of the time.
        dist, pred = dijkstra(graph, directed=True, indices=v, return_predecessors=True)
        return np.asarray(dist), np.asarray(pred)

    def end_reach(self, end_m: FloatArray, step_m: float) -> EndReach:
        """Precompute the least slots and the shortest length from every vertex to ``end``."""
        return _end_reach(self, (float(end_m[0]), float(end_m[1])), float(step_m))

    def slots_to_end(
        self,
        points_m: FloatArray,
        reach: EndReach,
        limit: float = math.inf,
        max_rounds: int | None = None,
    ) -> FloatArray:
        r"""Least slots ``(P,)`` to fly from each point to the end (see module docstring).

        :math:`\min(\lceil |q - e| / S \rceil \text{ if } q \to e \text{ is allowed},
        \min_v \lceil |q - v| / S \rceil + K(v))` over the graph vertices ``v``
        visible from ``q``; ``inf`` when the end cannot be reached at all.  Counts
        above ``limit`` may be reported as ``inf`` (their vertices are not tested).
        With ``max_rounds`` only the cheapest ``max_rounds`` vertices of each point
        are tested, one batch per rank, and a point none of them sees gets ``inf``:
        the count is then an upper bound (sound for "can the end be reached").
        """
        p = np.asarray(points_m, dtype=np.float64).reshape(-1, 2)
        step = reach.step_m
        out = np.full(len(p), np.inf)
        direct = self.segments_allowed(p, np.broadcast_to(reach.end_m, p.shape))
        out[direct] = _slots(np.linalg.norm(p[direct] - reach.end_m, axis=1), step)
        todo = np.flatnonzero(~direct)
        finite = np.isfinite(reach.node_slots)
        if len(todo) == 0 or not finite.any():
            return out
        nodes, kv = reach.nodes_m[finite], reach.node_slots[finite]
        pi = np.repeat(todo, len(nodes))
        vi = np.tile(np.arange(len(nodes)), len(todo))
        cost = _slots(np.linalg.norm(p[pi] - nodes[vi], axis=1), step) + kv[vi]
        worth = cost <= limit
        pi, vi, cost = pi[worth], vi[worth], cost[worth]
        # Cheapest vertex first: when it is visible it gives the point's count, so most
        # points need one visibility test; the others test every vertex at once.
        order = np.lexsort((cost, pi))
        pi, vi, cost = pi[order], vi[order], cost[order]
        head = np.ones(len(pi), dtype=bool)
        head[1:] = pi[1:] != pi[:-1]
        rank = np.arange(len(pi)) - np.maximum.accumulate(np.where(head, np.arange(len(pi)), 0))
        resolved = np.zeros(len(p), dtype=bool)
        rounds = 1 if max_rounds is None else max_rounds
        for r in range(rounds):
            sel = np.flatnonzero((rank == r) & ~resolved[pi])
            if len(sel) == 0:
                break
            ok = self.segments_allowed(p[pi[sel]], nodes[vi[sel]])
            hit = sel[ok]
            out[pi[hit]] = np.minimum(out[pi[hit]], cost[hit])
            resolved[pi[hit]] = True
        rest = np.flatnonzero((rank >= rounds) & ~resolved[pi])
        if len(rest) and max_rounds is None:
            ok = self.segments_allowed(p[pi[rest]], nodes[vi[rest]])
            np.minimum.at(out, pi[rest][ok], cost[rest][ok])
        return out

    def shortest_path(
        self, a_m: FloatArray, b_m: FloatArray, step_m: float | None = None
    ) -> tuple[float, FloatArray | None]:
        """Shortest allowed path from ``a`` to ``b`` over the visibility graph: (length, polyline).

        With ``step_m`` the path with the fewest slots (each piece flown in
        ``ceil(length / step_m)`` slots), and its slot count instead of its length.
        ``(inf, None)`` when the zones cut ``b`` off from ``a``.
        """
        a = np.asarray(a_m, dtype=np.float64)
        b = np.asarray(b_m, dtype=np.float64)
        if self.segments_allowed(a[None], b[None])[0]:
            length = float(np.linalg.norm(b - a))
            return (length if step_m is None else float(_slots(length, step_m))), np.stack([a, b])
        nodes = self._graph[0]
        weight = "length" if step_m is None else "slots"
        dist, pred = self._search(a, nodes, weight, 1.0 if step_m is None else step_m)
        seen = self.segments_allowed(np.broadcast_to(b, (len(nodes), 2)), nodes)
        last = np.linalg.norm(nodes - b, axis=1)
        if step_m is not None:
            last = _slots(last, step_m) + 1e-6 * last / step_m
        total = np.where(seen, dist[:-1] + last, np.inf)
        if not len(total) or not np.isfinite(total.min()):
            return math.inf, None
        k = int(np.argmin(total))
        chain = [b, nodes[k]]
        while pred[k] != len(nodes) and pred[k] >= 0:
            k = int(pred[k])
            chain.append(nodes[k])
        chain.append(a)
        best = float(total.min())
        return (best if step_m is None else float(np.floor(best))), np.stack(chain[::-1])


def _slots(length_m: FloatArray | float, step_m: float) -> FloatArray:
    """Slots to fly ``length_m`` in straight moves of at most ``step_m``."""
    return np.ceil(np.asarray(length_m, dtype=np.float64) / step_m * (1.0 - SLOT_RTOL))


@functools.lru_cache(maxsize=64)
def _end_reach(geom: AirspaceGeometry, end: tuple[float, float], step_m: float) -> EndReach:
    nodes = geom._graph[0]
    end_m = np.array(end)
    slots, _ = geom._search(end_m, nodes, "slots", step_m)
    length, _ = geom._search(end_m, nodes, "length", step_m)
    return EndReach(
        end_m=end_m,
        step_m=step_m,
        nodes_m=nodes,
        node_slots=np.floor(slots[:-1]),  # drop the length tie-break
        node_length_m=length[:-1],
    )


@functools.lru_cache(maxsize=32)
def geometry(airspace: Airspace, step_m: float | None = None) -> AirspaceGeometry:
    r"""The prepared geometry of ``airspace`` (built once per airspace, step and process).

    With ``step_m`` (:math:`S_{\max}`) the visibility graph gets more rings of
    vertices, at :data:`RING_STEPS` times the step outside the zones: moves of
    length :math:`S_{\max}` round a zone on such a ring (their chords must clear
    the zone), so the slot counts of :meth:`AirspaceGeometry.slots_to_end` come
    close to the least number of slots.
    """
    if step_m is None:
        return AirspaceGeometry(airspace)
    return geometry(airspace).with_rings(tuple(f * step_m for f in RING_STEPS))


def resample_path(polyline_m: FloatArray, slots: int, step_m: float) -> FloatArray | None:
    """``q[0..N]`` along a polyline with a breaking point at every bend, or None if it needs
    more than ``slots`` slots.

    Each piece gets at least ``ceil(length / S_max)`` slots; the spare slots go
    to the pieces with the longest moves, and every piece is flown at constant
    speed.
    """
    pieces = np.linalg.norm(np.diff(polyline_m, axis=0), axis=1)
    keep = pieces > 0.0
    if not keep.any():
        return np.repeat(polyline_m[:1], slots + 1, axis=0)
    pts = np.vstack([polyline_m[:1], polyline_m[1:][keep]])
    pieces = pieces[keep]
    count = np.maximum(_slots(pieces, step_m), 1).astype(int)
    if count.sum() > slots:
        return None
    for _ in range(slots - int(count.sum())):
        count[int(np.argmax(pieces / count))] += 1
    q = [pts[:1]]
    for k, c in enumerate(count):
        t = (np.arange(1, c + 1) / c)[:, None]
        q.append(pts[k] + t * (pts[k + 1] - pts[k]))
    out = np.vstack(q)
    out[-1] = polyline_m[-1]
    return out


__all__ = [
    "Airspace",
    "AirspaceGeometry",
    "EndReach",
    "NoFlyZone",
    "check_endpoint",
    "geometry",
    "parse_airspace",
    "path_clearance_m",
    "resample_path",
]
