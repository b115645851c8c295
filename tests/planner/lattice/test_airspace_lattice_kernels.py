"""The airspace kernels of the lattice and tube searches against their numpy twins.

The move mask, the masked dilation and the tube's masked DP must give the twins'
booleans, floats and paths exactly (they test the same segments and take maxima).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from planner import _jit
from planner.airspace.zones import AirspaceGeometry, geometry, parse_airspace
from planner.lattice._kernels import best_move, masked_stage
from planner.lattice.airspace import _cell_major, _gather, _masked_dilate, move_mask
from planner.lattice.search import lattice_search, tube_refine
from planner.problem import problem_from_request
from tests.planner.conftest import both, paper_request

pytestmark = pytest.mark.skipif(not _jit.AVAILABLE, reason="numba is not installed")


def _zones(seed: int, bench: bool = False) -> dict[str, Any]:
    """A boundary (convex or not) and up to three zones (disks and polygons); ``bench``:
    three zones across the straight line (-40, 0) -> (40, 0), as the airspace benchmark's."""
    rng = np.random.default_rng(seed)
    zones: list[dict[str, Any]] = []
    for k in range(3 if bench else int(rng.integers(0, 4))):
        if bench:
            cx, cy = 20.0 * (k - 1) + rng.uniform(-3, 3), rng.uniform(-4, 4)
            r = rng.uniform(4, 7)
        else:
            cx, cy = rng.uniform(-25, 25), rng.uniform(-12, 12)
            r = rng.uniform(2, 7)
        if rng.uniform() < 0.5:
            zones.append({"name": f"z{k}", "center_m": [cx, cy], "radius_m": r})
        else:
            corners = [[-r, -r], [r, -0.8 * r], [0.9 * r, r], [-0.7 * r, 0.9 * r]]
            zones.append({"name": f"z{k}", "polygon_m": [[cx + a, cy + b] for a, b in corners]})
    boundary = [[-60, -50], [60, -50], [60, 50], [-60, 50]]
    if seed % 3 == 0 and not bench:  # a notch: the hull's pockets become polygon blockers
        boundary = [[-60, -50], [60, -50], [60, 50], [0, 20], [-60, 50]]
    margin = 1.0 if bench else float(rng.uniform(0, 2))
    return {"boundary_m": boundary, "no_fly": zones, "margin_m": margin}


def _geometry(seed: int) -> AirspaceGeometry:
    airspace = parse_airspace(_zones(seed))
    assert airspace is not None
    return geometry(airspace, 5.0)


def _offsets(reach: float) -> np.ndarray:
    r = math.floor(reach)
    ii, jj = np.mgrid[-r : r + 1, -r : r + 1]
    keep = ii**2 + jj**2 <= reach**2
    return np.stack([ii[keep], jj[keep]], axis=1).astype(np.intp)


def _cases() -> Iterator[tuple[int, np.ndarray, np.ndarray, float, np.ndarray]]:
    """``(seed, grid, offsets, h, usable)``: random lattices over random airspaces."""
    rng = np.random.default_rng(7)
    for seed in range(9):
        geom = _geometry(seed)
        h = float(rng.uniform(1.5, 4.0))
        nx, ny = int(rng.integers(1, 30)), int(rng.integers(1, 25))
        x0, y0 = rng.uniform(-55, -20), rng.uniform(-45, -10)
        grid = np.stack(
            np.meshgrid(x0 + h * np.arange(nx), y0 + h * np.arange(ny), indexing="ij"), axis=-1
        )
        usable = geom.points_allowed(grid.reshape(-1, 2)).reshape(nx, ny)
        usable &= rng.random((nx, ny)) < 0.9
        reach = float(rng.uniform(0.5, 6.0))
        yield seed, grid, _offsets(reach), h, usable
    # Edge cases: nothing usable, one cell, only the zero move.
    geom = _geometry(1)
    grid = np.stack(np.meshgrid(np.arange(4.0), np.arange(3.0), indexing="ij"), axis=-1)
    yield 1, grid, _offsets(2.0), 1.0, np.zeros((4, 3), dtype=bool)
    yield 1, grid[:1, :1], _offsets(2.0), 1.0, np.ones((1, 1), dtype=bool)
    yield 1, grid, _offsets(0.5), 1.0, np.ones((4, 3), dtype=bool)


CASES = list(_cases())


@pytest.mark.parametrize("case", range(len(CASES)))
def test_move_mask_kernel_equals_the_twin(case: int) -> None:
    seed, grid, offsets, h, usable = CASES[case]
    geom = _geometry(seed)
    pure, compiled = both(move_mask, geom, grid, offsets, h, usable)
    assert pure.shape == compiled.shape == (len(offsets), *usable.shape)
    assert np.array_equal(pure, compiled)


def test_move_mask_forbids_moves_across_a_zone() -> None:
    """A pinned case: the moves across a disk are forbidden, those beside it allowed."""
    airspace = parse_airspace({"no_fly": [{"name": "d", "center_m": [0.0, 0.0], "radius_m": 1.0}]})
    assert airspace is not None
    geom = geometry(airspace, 5.0)
    xs = np.arange(-3.0, 4.0)
    grid = np.stack(np.meshgrid(xs, xs, indexing="ij"), axis=-1)
    usable = geom.points_allowed(grid.reshape(-1, 2)).reshape(grid.shape[:2])
    offsets = _offsets(6.0)
    for ok in both(move_mask, geom, grid, offsets, 1.0, usable):
        across = int(np.flatnonzero((offsets[:, 0] == 6) & (offsets[:, 1] == 0))[0])
        assert not ok[across, 6, 3]  # (-3, 0) -> (3, 0) crosses the disk
        assert ok[across, 6, 0]  # (-3, -3) -> (3, -3) passes beside it
        zero = int(np.flatnonzero((offsets[:, 0] == 0) & (offsets[:, 1] == 0))[0])
        assert np.array_equal(ok[zero], usable)


def _dilation_inputs(rng: np.random.Generator) -> Iterator[tuple[np.ndarray, ...]]:
    for seed, grid, offsets, h, usable in CASES:
        ok = move_mask(_geometry(seed), grid, offsets, h, usable)
        carried = rng.normal(size=usable.shape)
        carried[rng.random(usable.shape) < 0.3] = -np.inf
        carried[rng.random(usable.shape) < 0.2] = 0.25  # ties
        carried[~usable] = -np.inf
        yield carried, offsets, ok, usable


def _stage_twin(
    carried: np.ndarray,
    offsets: np.ndarray,
    ok: np.ndarray,
    reach: float,
    usable: np.ndarray,
    lens: np.ndarray,
    values: np.ndarray,
    head: float,
) -> np.ndarray:
    """The numpy stage of :func:`planner.lattice.airspace._lattice_search_airspace` (its memo
    used twice, as there)."""
    previous = _jit.set_enabled(False)
    try:
        memo: dict[float, Any] = {}
        first = _masked_dilate(carried, offsets, ok, reach, usable, memo)
        again = _masked_dilate(carried, offsets, ok, reach, usable, memo)
        assert np.array_equal(first, again)
        return np.where(lens, first + head * values, -np.inf)
    finally:
        _jit.set_enabled(previous)


def _stage_kernel(
    carried: np.ndarray,
    offsets: np.ndarray,
    ok: np.ndarray,
    reach: float,
    lens: np.ndarray,
    values: np.ndarray,
    head: float,
) -> np.ndarray:
    moves, ok_cells = _cell_major(offsets, ok, reach, {})
    return np.asarray(masked_stage(carried, moves, ok_cells, lens, values, head))


@pytest.mark.parametrize("reach_scale", [0.3, 0.7, 1.0])
def test_masked_stage_kernel_equals_the_twin(reach_scale: float) -> None:
    rng = np.random.default_rng(3)
    for carried, offsets, ok, usable in _dilation_inputs(rng):
        reach = reach_scale * float(np.abs(offsets).max(initial=0)) + 1e-9
        lens = usable & (rng.random(usable.shape) < 0.8)
        values = rng.normal(size=usable.shape)
        head = float(rng.choice([0.5, 1.0, 1.5]))
        want = _stage_twin(carried, offsets, ok, reach, usable, lens, values, head)
        got = _stage_kernel(carried, offsets, ok, reach, lens, values, head)
        assert np.array_equal(want, got)


def test_masked_stage_reads_only_allowed_moves() -> None:
    """One allowed move: the cell takes that source's value, not the larger one."""
    offsets = _offsets(1.0)
    usable = np.ones((3, 3), dtype=bool)
    ok = np.ones((len(offsets), 3, 3), dtype=bool)
    ok[:, 1, 1] = False
    o = int(np.flatnonzero((offsets[:, 0] == 1) & (offsets[:, 1] == 0))[0])  # from (0, 1)
    ok[o, 1, 1] = True
    carried = np.zeros((3, 3))
    carried[0, 1], carried[2, 1] = 1.0, 5.0
    values = np.zeros((3, 3))
    lens = usable.copy()
    lens[0, 0] = False
    for out in (
        _stage_twin(carried, offsets, ok, 1.0, usable, lens, values, 1.0),
        _stage_kernel(carried, offsets, ok, 1.0, lens, values, 1.0),
    ):
        assert out[1, 1] == 1.0
        assert out[2, 0] == 5.0  # its neighbour (2, 1)
        assert out[1, 0] == 0.0  # (2, 1) is diagonal: out of reach 1
        assert out[0, 0] == -np.inf  # outside the lens


def test_best_move_is_the_first_argmax_of_the_gather() -> None:
    rng = np.random.default_rng(5)
    for carried, offsets, ok, _ in _dilation_inputs(rng):
        nx, ny = carried.shape
        reach = 0.6 * float(np.abs(offsets).max(initial=0)) + 1e-9
        sel = np.flatnonzero(np.hypot(offsets[:, 0], offsets[:, 1]) <= reach)
        for _ in range(10):
            i, j = int(rng.integers(nx)), int(rng.integers(ny))
            column = _gather(carried, offsets[sel], ok[sel], np.array([i]), np.array([j]))
            assert best_move(carried, offsets, ok, sel, i, j) == int(np.argmax(column[:, 0]))


@pytest.mark.parametrize("seed", range(6))
def test_lattice_search_and_tube_are_the_same_with_and_without_kernels(seed: int) -> None:
    """The whole airspace search and refinement: bit-identical paths."""
    request = paper_request(seed)
    request["airspace"] = _zones(100 + seed, bench=seed % 2 == 0)
    problem = problem_from_request(request)
    for relax in (0.0, 1.0):
        pure, compiled = both(lattice_search, problem, relax)
        assert (pure is None) == (compiled is None)
        if pure is None:
            continue
        assert np.array_equal(pure, compiled)
        if relax == 0.0:
            refined_pure, refined = both(tube_refine, problem, pure, 4.0, 6)
            assert np.array_equal(refined_pure, refined)
            assert not np.array_equal(refined, pure)  # the refinement moved the path



def _masked_round_reference(
    cand: np.ndarray,
    vals: np.ndarray,
    score: np.ndarray,
    head_ok: np.ndarray,
    tail_ok: np.ndarray,
    last_ok: np.ndarray,
    end: np.ndarray,
    step: float,
    centre: int,
) -> tuple[np.ndarray, bool]:
    """The numpy DP of :func:`planner.lattice.search._tube_refine_sequential` with the links of
    :func:`planner.lattice.search._links` masked as
    :func:`planner.lattice.airspace._tube_airspace` does."""
    from planner.lattice.search import _links

    k_slots, m = vals.shape
    linked = _links(cand, step)
    back = np.zeros((k_slots, m), dtype=np.intp)
    rows = np.arange(m)
    for k in range(1, k_slots):
        pairs = linked[k - 1] & head_ok[k][:, None] & tail_ok[k][None, :]
        pairs[centre, centre] = True
        total = np.where(pairs, score[None, :], -np.inf)
        back[k] = total.argmax(axis=1)
        score = total[rows, back[k]] + vals[k]
    last_move = np.linalg.norm(cand[-1] - end, axis=-1)
    score = np.where((last_move <= step) & last_ok, score, -np.inf)
    pick = int(score.argmax())
    path = np.empty((k_slots, 2))
    for k in range(k_slots - 1, -1, -1):
        path[k] = cand[k, pick]
        pick = int(back[k, pick])
    return path, bool(np.isfinite(score.max()))


@pytest.mark.parametrize("slots", [1, 2, 5, 9])
def test_tube_round_masked_kernel_equals_the_reference(slots: int) -> None:
    from planner.lattice._kernels import tube_round_masked
    from planner.lattice.search import _patch_offsets

    rng = np.random.default_rng(slots)
    offsets, centre = _patch_offsets()
    m = len(offsets)
    for trial in range(12):
        q = np.cumsum(rng.uniform(0.0, 3.0, size=(slots + 2, 2)), axis=0)
        cand = q[1:-1, None, :] + rng.uniform(0.5, 3.0) * offsets[None]
        cand[:, centre] = q[1:-1]
        vals = rng.normal(size=(slots, m))
        vals[rng.random(vals.shape) < 0.2] = -np.inf
        vals[rng.random(vals.shape) < 0.2] = 0.5  # ties
        score = np.where(rng.random(m) < 0.8, vals[0], -np.inf)
        head_ok = rng.random((slots, m)) < (0.9 if trial % 3 else 0.0)
        tail_ok = rng.random((slots, m)) < (0.9 if trial % 3 else 0.0)
        last_ok = rng.random(m) < 0.9
        last_ok[centre] = True
        step = float(np.linalg.norm(np.diff(q, axis=0), axis=1).max()) * rng.uniform(1.0, 1.5)
        args = (cand, vals, score, head_ok, tail_ok, last_ok, q[-1], step, centre)
        want, want_found = _masked_round_reference(*args)
        path, found = tube_round_masked(*args)
        assert found == want_found
        if found:
            assert np.array_equal(path, want)
        if trial % 3 == 0 and found and np.isfinite(vals[:, centre]).all():
            # no link but the centre's: the current path is the only one
            assert np.array_equal(path[1:], q[2:-1])


@pytest.mark.parametrize("seed", range(8))
def test_tube_masks_kernel_equals_the_twin_and_keeps_a_margin(seed: int) -> None:
    from planner.lattice.airspace import HALFPLANE_TOL, _tube_masks
    from planner.lattice.search import _patch_offsets

    rng = np.random.default_rng(seed)
    geom = _geometry(seed)
    offsets, centre = _patch_offsets()
    slots = int(rng.integers(1, 8))
    q = np.linspace([-45.0, rng.uniform(-20, 20)], [45.0, rng.uniform(-20, 20)], slots + 2)
    q[1:-1] += rng.normal(scale=3.0, size=(slots, 2))
    patch = float(rng.uniform(0.5, 6.0))
    cand = q[1:-1, None, :] + patch * offsets[None]
    cand[:, centre] = q[1:-1]
    pure, compiled = both(_tube_masks, geom, q, cand, patch * math.sqrt(2.0), centre)
    for a, b in zip(pure, compiled, strict=True):
        assert np.array_equal(a, b)
    # every kept candidate clears its lines by the margin, in exact terms too
    segment, normal, offset, _ = geom.separating_halfplanes(q, patch * math.sqrt(2.0), 0.0)
    _, ok_head, ok_tail = compiled
    for r in range(len(segment)):
        s = int(segment[r])
        for k, ok in ((s - 1, ok_tail[s]), (s, ok_head[s])):
            if 0 <= k < slots:
                side = cand[k] @ normal[r] - offset[r]
                assert np.all(side[ok] >= 0.0)
                assert not np.any(ok & (side < HALFPLANE_TOL))


def test_free_side_drops_a_point_on_the_line() -> None:
    """A point exactly on the line, or within the margin, is not on the free side."""
    from planner.lattice._kernels import halfplane_sides
    from planner.lattice.airspace import HALFPLANE_TOL, _free_side

    points = np.array([[[1.0, 0.0], [1.0 + 1e-14, 5.0], [1.5, -2.0], [0.5, 0.0]]])
    normal, offset = np.array([[1.0, 0.0]]), np.array([1.0])
    want = np.array([False, False, True, False])
    assert np.array_equal(_free_side(points[0], normal, offset), want)
    tail, head = np.ones((2, 4), dtype=bool), np.ones((2, 4), dtype=bool)
    halfplane_sides(points, np.array([0], dtype=np.intp), normal, offset, HALFPLANE_TOL, tail, head)
    assert np.array_equal(head[0], want)
    assert tail.all()  # segment 0 has no tail candidates (q[0] is fixed)
