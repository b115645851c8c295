"""The compiled one-slot search (planner._slot_kernels) against its numpy twin."""

from __future__ import annotations

from contextlib import nullcontext

import numpy as np
import pytest

from planner import _jit
from planner._slot_kernels import (
    _value,
    binding_disks,
    grid_parts,
    maximise_kernel,
    polish_kernel,
    scorer_parts,
)
from planner.channel import ChannelModel
from planner.online.config import POLICIES, OnlineConfig
from planner.online.decision import decide, greedy_path
from planner.online.slot_search import (
    FINE_POLISH_TICKS,
    SlotOptimum,
    SlotRegion,
    _binding_disks,
    _compiled,
    maximise_one,
    polish_one,
    slot_values,
)
from planner.power import QOS_MARGIN_BPS_HZ, slot_scorer, slot_scorer_columns
from planner.problem import problem_from_request
from planner.warmup import example_request, warm_up

pytestmark = pytest.mark.skipif(not _jit.AVAILABLE, reason="numba is not installed")

GAMMA0 = 1e6
SEARCH = {"rel_gap": 1e-4, "max_depth": 16, "initial_grid": 8, "split": 4}
FINE = {"iterations": 3, "ticks": FINE_POLISH_TICKS, "shrink": 0.25}


jit = _jit.switched


def _instance(rng: np.random.Generator, kind: int) -> tuple[SlotRegion, np.ndarray]:
    """Free-space regions: random, thin lenses, one group or user, absent groups, no disk."""
    groups = 1 if kind == 1 else int(rng.integers(1, 7))
    users = 1 if kind == 2 else int(rng.integers(1, 8))
    positions = rng.uniform(-50, 50, (groups, users, 2))
    present = rng.uniform(size=groups) < (0.6 if kind == 3 else 0.9)
    present[int(rng.integers(groups))] = True
    rates = rng.uniform(0, 0.6, groups)
    if rng.uniform() < 0.5:
        rates = np.full(groups, rng.choice([0.0, 0.25, 1.0]))
    centres = np.array([rng.uniform(-40, 40, 2), rng.uniform(-40, 40, 2)])
    radii = np.array([rng.uniform(5, 30), rng.uniform(20, 100)])
    box = np.array([-50.0, -50.0, 50.0, 50.0])
    if kind == 4:  # a lens between two nearly touching disks
        radii[1] = float(np.linalg.norm(centres[1] - centres[0])) - radii[0] + 0.05
        ends = np.vstack([centres - radii[:, None], centres + radii[:, None]])
        box = np.concatenate([ends[:2].max(axis=0), ends[2:].min(axis=0)])
    if kind == 5:  # no disk at all: the box alone
        centres, radii = np.zeros((0, 2)), np.zeros(0)
    if kind == 6:  # a disk of infinite radius (never binds) beside a finite one
        radii[1] = np.inf
    region = SlotRegion(positions, present, 25.0, GAMMA0, centres, radii, box)
    return region, rates


def _both(region: SlotRegion, rates: np.ndarray) -> list[tuple[SlotOptimum, np.ndarray, float]]:
    out = []
    for on in (False, True):
        with jit(on):
            score = slot_scorer_columns(rates, 2.0)
            found = maximise_one(region, score, **SEARCH)
            start = found.point_m if np.isfinite(found.value) else region.centres_m[0]
            point, value = polish_one(region, score, start, 0.2, **FINE)
        out.append((found, point, value))
    return out


def _close(a: float, b: float) -> bool:
    if not (np.isfinite(a) and np.isfinite(b)):
        return a == b
    return abs(a - b) <= 1e-13 * max(1.0, abs(a))


@pytest.mark.parametrize("kind", range(7))
def test_compiled_search_and_polish_equal_the_numpy_twin(kind: int) -> None:
    rng = np.random.default_rng(100 + kind)
    same_points = 0
    cases = 80
    for _ in range(cases):
        region, rates = _instance(rng, kind)
        (ref, ref_point, ref_value), (got, point, value) = _both(region, rates)
        # The values differ at most by numpy's SIMD log2 against the C library's (an ulp).
        assert _close(got.value, ref.value) and _close(got.upper, ref.upper)
        assert _close(value, ref_value)
        if not np.isfinite(ref.value):
            assert np.all(np.isnan(got.point_m)) and np.all(np.isnan(ref.point_m))
        same_points += np.array_equal(got.point_m, ref.point_m, equal_nan=True) and np.array_equal(
            point, ref_point
        )
    # An ulp can reorder two near-equal candidates; it almost never does.
    assert same_points >= cases - 2


def test_an_infeasible_region_gives_no_point_either_way() -> None:
    rng = np.random.default_rng(7)
    region, _ = _instance(rng, 0)
    rates = np.full(len(region.present), 40.0)  # far beyond what 2 W can carry
    (ref, _, ref_value), (got, _, value) = _both(region, rates)
    assert ref.value == got.value == -np.inf and ref.upper == got.upper == -np.inf
    assert np.all(np.isnan(got.point_m)) and value == ref_value == -np.inf


def test_a_box_shrunk_to_a_point_is_searched_alike() -> None:
    users = np.array([[[3.0, 4.0], [-1.0, 2.0]]])
    region = SlotRegion(
        users, np.ones(1, bool), 25.0, GAMMA0, np.zeros((1, 2)), np.array([10.0]), np.zeros(4)
    )
    (ref, _, _), (got, _, _) = _both(region, np.array([0.25]))
    assert np.isfinite(got.value) and got.value == ref.value
    assert np.array_equal(got.point_m, ref.point_m)


def test_the_compiled_value_equals_the_numpy_scorer() -> None:
    rng = np.random.default_rng(3)
    ulps = total = 0
    for groups in range(1, 10):
        gains = rng.uniform(0.0, 5e3, (300, groups))
        gains[rng.uniform(size=gains.shape) < 0.1] = 0.0
        gains[:5] = 0.0
        gains[5:10] = gains[5:10, :1]  # ties
        gains[10, 0] = np.inf
        for rates in (np.full(groups, 0.25), rng.uniform(0.0, 0.5, groups), np.zeros(groups)):
            expected = slot_scorer(rates, 2.0)(gains)
            scorer = slot_scorer_columns(rates, 2.0)
            assert np.array_equal(scorer(np.ascontiguousarray(gains.T)), expected)
            uniform = bool(np.all(rates == rates[0]))
            rate = float(rates[0]) + QOS_MARGIN_BPS_HZ if uniform and rates[0] > 0 else 0.0
            constants = np.array(
                [uniform, rate, 2.0 ** (-rate), 2.0**rate - 1.0, 2.0, QOS_MARGIN_BPS_HZ]
            )
            scratch = np.empty(groups)
            got = np.array([_value(r.copy(), scratch, rates, constants) for r in gains])
            np.testing.assert_array_equal(np.isfinite(got), np.isfinite(expected))
            np.testing.assert_allclose(got, expected, rtol=1e-14, atol=0.0)
            ulps += int(np.count_nonzero(got != expected))
            total += got.size
    assert ulps <= total // 20  # log2 and exp2 round alike on most arguments


def test_the_kernels_are_taken_only_where_they_apply() -> None:
    rng = np.random.default_rng(1)
    region, rates = _instance(rng, 0)
    score = slot_scorer_columns(rates, 2.0)
    with jit(True):
        assert _compiled(region, score) is not None
        assert _compiled(region, slot_scorer(rates, 2.0)) is None  # a plain callable
        urban = ChannelModel("probabilistic_los", 9.61, 0.16, 1.0, 20.0)
        assert _compiled(region.__class__(**{**region.__dict__, "channel": urban}), score) is None
        assert _compiled(region, slot_scorer_columns(np.append(rates, 0.1), 2.0)) is None
    with jit(False):
        assert _compiled(region, score) is None


def test_the_warm_up_compiles_the_signatures_that_plans_and_decisions_use() -> None:
    with jit(True), _jit.native_switched(False) if _jit.NATIVE else nullcontext():
        warm_up()  # the numba path (the C extension's kernels have no signatures to make)
        kernels = (maximise_kernel, polish_kernel, grid_parts, scorer_parts)
        compiled = [list(_jit.compiled(k).signatures) for k in kernels]
        assert all(len(s) == 1 for s in compiled), [[str(x) for x in s] for s in compiled]
        request = example_request()
        request["groups"][0]["min_rate_bps_hz"] = 0.1  # unequal rates: the general value
        problem = problem_from_request(request)
        assert greedy_path(problem) is not None
        for policy in POLICIES:
            config = OnlineConfig.from_problem(problem, policy=policy)
            decide(config, 1, config.start_m, list(problem.users_m[0]))
        # Read-only inputs (np.frombuffer's rates, a frozen problem's arrays) are copied.
        region, rates = _instance(np.random.default_rng(2), 0)
        for array in (region.users_m, region.present, region.centres_m, region.box):
            array.flags.writeable = False
        frozen = np.frombuffer(rates.tobytes(), dtype=np.float64)
        found = maximise_one(region, slot_scorer_columns(frozen, 2.0), **SEARCH)
        polish_one(region, slot_scorer_columns(frozen, 2.0), found.point_m, 0.2, **FINE)
        assert [list(_jit.compiled(k).signatures) for k in kernels] == compiled


def test_the_compiled_binding_disks_are_the_python_ones() -> None:
    rng = np.random.default_rng(12)
    dropped = 0
    for case in range(400):
        count = int(rng.integers(0, 5))
        centres = rng.uniform(-30, 30, (count, 2))
        radii = rng.uniform(1, 120, count)
        if case % 7 == 0 and count:
            radii[0] = np.inf
        if case % 5 == 0 and count > 1:  # a disk just holding another, at the margin
            gap = float(np.hypot(*(centres[1] - centres[0])))
            radii[1] = (gap + radii[0]) / (1.0 - 1e-9) * (1.0 + rng.choice([-1e-15, 0.0, 1e-12]))
        lo = rng.uniform(-20, 0, 2)
        box = np.concatenate([lo, lo + rng.uniform(0, 20, 2)])
        grow = float(rng.choice([0.0, 0.5]))
        users = np.zeros((1, 1, 2))
        region = SlotRegion(users, np.ones(1, bool), 25.0, GAMMA0, centres, radii, box)
        for projects in (True, False):
            keep = _binding_disks(region, grow, projects)
            got = binding_disks(centres, radii, box, grow, projects)
            expected = np.vstack([centres[keep].T, radii[keep][None]])
            np.testing.assert_array_equal(got, expected)
            dropped += count - int(keep.sum())
    assert dropped > 100


def test_compiled_grid_values_equal_the_numpy_twin_to_the_bit() -> None:
    rng = np.random.default_rng(31)
    compared = 0
    for case in range(120):
        region, rates = _instance(rng, case % 4)
        rates = np.full(len(rates), rates[0])  # the kernel's case: equal minimum rates
        if case % 9 == 0:
            rates[:] = 40.0  # nowhere feasible
        rows, a, b = int(rng.integers(1, 5)), int(rng.integers(1, 12)), int(rng.integers(1, 12))
        xs, ys = rng.uniform(-60, 60, (rows, a)), rng.uniform(-60, 60, (rows, b))
        grids = []
        for on in (False, True):
            with jit(on):
                values = slot_values(
                    region.users_m, region.present, 25.0, GAMMA0, slot_scorer_columns(rates, 2.0)
                )
                assert (values._kernel is not None) == on
                grids.append(values.grid(xs, ys))
        np.testing.assert_array_equal(grids[1], grids[0])
        compared += grids[0].size
    assert compared > 1000
    # An empty axis gives an empty grid either way.
    for on in (False, True):
        with jit(on):
            score = slot_scorer_columns(rates, 2.0)
            values = slot_values(region.users_m, region.present, 25.0, GAMMA0, score)
            assert values.grid(np.zeros((2, 0)), np.zeros((2, 3))).shape == (2, 0, 3)


def test_compiled_equal_rate_scorer_equals_the_numpy_twin_to_the_bit() -> None:
    rng = np.random.default_rng(41)
    compared = 0
    for groups in range(1, 10):
        for shape in [(0,), (1,), (7, 33), (2, 3, 5)]:
            gains = rng.uniform(0.0, 5e3, (*shape, groups))
            flat = gains.reshape(-1, groups)
            flat[rng.uniform(size=flat.shape) < 0.15] = 0.0
            if len(flat) > 4:
                flat[0] = 0.0  # nobody anywhere
                flat[1] = flat[1, :1]  # ties
                flat[2, 0] = np.inf
                flat[3] *= 1e-6  # far: infeasible at the higher rate
            for rate in (0.0, 0.25, 2.0):
                rates = np.full(groups, rate)
                with jit(False), np.errstate(invalid="ignore"):  # inf * 0 at the inf gain
                    expected = slot_scorer(rates, 2.0)(gains)
                with jit(True):
                    got = slot_scorer(rates, 2.0)(gains)
                    frozen = gains.copy()
                    frozen.flags.writeable = False
                    again = slot_scorer(rates, 2.0)(frozen[..., ::1])
                assert got.shape == expected.shape == shape
                np.testing.assert_array_equal(got, expected)
                np.testing.assert_array_equal(again, expected)
                compared += got.size
    assert compared > 5000
