"""Branch and bound (planner.certificate.bnb), the lattice search and the certified upper bound."""

from __future__ import annotations

import numpy as np
from scipy import ndimage, sparse

from planner import evaluate, plan, problem_from_request
from planner.alternation._socp import Triplets, _diagonal_csc, _stack_csc
from planner.certificate.bnb import Disks, Trees, maximise, polish
from planner.certificate.bounds import upper_bound
from planner.evaluation import values_at
from planner.lattice.airspace import _gather, _masked_dilate
from planner.lattice.grid import _footprint, disk_max
from planner.lattice.search import (
    _links,
    _tube_refine_sequential,
    _tube_values,
    lattice_search,
    tube_refine,
    tube_refine_many,
)
from planner.model import normalised_gains
from planner.power import slot_scorer
from tests.planner.conftest import paper_request


def _dense_max(users, present, centres, radii, score, box, n=701):
    xs = np.linspace(box[0], box[2], n)
    ys = np.linspace(box[1], box[3], n)
    pts = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    inside = np.all(np.linalg.norm(pts[:, None] - centres[None], axis=-1) <= radii[None], axis=1)
    pts = pts[inside]
    vals = score(normalised_gains(pts, users[None], present[None], 25.0, 1e6))
    return vals.max()


def test_branch_and_bound_bounds_and_attains_the_dense_maximum() -> None:
    rng = np.random.default_rng(7)
    users = rng.uniform(-50, 50, size=(3, 5, 2))
    present = np.ones(3, bool)
    score = slot_scorer(np.full(3, 0.25), 2.0)
    centres = np.array([[-30.0, 5.0], [40.0, 0.0]])
    radii = np.array([25.0, 60.0])
    box = np.array([-55.0, -20.0, -5.0, 30.0])
    trees = Trees(users[None], present[None], box[None], 25.0, 1e6)
    disks = Disks(np.zeros(1, dtype=np.intp), centres[None], radii[None])
    found = maximise(trees, disks, score, rel_gap=1e-6)
    dense = _dense_max(users, present, centres, radii, score, box)
    assert found.upper[0] >= dense - 1e-12
    assert found.value[0] >= dense - 1e-3 * abs(dense)
    assert found.value[0] <= found.upper[0]
    assert np.all(np.linalg.norm(found.point_m[0] - centres, axis=-1) <= radii)
    point, value = polish(trees, disks, score, found.point_m, np.array([0.05]))
    assert value[0] >= found.value[0]
    assert np.all(np.linalg.norm(point[0] - centres, axis=-1) <= radii)


def test_a_region_reduced_to_a_point_is_evaluated_at_that_point() -> None:
    rng = np.random.default_rng(1)
    users = rng.uniform(-20, 20, size=(2, 3, 2))
    score = slot_scorer(np.full(2, 0.1), 2.0)
    trees = Trees(
        users[None], np.ones((1, 2), bool), np.array([[-20.0, -20.0, 20.0, 20.0]]), 25.0, 1e6
    )
    disks = Disks(np.zeros(1, dtype=np.intp), np.array([[[5.0, 5.0]]]), np.array([[1e-9]]))
    found = maximise(trees, disks, score)
    exact = score(normalised_gains(np.array([5.0, 5.0]), users, np.ones(2, bool), 25.0, 1e6))
    assert np.isclose(found.value[0], exact, rtol=1e-9)
    assert found.upper[0] >= found.value[0]


def test_upper_bound_is_above_every_method_and_a_dense_per_slot_search() -> None:
    request = paper_request(3)
    problem = problem_from_request(request)
    bound = upper_bound(problem)
    result = plan(problem)
    assert result.total_rate_bps_hz <= bound + 1e-9
    # Per-slot dense maximum over the reachable lens never exceeds the bound.
    n, step = problem.slots, problem.max_step_m
    xs = np.linspace(-60, 60, 241)
    grid = np.stack(np.meshgrid(xs, xs), -1).reshape(-1, 2)
    dense = 0.0
    for k in range(1, n + 1):
        ok = (np.linalg.norm(grid - problem.start_m, axis=1) <= k * step) & (
            np.linalg.norm(grid - problem.end_m, axis=1) <= (n - k) * step
        )
        pts = grid[ok] if ok.any() else problem.end_m[None]
        dense += values_at(problem, np.array([k - 1]), pts[None]).max()
    assert dense <= bound + 1e-9


def test_lattice_search_returns_a_feasible_trajectory() -> None:
    problem = problem_from_request(paper_request(5))
    path = lattice_search(problem)
    assert path is not None
    assert evaluate(problem, path).feasible


def test_disk_max_equals_the_footprint_maximum_filter_to_the_last_bit() -> None:
    """The lattice DP's row-by-row dilation is scipy's footprint filter, on random grids
    with -inf cells, ties, reaches below one cell and wider than the grid."""
    rng = np.random.default_rng(3)
    for trial in range(60):
        shape = tuple(int(v) for v in rng.integers(1, 40, size=2))
        values = np.round(rng.normal(size=shape), 1)
        values[rng.uniform(size=shape) < 0.3] = -np.inf
        reach = float(rng.uniform(0.0, 12.0)) if trial else 0.0
        expected = ndimage.maximum_filter(
            values, footprint=_footprint(reach), mode="constant", cval=-np.inf
        )
        np.testing.assert_array_equal(disk_max(values, reach), expected)


def test_tube_links_and_blocked_values_equal_the_plain_formulas() -> None:
    """The tube's in-place, block-by-block kernels give the plain formulas' booleans and
    values exactly (a long horizon spans several blocks; moves at the limit included)."""
    problem = problem_from_request(paper_request(2, groups=3, users=6, slots=300, duration_s=30.0))
    rng = np.random.default_rng(5)
    inner = np.arange(1, problem.slots)
    cand = rng.normal(size=(len(inner), 81, 2)) * 20.0
    cand[1:, 0] = cand[:-1, 0] + [problem.max_step_m, 0.0]  # exactly one step apart
    step = problem.max_step_m
    dx = cand[1:, :, None, 0] - cand[:-1, None, :, 0]
    dy = cand[1:, :, None, 1] - cand[:-1, None, :, 1]
    np.testing.assert_array_equal(_links(cand, step), dx * dx + dy * dy <= step * step)
    np.testing.assert_array_equal(
        _tube_values(problem, inner, cand), values_at(problem, inner - 1, cand)
    )


def test_stacked_constraint_matrix_equals_scipy_vstack() -> None:
    """The trajectory step's constraint matrix is ``sparse.vstack(...).tocsc()`` exactly."""
    rng = np.random.default_rng(11)
    blocks = []
    for n_rows in (3, 1, 7, 4):
        k = int(rng.integers(1, 3 * n_rows))
        cells = rng.choice(n_rows * 9, size=k, replace=False)
        blocks.append(Triplets(cells // 9, cells % 9, rng.normal(size=k), n_rows))
    blocks.append(
        sparse.coo_matrix(([2.0, -1.0], ([0, 1], [8, 0])), shape=(2, 9))
    )  # scipy blocks mix in
    as_coo = [
        b
        if sparse.issparse(b)
        else sparse.coo_matrix((b.data, (b.row, b.col)), shape=(b.n_rows, 9))
        for b in blocks
    ]
    expected = sparse.vstack(as_coo).tocsc()
    got = _stack_csc(blocks, 9)
    assert got.shape == expected.shape
    np.testing.assert_array_equal(got.indptr, expected.indptr)
    np.testing.assert_array_equal(got.indices, expected.indices)
    np.testing.assert_array_equal(got.data, expected.data)
    diagonal = np.array([2.0, 0.0, 1e-6, 0.0])
    diag = _diagonal_csc(diagonal)
    ref = sparse.diags(diagonal).tocsc()
    np.testing.assert_array_equal(diag.indptr, ref.indptr)
    np.testing.assert_array_equal(diag.indices, ref.indices)
    np.testing.assert_array_equal(diag.data, ref.data)


def test_batched_tube_refinement_equals_each_path_refined_alone() -> None:
    """``tube_refine_many`` gives every seed exactly the rounds the one-path loop gives it
    (lattice, straight and bent seeds; short and long horizons, more users)."""
    for seed, kwargs in [(0, {}), (4, {"users": 10}), (9, {"slots": 40, "duration_s": 60.0})]:
        problem = problem_from_request(paper_request(seed, **kwargs))
        line = np.linspace(problem.start_m, problem.end_m, problem.slots + 1)
        bent = line.copy()
        bent[1:-1, 1] += 0.3 * problem.max_step_m * np.sin(np.arange(1, problem.slots))
        seeds = [lattice_search(problem), line, bent]
        paths = [s for s in seeds if s is not None]
        batch = tube_refine_many(problem, np.stack(paths), 3.0, rounds=5)
        for path, got in zip(paths, batch, strict=True):
            alone = _tube_refine_sequential(problem, path, 3.0, 5, 2.5, 0.0)
            np.testing.assert_array_equal(got, alone)
            np.testing.assert_array_equal(tube_refine(problem, path, 3.0, rounds=5), alone)


def test_masked_dilation_with_kept_moves_equals_the_move_by_move_gather() -> None:
    """The airspace dilation (cells with a forbidden move gathered through a kept index,
    reused across stages) equals the plain max over each cell's allowed moves."""
    rng = np.random.default_rng(8)
    shape = (23, 17)
    r = 4
    ii, jj = np.mgrid[-r : r + 1, -r : r + 1]
    offsets = np.stack([ii.ravel(), jj.ravel()], axis=1).astype(np.intp)
    ok = rng.uniform(size=(len(offsets), *shape)) < 0.85
    usable = rng.uniform(size=shape) < 0.9
    memo: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray, int]] = {}
    for reach in (3.2, 3.2, 4.0, 1.5):  # a repeated reach reads the memo
        carried = np.round(rng.normal(size=shape), 1)
        carried[rng.uniform(size=shape) < 0.2] = -np.inf
        got = _masked_dilate(carried, offsets, ok, reach, usable, memo)
        sel = np.flatnonzero(np.hypot(offsets[:, 0], offsets[:, 1]) <= reach)
        expected = disk_max(carried, reach)
        ci, cj = np.nonzero(usable & ~np.all(ok[sel], axis=0))
        expected[ci, cj] = _gather(carried, offsets[sel], ok[sel], ci, cj).max(axis=0)
        np.testing.assert_array_equal(got, expected)
        np.testing.assert_array_equal(_masked_dilate(carried, offsets, ok, reach, usable), got)
