"""The certificates' compiled kernels (planner.certificate._kernels) against their numpy twins.

Every comparison is to the bit: the kernels do the twins' arithmetic in the same
order, so the bounds ``global`` reports do not depend on whether numba runs.
"""

from __future__ import annotations

import copy
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner import _jit, plan, problem_from_request
from planner.certificate import _kernels as _cert_kernels
from planner.certificate import bnb
from planner.certificate.bnb import Trees, _gains, cell_gain_bound, free_space_gains, maximise
from planner.certificate.bounds import _lens_problems, upper_bound
from planner.certificate.certify import best_within, certified_bound, path_upper_bound
from planner.channel import ChannelModel
from planner.power import min_total_power, slot_scorer
from tests.planner.conftest import both, paper_request

pytestmark = pytest.mark.skipif(not _jit.AVAILABLE, reason="numba is not installed")


jit = _jit.switched


def _trees(rng: np.random.Generator, k: int, g: int, u: int) -> Trees:
    users = rng.uniform(-50, 50, size=(k, g, u, 2))
    present = rng.uniform(size=(k, g)) < 0.8
    return Trees(users, present, np.zeros((k, 4)), float(rng.uniform(10, 100)), 1e6)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    cells=st.integers(0, 40),
    trees=st.integers(1, 4),
    groups=st.integers(1, 5),
    users=st.integers(1, 6),
    probes=st.booleans(),
)
def test_gain_bounds_equal_cell_gain_bound_and_gains(
    seed: int, cells: int, trees: int, groups: int, users: int, probes: bool
) -> None:
    rng = np.random.default_rng(seed)
    t = _trees(rng, trees, groups, users)
    centre = rng.uniform(-60, 60, size=(cells, 2))
    half = rng.uniform(0, 20, size=(cells, 2))
    half[rng.uniform(size=(cells, 2)) < 0.2] = 0.0  # degenerate cells: points
    centre[: cells // 4] = t.users_m[0, 0, 0]  # cells over a user: distance 0
    rows = rng.integers(0, trees, size=cells).astype(np.intp)
    probe = rng.uniform(-60, 60, size=(cells, 2)) if probes else None
    with jit(True):
        got = free_space_gains(t, centre, half, probe, rows)
    assert got is not None
    want = cell_gain_bound(centre, half, t.users_m[rows], t.present[rows], t)
    if probe is not None:
        want = np.concatenate([want, _gains(probe, t.users_m[rows], t.present[rows], t)])
    assert got.shape == want.shape
    np.testing.assert_array_equal(got, want)


def test_gain_bounds_decline_what_they_do_not_cover() -> None:
    t = _trees(np.random.default_rng(0), 1, 2, 3)
    args = (np.zeros((1, 2)), np.ones((1, 2)), None, np.zeros(1, np.intp))
    los = Trees(t.users_m, t.present, t.box, 25.0, 1e6, channel=ChannelModel("probabilistic_los"))
    ranged = Trees(t.users_m, t.present, t.box, 25.0, 1e6, altitude_range_m=(20.0, 40.0))
    with jit(True):
        assert free_space_gains(los, *args) is None
        assert free_space_gains(ranged, *args) is None
        assert free_space_gains(t, *args) is not None
    with jit(False):
        assert free_space_gains(t, *args) is None


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    n_src=st.integers(0, 200),
    n_dst=st.integers(0, 120),
    reach_cells=st.floats(0.0, 12.0),
    specials=st.booleans(),
)
def test_best_within_kernel_equals_the_twin(
    seed: int, n_src: int, n_dst: int, reach_cells: float, specials: bool
) -> None:
    rng = np.random.default_rng(seed)
    half = float(rng.uniform(0.1, 2.0))
    src = rng.uniform(-20, 20, size=(n_src, 2))
    dst = rng.uniform(-20, 20, size=(n_dst, 2))
    value = np.round(rng.normal(size=n_src), 1)  # ties on purpose
    if specials:  # -inf (unreachable), +inf and NaN (never a source, as in the twin)
        for special, share in ((-np.inf, 0.3), (np.inf, 0.05), (np.nan, 0.05)):
            value[rng.uniform(size=n_src) < share] = special
    reach = reach_cells * 2.0 * half
    twin, compiled = both(best_within, src, value, dst, half, reach)
    assert compiled.shape == (n_dst,)
    np.testing.assert_array_equal(compiled, twin)


def test_best_within_kernel_single_and_empty() -> None:
    one = np.array([[0.0, 0.0]])
    far = np.array([[10.0, 0.0]])
    assert _cert_kernels.best_within(one, np.array([2.5]), one, 0.5, 0.0)[0] == 2.5
    assert _cert_kernels.best_within(one, np.array([2.5]), far, 0.5, 1.0)[0] == -np.inf
    assert _cert_kernels.best_within(one, np.array([2.5]), far, 0.5, 9.0)[0] == 2.5
    assert _cert_kernels.best_within(one[:0], np.empty(0), far, 0.5, 9.0)[0] == -np.inf
    assert _cert_kernels.best_within(one, np.array([1.0]), far[:0], 0.5, 9.0).shape == (0,)


def _state(rng: np.random.Generator, n_problems: int) -> bnb._Search:
    state = bnb._Search(n_problems, 1e-4, 1e-9)
    n = n_problems
    state.lower[:] = np.where(rng.uniform(size=n) < 0.3, -np.inf, rng.normal(size=n))
    state.dropped[:] = np.where(rng.uniform(size=n) < 0.5, -np.inf, rng.normal(size=n))
    state.open[:] = rng.uniform(size=n) < 0.8
    return state


@settings(max_examples=80, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    cells=st.integers(1, 60),  # maximise stops before its cells run out (the twin needs one)
    problems=st.integers(1, 8),
    disks=st.integers(1, 3),
    common=st.booleans(),
)
def test_shared_step_kernel_equals_the_twin(
    seed: int, cells: int, problems: int, disks: int, common: bool
) -> None:
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-10, 10, size=(1 if common else problems, disks, 2))
    lens = bnb._SharedDisks(
        bnb.Disks(
            tree=np.zeros(problems, np.intp),
            centres=np.broadcast_to(centres, (problems, disks, 2)).copy(),
            radii=rng.uniform(0, 15, size=(problems, disks)),
        ),
        common=common,
    )
    centre = rng.uniform(-12, 12, size=(cells, 2))
    half = rng.uniform(0, 3, size=(cells, 2))
    upper = np.round(rng.normal(size=cells), 1)
    value = np.minimum(upper, np.round(rng.normal(size=cells), 1))
    value[rng.uniform(size=cells) < 0.2] = -np.inf
    upper[rng.uniform(size=cells) < 0.1] = -np.inf
    if seed % 4 == 0:  # NaN as numpy treats it: the largest in argmax, propagated by maximum
        value[rng.uniform(size=cells) < 0.1] = np.nan
        upper[rng.uniform(size=cells) < 0.05] = np.nan
    twin = _state(rng, problems)
    compiled = copy.deepcopy(twin)
    keep_twin = bnb._shared_step(twin, lens, centre, half, upper, value)
    keep = _cert_kernels.shared_step(
        centre, half, upper, value, lens.centres_c, lens.radii_sq_c,
        compiled.lower, compiled.best, compiled.dropped, compiled.remaining, compiled.open,
        compiled.rel_gap, compiled.abs_gap,
    )  # fmt: skip
    np.testing.assert_array_equal(keep, keep_twin)
    for name in ("lower", "best", "dropped", "remaining", "open"):
        np.testing.assert_array_equal(getattr(compiled, name), getattr(twin, name), err_msg=name)


def test_shared_step_kernel_without_cells_closes_every_problem() -> None:
    state = _state(np.random.default_rng(1), 4)
    dropped, was_open = state.dropped.copy(), state.open.copy()
    assert was_open.any()
    keep = _cert_kernels.shared_step(
        np.empty((0, 2)), np.empty((0, 2)), np.empty(0), np.empty(0),
        np.zeros((1, 2, 2)), np.ones((4, 2)),
        state.lower, state.best, state.dropped, state.remaining, state.open, 1e-4, 1e-9,
    )  # fmt: skip
    assert keep.shape == (0,)
    assert not state.open.any()
    np.testing.assert_array_equal(state.dropped, dropped)
    assert np.all(state.remaining[was_open] == -np.inf)


def _requests() -> Iterator[dict[str, Any]]:
    for seed in range(4):
        yield paper_request(seed)
        yield paper_request(seed, users=10, groups=2 + seed % 3)
    moving = paper_request(7, slots=5)
    rng = np.random.default_rng(7)
    for group in moving["groups"]:
        for u, user in enumerate(group["users"]):
            p = np.array(user.pop("position_m"))
            track = [list(p + d) for d in rng.normal(scale=3.0, size=(5, 2)).cumsum(axis=0)]
            if u == 0:
                track[2] = None
            user["track_m"] = track
    yield moving
    los = paper_request(8)
    los["channel"].update(model="probabilistic_los", environment="urban")
    yield los
    uneven = paper_request(9)
    uneven["groups"][0]["min_rate_bps_hz"] = 0.6
    yield uneven


@pytest.mark.parametrize("index", range(11))
def test_bounds_are_the_same_bits_with_and_without_kernels(index: int) -> None:
    request = list(_requests())[index]
    problem = problem_from_request(request)
    per_slot = both(upper_bound, problem)
    assert per_slot[0] == per_slot[1]
    total = plan(problem).total_rate_bps_hz
    for kwargs in (
        {"max_levels": 3},  # no plan: nothing pruned
        {"lower_bps_hz": total},  # as certified_bound calls it
        {"lower_bps_hz": total * (1 - 4e-3), "max_levels": 3},  # a worse plan: less pruned
    ):
        twin, compiled = both(path_upper_bound, problem, **kwargs)
        assert np.isfinite(twin) and compiled == twin, kwargs
    twin, compiled = both(certified_bound, problem, total)
    assert compiled == twin


@pytest.mark.parametrize("seed", range(3))
def test_maximise_is_the_same_bits_with_and_without_kernels(seed: int) -> None:
    request = paper_request(seed, slots=8)
    problem = problem_from_request(request)
    trees, disks = _lens_problems(problem)
    # The paired layout too: one tree per slot (what moving users get).
    paired = Trees(
        np.repeat(trees.users_m, problem.slots, 0),
        np.repeat(trees.present, problem.slots, 0),
        np.repeat(trees.box, problem.slots, 0),
        trees.altitude_m,
        trees.gamma0,
    )
    paired_disks = bnb.Disks(np.arange(problem.slots), disks.centres, disks.radii)
    rates, budget = problem.min_rate_bps_hz, problem.max_power_w
    for score in (slot_scorer(rates, budget), lambda a: budget - min_total_power(a, rates)):
        for t, d in ((trees, disks), (paired, paired_disks)):
            twin, compiled = both(maximise, t, d, score, max_cells=512)
            assert np.isfinite(twin.upper).all()
            for name in ("point_m", "value", "upper"):
                np.testing.assert_array_equal(getattr(compiled, name), getattr(twin, name))
