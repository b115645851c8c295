"""The lean one-slot search (planner.online.slot_search) against the reference branch and bound."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from planner import _jit
from planner.certificate.bnb import Disks, Trees, maximise, polish
from planner.channel import ChannelModel
from planner.model import max_last_axis, normalised_gains
from planner.online.slot_search import (
    FINE_POLISH_TICKS,
    SlotRegion,
    _binding_disks,
    maximise_one,
    polish_one,
    slot_values,
)
from planner.power import slot_scorer, slot_scorer_columns

GAMMA0 = 1e6
SEARCH = {"rel_gap": 1e-4, "max_depth": 16, "initial_grid": 8, "split": 4}


@pytest.fixture
def numpy_twin() -> Iterator[None]:
    """The numpy path (the compiled kernels off): the one compared with the reference to the
    bit (the kernels are compared with it in test_slot_kernels.py)."""
    previous = _jit.set_enabled(False)
    yield
    _jit.set_enabled(previous)


@pytest.fixture(params=[False, True], ids=["numpy", "compiled"])
def either_path(request: pytest.FixtureRequest) -> Iterator[None]:
    """Both paths, where a property (not the bits) is tested."""
    if request.param and not _jit.AVAILABLE:
        pytest.skip("numba is not installed")
    previous = _jit.set_enabled(request.param)
    yield
    _jit.set_enabled(previous)


def _instance(rng: np.random.Generator, thin: bool = False) -> tuple[SlotRegion, np.ndarray]:
    groups, users = int(rng.integers(1, 6)), int(rng.integers(1, 8))
    positions = rng.uniform(-50, 50, (groups, users, 2))
    present = rng.uniform(size=groups) < 0.85
    present[int(rng.integers(groups))] = True
    rates = np.full(groups, 0.25) if rng.uniform() < 0.5 else rng.uniform(0.0, 0.5, groups)
    centres = np.array([rng.uniform(-40, 40, 2), rng.uniform(-40, 40, 2)])
    radii = np.array([rng.uniform(5, 30), rng.uniform(20, 100)])
    box = np.array([-50.0, -50.0, 50.0, 50.0])
    if thin:  # a lens between two nearly touching disks, as at a full-speed slot
        radii[1] = float(np.linalg.norm(centres[1] - centres[0])) - radii[0] + 0.05
        ends = np.vstack([centres - radii[:, None], centres + radii[:, None]])
        box = np.concatenate([ends[:2].max(axis=0), ends[2:].min(axis=0)])
    urban = ChannelModel("probabilistic_los", 9.61, 0.16, 1.0, 20.0)
    channel = urban if rng.uniform() < 0.2 else None
    region = SlotRegion(positions, present, 25.0, GAMMA0, centres, radii, box, channel=channel)
    return region, rates


def _reference(region: SlotRegion, rates: np.ndarray) -> tuple[Trees, Disks]:
    trees = Trees(
        region.users_m[None],
        region.present[None],
        region.box[None],
        region.altitude_m,
        region.gamma0,
        channel=region.channel,
    )
    return trees, Disks(np.zeros(1, dtype=np.intp), region.centres_m[None], region.radii_m[None])


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.usefixtures("numpy_twin")
def test_same_point_value_and_bound_as_the_reference_branch_and_bound(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(40):
        region, rates = _instance(rng)
        trees, disks = _reference(region, rates)
        ref = maximise(trees, disks, slot_scorer(rates, 2.0), **SEARCH)
        got = maximise_one(region, slot_scorer_columns(rates, 2.0), **SEARCH)
        assert got.value == ref.value[0] and got.upper == ref.upper[0]
        if not np.isfinite(ref.value[0]):
            assert np.all(np.isnan(got.point_m))
            continue
        assert np.array_equal(got.point_m, ref.point_m[0])
        ref_point, ref_value = polish(
            trees, disks, slot_scorer(rates, 2.0), ref.point_m, np.array([0.2]), iterations=6
        )
        point, value = polish_one(
            region, slot_scorer_columns(rates, 2.0), got.point_m, 0.2, iterations=6
        )
        assert np.array_equal(point, ref_point[0]) and value == ref_value[0]


def _dense_max(region: SlotRegion, rates: np.ndarray, n: int = 801) -> float:
    box = region.box
    xs, ys = np.linspace(box[0], box[2], n), np.linspace(box[1], box[3], n)
    pts = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    dist = np.linalg.norm(pts[:, None] - region.centres_m[None], axis=-1)
    pts = pts[np.all(dist <= region.radii_m, axis=1)]
    if not len(pts):
        return -np.inf
    gains = normalised_gains(
        pts, region.users_m[None], region.present[None], 25.0, GAMMA0, region.channel
    )
    return float(slot_scorer(rates, 2.0)(gains).max())


@pytest.mark.usefixtures("either_path")
def test_a_thin_lens_is_bounded_and_its_maximum_found() -> None:
    rng = np.random.default_rng(11)
    for _ in range(20):
        region, rates = _instance(rng, thin=True)
        got = maximise_one(region, slot_scorer_columns(rates, 2.0), **SEARCH)
        dense = _dense_max(region, rates)
        if not np.isfinite(dense):
            continue
        assert got.upper >= dense - 1e-12
        assert got.value >= got.upper - 1e-4 * abs(got.upper) - 1e-9
        assert np.all(np.linalg.norm(got.point_m - region.centres_m, axis=-1) <= region.radii_m)


def test_column_scorer_equals_the_row_scorer() -> None:
    rng = np.random.default_rng(3)
    for groups in range(1, 11):
        gains = rng.uniform(0.0, 5e3, (groups, 200))
        gains[:, :20] = 0.0 if groups > 1 else gains[:, :20]
        gains[rng.uniform(size=gains.shape) < 0.05] = 0.0
        for rates in (np.full(groups, 0.25), rng.uniform(0.0, 0.5, groups), np.zeros(groups)):
            expected = slot_scorer(rates, 2.0)(gains.T)
            assert np.array_equal(slot_scorer_columns(rates, 2.0)(gains), expected)


def test_only_disks_that_cannot_matter_are_dropped() -> None:
    box = np.array([-10.0, -10.0, 10.0, 10.0])
    users = np.zeros((1, 1, 2))
    centres = np.array([[0.0, 0.0], [50.0, 0.0], [0.0, 0.0]])

    def keep(radii: list[float], projects: bool = True) -> list[bool]:
        region = SlotRegion(users, np.ones(1, bool), 25.0, GAMMA0, centres, np.array(radii), box)
        return [bool(k) for k in _binding_disks(region, 0.0, projects)]

    # The box and the first disk's centre inside the second disk: it never binds.
    assert keep([5.0, 100.0, 20.0]) == [True, False, False]
    # The second disk cuts the box: kept; the third holds the first (which comes before it).
    assert keep([5.0, 45.0, 6.0]) == [True, True, False]
    # A disk held only by a later disk stays when the search projects (the order matters).
    assert keep([6.0, 45.0, 5.0]) == [True, True, True]
    assert keep([6.0, 45.0, 5.0], projects=False) == [False, True, True]


def test_folded_max_equals_numpy_max() -> None:
    rng = np.random.default_rng(5)
    for shape in [(7, 3, 1), (5, 2, 5), (4, 81, 3, 6), (3, 64), (2, 65), (3, 0, 4)]:
        values = rng.normal(size=shape)
        if values.size:
            values.flat[:: max(1, values.size // 5)] = np.nan
        np.testing.assert_array_equal(max_last_axis(values), values.max(axis=-1))


def test_grid_values_equal_the_values_at_the_grid_points_to_the_bit() -> None:
    rng = np.random.default_rng(8)
    for _ in range(30):
        region, rates = _instance(rng)
        values = slot_values(
            region.users_m,
            region.present,
            region.altitude_m,
            GAMMA0,
            slot_scorer_columns(rates, 2.0),
            region.channel,
        )
        rows, a, b = int(rng.integers(1, 5)), int(rng.integers(1, 12)), int(rng.integers(1, 12))
        xs, ys = rng.uniform(-60, 60, (rows, a)), rng.uniform(-60, 60, (rows, b))
        x = np.broadcast_to(xs[:, :, None], (rows, a, b)).ravel()
        y = np.broadcast_to(ys[:, None, :], (rows, a, b)).ravel()
        grid = values.grid(xs, ys)
        assert grid.shape == (rows, a, b)
        np.testing.assert_array_equal(grid.ravel(), values(x, y))


@pytest.mark.usefixtures("either_path")
def test_fine_polish_stays_in_the_region_and_never_worsens_the_start() -> None:
    rng = np.random.default_rng(21)
    better = 0
    for _ in range(60):
        region, rates = _instance(rng)
        score = slot_scorer_columns(rates, 2.0)
        found = maximise_one(region, score, **SEARCH)
        if not np.isfinite(found.value):
            continue
        zoom = 2e-3 * float(np.max(region.box[2:] - region.box[:2]))
        fine = {"iterations": 3, "ticks": FINE_POLISH_TICKS, "shrink": 0.25}
        point, value = polish_one(region, score, found.point_m, zoom, **fine)
        _, coarse = polish_one(region, score, found.point_m, zoom, iterations=6)
        assert value >= found.value and value <= found.upper
        assert np.all(np.linalg.norm(point - region.centres_m, axis=-1) <= region.radii_m)
        # The certified gap holds, and the fine stencil is as good as six halvings here.
        assert value >= found.upper - 1e-4 * abs(found.upper) - 1e-9
        assert value >= coarse - 1e-5 * abs(coarse)
        better += value > found.value
    assert better > 0
