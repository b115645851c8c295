"""The lattice and tube kernels (planner.lattice._kernels) against their numpy twins.

Every kernel must give the twin's floats and choices exactly: the dilations are
maxima, the DPs take the first maximum as numpy's argmax does.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Iterator

import numpy as np
import pytest
from scipy import ndimage

from planner.evaluation import values_at
from planner.lattice._kernels import (
    receding_tube_round,
    receding_tube_step,
    row_dilation,
    tube_round_many,
    worst_sq_distance,
)
from planner.lattice.dilation import disk_dilation
from planner.lattice.grid import _footprint, _widths, disk_max
from planner.lattice.search import (
    _compiled_values,
    _patch_offsets,
    _tube_round_many,
    tube_refine_many,
)
from planner.model import worst_sq_range
from planner.online.receding import _candidates, _lattice_plan, _patch, _tube_round, tube
from planner.online.slot_search import slot_values
from planner.power import slot_scorer_columns
from planner.problem import Problem, problem_from_request
from tests.planner.conftest import both, paper_request


def _grids(rng: np.random.Generator) -> Iterator[np.ndarray]:
    yield np.zeros((0, 5))
    yield np.zeros((4, 0))
    yield np.array([[3.5]])
    yield np.full((3, 4), -np.inf)
    for shape in [(1, 9), (9, 1), (2, 2), (7, 13), (30, 21), (64, 40)]:
        values = rng.normal(size=shape)
        values[rng.random(shape) < 0.2] = -np.inf
        values[rng.random(shape) < 0.02] = np.inf
        values[rng.random(shape) < 0.1] = 0.5  # ties
        yield values


REACHES = [0.4, 1.0, 1.5, 2.999, 3.0, 4.2, 7.99999999, 8.0, 11.3]


@pytest.mark.parametrize("reach", REACHES)
def test_disk_max_kernel_equals_the_filter_and_the_twin(reach: float) -> None:
    rng = np.random.default_rng(int(reach * 1000))
    for values in _grids(rng):
        pure, compiled = both(disk_max, values, reach)
        np.testing.assert_array_equal(compiled, pure)
        if values.size:
            ref = ndimage.maximum_filter(
                values, footprint=_footprint(reach), mode="constant", cval=-np.inf
            )
            np.testing.assert_array_equal(compiled, ref)
        else:
            assert np.asarray(compiled).shape == values.shape


@pytest.mark.parametrize("reach", REACHES)
def test_disk_dilation_kernel_equals_the_twin(reach: float) -> None:
    rng = np.random.default_rng(7 + int(reach * 100))
    for values in _grids(rng):
        if not values.size:
            continue  # the twin's sparse table needs one cell
        pure, compiled = both(disk_dilation, values, reach)
        np.testing.assert_array_equal(compiled, pure)


def test_row_dilation_propagates_nan_as_numpy_maximum() -> None:
    values = np.arange(20.0).reshape(4, 5)
    values[1, 2] = np.nan
    out = np.empty_like(values)
    row_dilation(values, _widths(1.0), out)
    ref = ndimage.maximum_filter(values, footprint=_footprint(1.0), mode="constant", cval=-np.inf)
    near = np.zeros(values.shape, dtype=bool)
    near[[0, 1, 1, 1, 2], [2, 1, 2, 3, 2]] = True
    assert np.isnan(out[near]).all()
    np.testing.assert_array_equal(out[~near], ref[~near])


def _tube_case(
    rng: np.random.Generator, batch: int, slots: int, patch: float, step: float
) -> tuple[np.ndarray, ...]:
    offsets, centre = _patch_offsets()
    q = np.cumsum(rng.normal(scale=0.6 * step, size=(batch, slots + 2, 2)), axis=1)
    cand = q[:, 1:-1, None, :] + patch * offsets[None, None]
    cand[:, :, centre] = q[:, 1:-1]
    vals = rng.normal(size=cand.shape[:3])
    vals[rng.random(vals.shape) < 0.3] = -np.inf
    vals[rng.random(vals.shape) < 0.2] = 1.0  # ties: the first maximum
    return cand, vals, q[0, 0].copy(), q[0, -1].copy()


@pytest.mark.parametrize("slots", [1, 2, 3, 6, 20])
def test_tube_round_kernel_equals_the_twin(slots: int) -> None:
    rng = np.random.default_rng(slots)
    found_any = found_none = False
    for batch in (1, 3):
        for patch in (0.01, 0.5, 2.0, 8.0):
            step = 1.3
            cand, vals, start, end = _tube_case(rng, batch, slots, patch, step)
            path, found = tube_round_many(cand, vals, start, end, step)
            ref_path, ref_found = _tube_round_many(cand, vals, start, end, step)
            np.testing.assert_array_equal(found, ref_found)
            np.testing.assert_array_equal(path[found], ref_path[found])
            found_any |= bool(found.any())
            found_none |= bool((~found).any())
    assert found_any and found_none


def test_tube_round_kernel_takes_the_first_nan_as_argmax() -> None:
    rng = np.random.default_rng(3)
    cand, vals, start, end = _tube_case(rng, 2, 4, 0.01, 50.0)
    vals[:, 2, 5] = np.nan
    path, found = tube_round_many(cand, vals, start, end, 50.0)
    ref_path, ref_found = _tube_round_many(cand, vals, start, end, 50.0)
    assert not found.any() and not ref_found.any()
    np.testing.assert_array_equal(path, ref_path)


def _receding_case(
    rng: np.random.Generator, inner: int, half: int, p: float, step: float
) -> tuple[object, ...]:
    offsets, spread_sq, centre = _patch(half)
    q = np.cumsum(rng.normal(scale=0.5 * step, size=(inner + 2, 2)), axis=0)
    cand = q[1:-1, :, None] + p * offsets.T[None]
    cand[:, :, centre] = q[1:-1]
    vals = rng.normal(size=(inner, len(offsets)))
    vals[rng.random(vals.shape) < 0.2] = -np.inf
    vals[rng.random(vals.shape) < 0.2] = 0.5
    gap = q[2:-1] - q[1:-2]
    partial = np.hypot(gap[:, 0], gap[:, 1]) + 2.0 * np.sqrt(2.0) * p > step * (1.0 - 1e-12)
    partial[rng.random(len(partial)) < 0.3] = False
    along = (gap @ offsets.T) * (2.0 * p)
    slack = step * step * (1.0 - 1e-12) - np.einsum("kc,kc->k", gap, gap)
    return (
        np.ascontiguousarray(cand[:, 0]),
        np.ascontiguousarray(cand[:, 1]),
        vals,
        np.ascontiguousarray(q[[0, -1]]),
        step * step,
        partial,
        along,
        slack,
        spread_sq * (p * p),
        centre,
    )


@pytest.mark.parametrize("inner", [1, 2, 5, 12])
def test_receding_tube_round_kernel_equals_the_twin(inner: int) -> None:
    rng = np.random.default_rng(100 + inner)
    finite = none = 0
    for half in (2, 4):
        for p in (0.02, 0.3, 1.0, 3.0):
            args = _receding_case(rng, inner, half, p, 1.0)
            picks = receding_tube_round(*args)  # type: ignore[arg-type]
            ref = _tube_round(*args)  # type: ignore[arg-type]
            np.testing.assert_array_equal(picks, ref)
            finite += int(picks[0] >= 0)
            none += int(picks[0] < 0)
    assert finite and none


@pytest.mark.parametrize("seed", range(4))
def test_tube_refine_many_and_receding_tube_are_the_same_with_and_without_kernels(
    seed: int,
) -> None:
    problem = problem_from_request(paper_request(seed, slots=5 + 3 * seed))
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, problem.slots + 1)[:, None]
    line = problem.start_m + t * (problem.end_m - problem.start_m)
    paths = np.stack([line, line + 0.3 * rng.normal(size=line.shape)])
    paths[:, [0, -1]] = line[[0, -1]]
    pure, compiled = both(tube_refine_many, problem, paths, 3.0, 6)
    assert not np.array_equal(np.asarray(pure)[0], line)  # the rounds moved the path
    np.testing.assert_array_equal(compiled, pure)

    users = problem.users_m[0]

    def values(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        d = (users[..., 0, None] - x) ** 2 + (users[..., 1, None] - y) ** 2
        return np.asarray(-np.log1p(d.max(axis=0)).sum(axis=0))

    pure, compiled = both(tube, values, line, problem.max_step_m, problem.max_step_m)
    assert not np.array_equal(np.asarray(pure), line)
    np.testing.assert_array_equal(compiled, pure)


def _problem_variants() -> Iterator[object]:
    base = paper_request(5, slots=7)
    yield problem_from_request(base)
    yield problem_from_request(paper_request(5, slots=7, min_rate=3.0))  # far points infeasible
    los = copy.deepcopy(base)
    los["channel"].update({"model": "probabilistic_los", "environment": "urban"})
    yield problem_from_request(los)
    churn = copy.deepcopy(base)
    for user in churn["groups"][1]["users"]:  # group 2 absent in slots 2 and 3
        user["track_m"] = [None if n in (1, 2) else user["position_m"] for n in range(7)]
        del user["position_m"]
    yield problem_from_request(churn)
    problem = problem_from_request(base)
    yield dataclasses.replace(
        problem, slot_altitudes_m=np.linspace(20.0, 40.0, problem.slots), users_m=problem.users_m
    )


def test_compiled_values_equal_values_at() -> None:
    rng = np.random.default_rng(11)
    offsets, _ = _patch_offsets()
    kinds = set()
    for problem in _problem_variants():
        assert isinstance(problem, Problem)
        rows = np.array([0, 1, 2, 4, 6])
        pts = rng.uniform(-150.0, 150.0, size=(len(rows), 1, 2)) + 3.0 * offsets[None]
        pts[0, :3] = problem.users_m[0, 0, 0]  # on a user: the nearest distance is zero
        got = _compiled_values(problem, rows, pts)
        ref = values_at(problem, rows, pts)
        np.testing.assert_array_equal(got, ref)
        kinds.add((bool(np.isinf(ref).any()), bool(np.isfinite(ref).any())))
    assert (True, True) in kinds  # -inf and finite values met


def test_worst_sq_distance_equals_the_model_and_propagates_nan() -> None:
    rng = np.random.default_rng(5)
    pts = rng.normal(scale=30.0, size=(4, 9, 2))
    users = rng.normal(scale=30.0, size=(4, 3, 6, 2))
    users[1, 2] = users[1, 2, :1]  # padded group: one user repeated
    got = worst_sq_distance(pts, users)
    np.testing.assert_array_equal(0.0**2 + got, worst_sq_range(pts, users[:, None], 0.0))
    users[2, 0, 3, 1] = np.nan
    got = worst_sq_distance(pts, users)
    assert np.isnan(got[2, :, 0]).all() and not np.isnan(got[2, :, 1:]).any()
    assert worst_sq_distance(np.zeros((0, 9, 2)), np.zeros((0, 3, 6, 2))).shape == (0, 9, 3)


@pytest.mark.parametrize("inner", [1, 3, 8])
def test_receding_tube_step_equals_the_twin_applied(inner: int) -> None:
    rng = np.random.default_rng(200 + inner)
    moved = kept = 0
    for half in (2, 4):
        offsets, spread_sq, centre = _patch(half)
        for p, dead in ((0.05, False), (0.4, False), (2.0, False), (0.4, True)):
            q = np.cumsum(rng.normal(scale=0.5, size=(inner + 2, 2)), axis=0)
            vals = rng.normal(size=(inner, len(offsets)))
            vals[rng.random(vals.shape) < 0.3] = -np.inf
            if dead:  # no candidate for the last point: no finite plan
                vals[-1] = -np.inf
            gap = q[2:-1] - q[1:-2]
            partial = rng.random(inner - 1) < 0.7
            along = np.ascontiguousarray((gap @ offsets.T) * (2.0 * p))
            slack = 1.0 - 1e-12 - np.einsum("kc,kc->k", gap, gap)
            spread = spread_sq * (p * p)
            args = (vals, 1.0, partial, along, slack, spread, centre)
            cand = _candidates(q, offsets, p, centre)
            picks = _tube_round(cand[:, 0], cand[:, 1], vals, q[[0, -1]], *args[1:])
            got = q.copy()
            found = receding_tube_step(got, offsets, p, *args)
            assert found == (picks[0] >= 0)
            if found:
                want = q.copy()
                want[1:-1] = cand[np.arange(inner), :, picks]
                np.testing.assert_array_equal(got, want)
                moved += int(not np.array_equal(got, q))
            else:
                np.testing.assert_array_equal(got, q)
                kept += 1
    assert moved and kept


@pytest.mark.parametrize("seed", range(6))
def test_receding_lattice_plan_and_tube_are_the_same_with_and_without_kernels(seed: int) -> None:
    problem = problem_from_request(paper_request(seed, slots=6, duration_s=12.0))
    users, present = problem.users_m[0], problem.present[0]
    score = slot_scorer_columns(problem.min_rate_bps_hz, problem.max_power_w)
    values = slot_values(users, present, problem.altitude_m, problem.gamma0, score)
    pts = np.vstack([users.reshape(-1, 2), problem.start_m, problem.end_m])
    box = np.concatenate([pts.min(axis=0), pts.max(axis=0)])
    step = problem.max_step_m
    ends = np.stack([problem.start_m, problem.end_m])
    for slots in (2, 3, 5, 6, 9):
        pure, compiled = both(_lattice_plan, values, ends, slots, step, box)
        if slots <= 4:  # the ends are 80 m apart: no lattice path in so few slots
            assert pure is None and compiled is None
            continue
        assert pure is not None and compiled is not None
        np.testing.assert_array_equal(compiled, pure)
        refined = both(tube, values, pure, step, step)
        assert not np.array_equal(np.asarray(refined[0]), pure)
        np.testing.assert_array_equal(refined[1], refined[0])
