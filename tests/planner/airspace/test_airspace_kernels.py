"""The airspace kernels (planner.airspace._kernels) against shapely's exact tests.

The kernels may only be more conservative than shapely: every segment or point
shapely calls blocked stays blocked; one the kernel blocks and shapely allows
must lie within the kernel's tolerance of a piece.  Segments are drawn near the
pieces' edges and vertices: along edges (collinear), ending on edges or
vertices, tangent to disks, degenerate (a point).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import shapely
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry import Point

from planner import _jit
from planner.airspace._kernels import REL_TOL, point_segment_distance, triangles_within
from planner.airspace.zones import (
    RING_STEPS,
    TOUCH_TOL_M,
    AirspaceGeometry,
    _point_segment_distance,
    _slots,
    geometry,
    parse_airspace,
)
from tests.planner.conftest import both


def _airspaces() -> Iterator[dict[str, object]]:
    yield {  # the airspace benchmark's kind: a box, a disk and two quadrilaterals
        "boundary_m": [[-60, -50], [60, -50], [60, 50], [-60, 50]],
        "no_fly": [
            {"name": "a", "center_m": [-20, 1.5], "radius_m": 5.0},
            {"name": "b", "polygon_m": [[-5, -5], [5, -4], [4.5, 5], [-3.5, 4.5]]},
            {"name": "c", "polygon_m": [[16, -6], [26, -4], [25, 6], [17, 5]]},
        ],
        "margin_m": 1.0,
    }
    yield {  # a non-convex boundary (pockets) and a U-shaped zone whose growth has a hole
        "boundary_m": [[-50, -40], [50, -40], [50, 40], [0, 10], [-50, 40]],
        "no_fly": [
            {
                "name": "u",
                "polygon_m": [
                    [-10, -10],
                    [10, -10],
                    [10, 10],
                    [1, 10],
                    [1, -5],
                    [-1, -5],
                    [-1, 10],
                    [-10, 10],
                ],
            },
            {"name": "m", "center_m": [25, -20], "radius_m": 3.0},
        ],
        "margin_m": 0.6,
    }
    yield {"boundary_m": None, "no_fly": [{"name": "t", "polygon_m": [[0, 0], [4, 0], [0, 3]]}]}


def _geometries() -> Iterator[AirspaceGeometry]:
    for raw in _airspaces():
        airspace = parse_airspace(raw)
        assert airspace is not None
        yield geometry(airspace)


def _near_points(geom: AirspaceGeometry, rng: np.random.Generator, n: int) -> np.ndarray:
    """Points on, beside and beyond the pieces' vertices and edges, and random ones."""
    rings = [np.asarray(r.coords) for b in geom.blockers for r in shapely.get_rings(b)]
    if geom.hull is not None:
        rings.append(np.asarray(geom.hull.exterior.coords))
    for c, r in zip(geom.disk_centres_m, geom.disk_radii_m, strict=True):
        angle = rng.uniform(0, 2 * np.pi, 8)
        rings.append(c + r * np.stack([np.cos(angle), np.sin(angle)], axis=1))
    verts = np.vstack([ring[:-1] for ring in rings])
    edges_a = np.vstack([ring[:-1] for ring in rings])
    edges_b = np.vstack([ring[1:] for ring in rings])
    out = [verts]
    k = rng.integers(0, len(edges_a), n)
    t = rng.choice([0.0, 0.5, 1.0, -0.3, 1.4, 1e-9, 1 - 1e-12], n)
    t = np.where(rng.uniform(size=n) < 0.5, rng.uniform(-0.5, 1.5, n), t)
    on_line = edges_a[k] + t[:, None] * (edges_b[k] - edges_a[k])
    out.append(on_line)
    out.append(
        on_line + rng.choice([1e-12, 1e-9, 1e-6, 1e-3, 0.5], (n, 1)) * rng.normal(size=(n, 2))
    )
    lo, hi = verts.min(axis=0) - 5, verts.max(axis=0) + 5
    out.append(rng.uniform(lo, hi, (n, 2)))
    return np.vstack(out)


def _segments(geom: AirspaceGeometry, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    p = _near_points(geom, rng, 400)
    i, j = rng.integers(0, len(p), (2, 3000))
    j[:100] = i[:100]  # points (degenerate segments)
    return p[i], p[j]


def _shapely_distance(geom: AirspaceGeometry, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of each segment to the planning forbidden set (0 in it), by shapely."""
    lines = np.array(
        [
            Point(x) if np.array_equal(x, y) else shapely.LineString([x, y])
            for x, y in zip(a, b, strict=True)
        ]
    )
    out = np.full(len(a), np.inf)
    for c, r in zip(geom.disk_centres_m, geom.disk_radii_m, strict=True):
        out = np.minimum(out, shapely.distance(Point(c), lines) - r)
    for blocker in geom.blockers:
        out = np.minimum(out, shapely.distance(blocker, lines))
    if geom.hull is not None:
        out = np.minimum(out, shapely.distance(geom.hull.exterior, lines))
    return np.maximum(out, 0.0)


def _both(func: object, *args: object) -> tuple[np.ndarray, np.ndarray]:
    pure, fast = both(func, *args)
    return np.asarray(pure), np.asarray(fast)


@pytest.mark.skipif(not _jit.AVAILABLE, reason="numba missing")
@pytest.mark.parametrize("seed", range(3))
def test_kernel_blocks_every_segment_shapely_blocks(seed: int) -> None:
    for geom in _geometries():
        a, b = _segments(geom, seed)
        scale = np.maximum(geom._packed.base, np.abs(np.hstack([a, b])).max(axis=1))
        distance = _shapely_distance(geom, a, b)
        tests = (
            (geom.segments_allowed, (a, b)),
            (geom.segments_clear_of_disks, (a, b)),
            (geom.segments_clear_of_blockers, (a, b)),
        )
        for func, args in tests:
            pure, fast = _both(func, *args)
            assert not np.any(fast & ~pure), "the kernel allowed a segment shapely blocks"
            extra = fast != pure
            # what only the kernel blocks lies within its tolerance of a piece
            assert np.all(distance[extra] <= 2 * REL_TOL * scale[extra])
        pure, fast = _both(geom.points_allowed, a)
        assert not np.any(fast & ~pure)
        assert np.all(
            distance[:100][pure[:100] != fast[:100]]
            <= 2 * REL_TOL * scale[:100][pure[:100] != fast[:100]]
        )
        # and the cases near the tolerance are really exercised: both answers occur
        pure, _ = _both(geom.segments_allowed, a, b)
        assert pure.any() and (~pure).any()


@pytest.mark.skipif(not _jit.AVAILABLE, reason="numba missing")
def test_touching_segments_are_blocked_by_both() -> None:
    geom = next(_geometries())
    blocker = geom.blockers[0]
    ring = np.asarray(blocker.exterior.coords)
    c = geom.disk_centres_m[0]
    r = geom.disk_radii_m[0]
    a = np.array(
        [
            ring[0] - (ring[1] - ring[0]),
            ring[0],
            0.5 * (ring[0] + ring[1]),
            c + np.array([r, -1.0]),
            c + np.array([0.0, 0.999 * r]),
        ]
    )
    b = np.array(
        [
            ring[1],
            ring[0] + [-3.0, -3.0],
            ring[1] + [0.0, 0.0],
            c + np.array([r, 1.0]),
            c + np.array([0.0, 0.999 * r]),
        ]
    )
    pure, fast = _both(geom.segments_allowed, a, b)
    assert not pure.any()
    assert not fast.any()


@pytest.mark.skipif(not _jit.AVAILABLE, reason="numba missing")
def test_empty_and_single_inputs() -> None:
    geom = next(_geometries())
    empty = np.zeros((0, 2))
    for func in (
        geom.segments_allowed,
        geom.segments_clear_of_disks,
        geom.segments_clear_of_blockers,
    ):
        pure, fast = _both(func, empty, empty)
        assert pure.shape == fast.shape == (0,)
    pure, fast = _both(geom.points_allowed, empty)
    assert pure.shape == fast.shape == (0,)
    one = np.array([[0.0, 30.0]])
    pure, fast = _both(geom.segments_allowed, one, one + 1.0)
    assert pure.tolist() == fast.tolist() == [True]
    far = np.array([[1e6, 0.0]])  # outside the hull
    pure, fast = _both(geom.points_allowed, far)
    assert pure.tolist() == fast.tolist() == [False]


@pytest.mark.skipif(not _jit.AVAILABLE, reason="numba missing")
@pytest.mark.parametrize("seed", range(4))
def test_point_segment_distance_kernel_matches_its_twin(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for s, d in ((0, 3), (1, 1), (5, 0), (40, 4)):
        a = rng.normal(scale=20, size=(s, 2))
        b = a + rng.normal(scale=5, size=(s, 2))
        if s > 3:
            b[:3] = a[:3]  # degenerate segments
        c = rng.normal(scale=20, size=(d, 2))
        pure, fast = _both(_point_segment_distance, c, a, b)
        direct = point_segment_distance(c, a, b)
        np.testing.assert_array_equal(fast, direct)
        np.testing.assert_array_equal(pure, fast)
    c = np.array([[np.inf, 0.0], [1.0, 2.0]])
    a, b = np.array([[0.0, 0.0]]), np.array([[1.0, 1.0]])
    pure, fast = _both(_point_segment_distance, c, a, b)
    np.testing.assert_array_equal(pure, fast)


@pytest.mark.skipif(not _jit.AVAILABLE, reason="numba missing")
@pytest.mark.parametrize("seed", range(3))
def test_triangle_distances_match_shapely(seed: int) -> None:
    for geom in _geometries():
        a, b = _segments(geom, seed)
        rows = geom._piece_rows[True]
        tris = geom._piece_shapes[True]
        assert tris is not None
        reach = 2.0
        seg, tri, dist, ends = triangles_within(a, b, rows, reach)
        lines = np.array(
            [
                Point(x) if np.array_equal(x, y) else shapely.LineString([x, y])
                for x, y in zip(a, b, strict=True)
            ]
        )
        exact = shapely.distance(lines[:, None], tris[None, :])
        want_seg, want_tri = np.nonzero(exact <= reach)
        got = set(zip(seg.tolist(), tri.tolist(), strict=True))
        assert set(zip(want_seg.tolist(), want_tri.tolist(), strict=True)) <= got
        np.testing.assert_allclose(dist, exact[seg, tri], rtol=0, atol=1e-12)
        # the closest pair lies on the segment and on the triangle, at that distance
        np.testing.assert_allclose(
            np.linalg.norm(ends[:, :2] - ends[:, 2:], axis=1), dist, rtol=0, atol=1e-12
        )
        on_line = shapely.distance(lines[seg], shapely.points(ends[:, :2]))
        on_tri = shapely.distance(tris[tri], shapely.points(ends[:, 2:]))
        assert on_line.max() <= 1e-12 and on_tri.max() <= 1e-12
        assert (dist == 0.0).any() and (dist > 0.5).any()


@pytest.mark.skipif(not _jit.AVAILABLE, reason="numba missing")
@pytest.mark.parametrize("seed", range(3))
def test_separating_halfplanes_kernel_matches_its_twin(seed: int) -> None:
    rng = np.random.default_rng(seed)
    compared = frozen = 0
    for geom in _geometries():
        nodes = geom.graph_vertices_m
        for _ in range(30):
            q = nodes[rng.integers(0, len(nodes), 7)]  # a path that may graze the pieces
            if rng.uniform() < 0.3:  # a start on a piece (a touching segment: frozen ends)
                q[0] = np.asarray(geom.blockers[0].exterior.coords)[0]
            elif rng.uniform() < 0.3 and len(geom.disk_radii_m):
                q[0] = geom.disk_centres_m[0] + [geom.disk_radii_m[0] + TOUCH_TOL_M, 0.0]
            pure, fast = both(geom.separating_halfplanes, q, 3.0)
            np.testing.assert_array_equal(pure[3], fast[3])  # frozen
            np.testing.assert_array_equal(pure[0], fast[0])  # segments, in order
            np.testing.assert_allclose(fast[1], pure[1], rtol=0, atol=1e-9)
            np.testing.assert_allclose(fast[2], pure[2], rtol=0, atol=1e-9)
            compared += len(pure[0])
            frozen += len(pure[3])
    assert compared > 100 and frozen > 5


def test_geometry_with_a_step_shares_the_pieces_and_builds_the_same_graph() -> None:
    for raw in _airspaces():
        airspace = parse_airspace(raw)
        assert airspace is not None
        step = 4.0
        shared = geometry(airspace, step)
        fresh = AirspaceGeometry(airspace, tuple(f * step for f in RING_STEPS))
        assert shared.blockers is geometry(airspace).blockers
        assert len(shared.graph_vertices_m) > len(geometry(airspace).graph_vertices_m)
        np.testing.assert_array_equal(shared.graph_vertices_m, fresh.graph_vertices_m)
        for mine, theirs in zip(shared._edges, fresh._edges, strict=True):
            np.testing.assert_array_equal(mine, theirs)


@pytest.mark.skipif(not _jit.AVAILABLE, reason="numba missing")
@pytest.mark.parametrize("seed", range(3))
def test_blocker_clearance_kernel_is_a_tight_lower_bound(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for geom in _geometries():
        p = _near_points(geom, rng, 500)
        scale = np.maximum(geom._packed.base, np.abs(p).max(axis=1))
        pure, fast = _both(geom.blocker_clearance_m, p)
        assert np.all(fast <= pure), "the kernel over-estimated a clearance"
        assert np.all(pure - fast <= REL_TOL * scale + 1e-12)
        assert (pure == 0.0).any() and (pure > 1.0).any()
    pure, fast = _both(next(_geometries()).blocker_clearance_m, np.zeros((0, 2)))
    assert pure.shape == fast.shape == (0,)


def _random_zones(seed: int) -> dict[str, object]:
    """A box and three random disks or quadrilaterals across the line y = 0."""
    rng = np.random.default_rng(seed)
    zones: list[dict[str, object]] = []
    for k, x in enumerate((-20.0, 0.0, 20.0)):
        cx, cy, r = x + rng.uniform(-3, 3), rng.uniform(-4, 4), rng.uniform(4, 7)
        if rng.uniform() < 0.5:
            zones.append({"name": f"z{k}", "center_m": [cx, cy], "radius_m": r})
        else:
            corners = [[-r, -r], [r, -0.8 * r], [0.9 * r, r], [-0.7 * r, 0.9 * r]]
            zones.append({"name": f"z{k}", "polygon_m": [[cx + u, cy + v] for u, v in corners]})
    return {"boundary_m": [[-60, -50], [60, -50], [60, 50], [-60, 50]], "no_fly": zones}


def test_graph_search_is_scipys_undirected_search() -> None:
    """The directed search over both directions of every edge gives the undirected
    search's distances and predecessors, ties included (sources on graph vertices)."""
    rng = np.random.default_rng(5)
    compared = 0
    for raw in [*_airspaces(), *[_random_zones(s) for s in range(6)]]:
        airspace = parse_airspace(raw)
        assert airspace is not None
        geom = geometry(airspace, 4.0)
        nodes = geom.graph_vertices_m
        lo, hi = nodes.min(axis=0), nodes.max(axis=0)
        for source in [*rng.uniform(lo, hi, (4, 2)), nodes[0], nodes[-1]]:
            v = len(nodes)
            i, j, lengths = geom._edges
            si = np.flatnonzero(geom.segments_allowed(np.broadcast_to(source, (v, 2)), nodes))
            rows = np.concatenate([i, j, np.full(len(si), v), si])
            cols = np.concatenate([j, i, si, np.full(len(si), v)])
            reach = np.linalg.norm(nodes[si] - source, axis=1)
            lens = np.concatenate([lengths, lengths, reach, reach])
            for weight in ("length", "slots"):
                w = lens if weight == "length" else _slots(lens, 4.0) + 1e-6 * lens / 4.0
                graph = csr_matrix((np.maximum(w, 1e-300), (rows, cols)), shape=(v + 1, v + 1))
                want = dijkstra(graph, directed=False, indices=v, return_predecessors=True)
                got = geom._search(source, nodes, weight, 4.0)
                np.testing.assert_array_equal(got[0], want[0])
                np.testing.assert_array_equal(got[1], want[1])
                compared += int(np.isfinite(want[0]).sum())
    assert compared > 1000


@pytest.mark.skipif(not _jit.AVAILABLE, reason="numba missing")
def test_a_zone_that_splits_when_shrunk_blocks_with_every_part() -> None:
    # margin 0: the zone is shrunk by TOUCH_TOL_M and its 1e-7 m neck vanishes
    neck = 0.5e-7
    zone = [
        [0, 0],
        [4, 0],
        [4, 2 - neck],
        [6, 2 - neck],
        [6, 0],
        [10, 0],
        [10, 4],
        [6, 4],
        [6, 2 + neck],
        [4, 2 + neck],
        [4, 4],
        [0, 4],
    ]
    airspace = parse_airspace({"no_fly": [{"name": "split", "polygon_m": zone}]})
    assert airspace is not None
    geom = geometry(airspace)
    assert len(shapely.get_parts(geom.blockers[0])) == 2
    a = np.array([[2.0, -1.0], [8.0, -1.0], [2.0, 2.0], [-1.0, 5.0]])
    b = np.array([[2.0, 5.0], [8.0, 5.0], [2.0, 2.0], [11.0, 5.0]])
    pure, fast = _both(geom.segments_allowed, a, b)
    assert pure.tolist() == fast.tolist() == [False, False, False, True]
    pure, fast = _both(geom.blocker_clearance_m, np.array([[8.0, 2.0], [8.0, 6.0]]))
    assert fast[0] == pure[0] == 0.0
    assert fast[1] == pytest.approx(pure[1], abs=1e-9)
