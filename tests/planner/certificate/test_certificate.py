"""The path-coupled certificate: a true upper bound, checked against exhaustive search.

On small instances (N <= 4 slots, a small area) every path through a fine
lattice is enumerated by an exact dynamic programme (exact slot values at the
lattice points, the exact speed limit between them): the best path found
must never exceed the bound, nor must the plan.
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner import plan, problem_from_request
from planner.certificate.bounds import upper_bound
from planner.certificate.certify import _point_dist, best_within, path_upper_bound
from planner.evaluation import values_at
from planner.lattice.grid import search_box
from planner.problem import Problem
from tests.planner.conftest import paper_request


def _small(seed: int, slots: int, groups: int, moving: bool, los: bool = False) -> Problem:
    request = paper_request(
        seed,
        groups=groups,
        users=3,
        slots=slots,
        duration_s=1.5 * slots,
        start=(-12.0, 0.0),
        end=(12.0, 0.0),
        radius_m=15.0,
    )
    if los:  # issue 12's probabilistic LoS channel: the cell bound must cover it too
        request["channel"].update(model="probabilistic_los", environment="urban")
    if moving:  # users on tracks, the first one absent in the last slot
        rng = np.random.default_rng(seed)
        for group in request["groups"]:
            for u, user in enumerate(group["users"]):
                p = np.array(user.pop("position_m"))
                steps = rng.normal(scale=2.0, size=(slots, 2)).cumsum(axis=0)
                track = [list(p + d) for d in steps]
                if u == 0:
                    track[-1] = None
                user["track_m"] = track
    return problem_from_request(request)


def exhaustive_best(problem: Problem, spacing_m: float) -> float:
    """Best total over every lattice path (exact values, exact speed limit)."""
    n, step = problem.slots, problem.max_step_m
    box = search_box(problem)
    xs = np.arange(box[0], box[2] + spacing_m, spacing_m)
    ys = np.arange(box[1], box[3] + spacing_m, spacing_m)
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    end_value = values_at(problem, np.array([n - 1]), problem.end_m[None, None])[0, 0]
    points, values = [], []
    for k in range(1, n):
        lens = (np.linalg.norm(grid - problem.start_m, axis=1) <= k * step) & (
            np.linalg.norm(grid - problem.end_m, axis=1) <= (n - k) * step
        )
        pts = grid[lens]
        points.append(pts)
        values.append(values_at(problem, np.array([k - 1]), pts[None])[0])
    if n == 1:
        return float(end_value)
    score = np.where(
        np.linalg.norm(points[0] - problem.start_m, axis=1) <= step, values[0], -np.inf
    )
    for k in range(1, n - 1):
        d = np.linalg.norm(points[k][:, None, :] - points[k - 1][None, :, :], axis=-1)
        score = values[k] + np.where(d <= step, score[None, :], -np.inf).max(axis=1)
    last = np.linalg.norm(points[-1] - problem.end_m, axis=1) <= step
    return float(np.where(last, score, -np.inf).max(initial=-np.inf) + end_value)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    slots=st.integers(2, 4),
    groups=st.integers(1, 3),
    moving=st.booleans(),
    los=st.booleans(),
)
def test_bound_is_never_below_exhaustive_search_nor_the_plan(
    seed: int, slots: int, groups: int, moving: bool, los: bool
) -> None:
    problem = _small(seed, slots, groups, moving, los)
    result = plan(problem)
    best = exhaustive_best(problem, spacing_m=0.6)
    bound = result.upper_bound_bps_hz
    assert bound is not None
    assert best <= bound
    assert result.total_rate_bps_hz <= bound
    # Without a plan to prune against, the bound is valid too.
    free = path_upper_bound(problem, max_levels=4)
    assert best <= free and result.total_rate_bps_hz <= free
    # And it certifies the plan: within 0.1 % (the lattice search also comes close).
    assert result.optimality_gap is not None and result.optimality_gap <= 1e-3
    assert best <= result.total_rate_bps_hz * (1 + 1e-3)


def test_the_path_bound_is_tighter_than_the_per_slot_sum_where_the_sum_is_loose() -> None:
    # Seed 0 of the paper's setting: the per-slot sum leaves 0.54 % (bench, before issue 11).
    problem = problem_from_request(paper_request(0))
    result = plan(problem)
    per_slot = upper_bound(problem)
    assert result.upper_bound_bps_hz is not None
    assert result.total_rate_bps_hz <= result.upper_bound_bps_hz < per_slot
    assert result.optimality_gap is not None and result.optimality_gap <= 1e-3
    assert (per_slot - result.total_rate_bps_hz) / per_slot > 3e-3


def test_one_slot_and_other_methods() -> None:
    request = paper_request(3, groups=2, users=3, slots=1, duration_s=3.0, radius_m=15.0)
    request["uav"]["start_m"], request["uav"]["end_m"] = [-12.0, 0.0], [12.0, 0.0]
    result = plan(problem_from_request(request))
    assert result.upper_bound_bps_hz is not None
    assert abs(result.upper_bound_bps_hz - result.total_rate_bps_hz) <= 1e-9
    asm = plan(problem_from_request(paper_request(1, method="asm", slots=3)))
    assert asm.upper_bound_bps_hz is None and asm.optimality_gap is None
    assert asm.to_dict()["optimality_gap"] is None


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    n_src=st.integers(0, 300),
    n_dst=st.integers(1, 200),
    reach_cells=st.floats(0.0, 12.0),
)
def test_best_within_equals_brute_force_over_grid_cells(
    seed: int, n_src: int, n_dst: int, reach_cells: float
) -> None:
    """The move relaxation's range maximum is exact: the max over every source cell whose
    gap to the destination cell is within reach (some values -inf, ties included)."""
    rng = np.random.default_rng(seed)
    half = 0.5
    src = (rng.integers(-20, 20, size=(n_src, 2)) + 0.5).astype(float)
    dst = (rng.integers(-20, 20, size=(n_dst, 2)) + 0.5).astype(float)
    value = np.round(rng.normal(size=n_src), 1)  # ties on purpose
    value[rng.uniform(size=n_src) < 0.2] = -np.inf
    reach = reach_cells * 2.0 * half
    got = best_within(src, value, dst, half, reach)
    gap = np.maximum(np.abs(dst[:, None] - src[None]) - 2.0 * half, 0.0)
    within = (gap**2).sum(axis=-1) <= reach * reach
    expected = np.where(within, value[None], -np.inf).max(axis=1, initial=-np.inf)
    np.testing.assert_array_equal(got, expected)


def test_point_dist_is_the_norm_of_the_gaps_to_the_bit() -> None:
    """Cells' distances to a point, per coordinate, are the norm of the gap vectors."""
    rng = np.random.default_rng(3)
    centre = rng.normal(0.0, 30.0, (500, 2))
    centre[:10] = [-40.0, 0.0]  # cells on the point
    for half in (0.0, 0.7, 25.0):
        gap = np.maximum(np.abs(centre - np.array([-40.0, 0.0])) - half, 0.0)
        expected = np.sqrt((gap * gap).sum(axis=-1))
        np.testing.assert_array_equal(_point_dist(centre, half, np.array([-40.0, 0.0])), expected)
