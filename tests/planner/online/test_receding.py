"""The receding-horizon decision without an airspace (planner.online.receding)."""

from __future__ import annotations

import numpy as np
import pytest

from planner import OnlineConfig, decide, problem_from_request
from planner.airspace.zones import geometry
from planner.lattice.dilation import disk_dilation
from planner.lattice.grid import disk_max
from planner.model import normalised_gains
from planner.online.receding import (
    _lattice_plan,
    lattice_receding_plan,
    receding_plan,
    tube,
)
from planner.online.receding_airspace import _gather, _partial_moves_max, session_lattice
from planner.online.slot_search import slot_values
from planner.power import slot_scorer, slot_scorer_columns
from tests.planner.conftest import paper_request


def _setting(seed: int, slots: int = 6, duration_s: float = 12.0, **kw):
    problem = problem_from_request(paper_request(seed, slots=slots, duration_s=duration_s, **kw))
    config = OnlineConfig.from_problem(problem, policy="receding")
    users, present = problem.users_m[0], problem.present[0]
    score = slot_scorer_columns(config.min_rate_bps_hz, config.max_power_w)
    values = slot_values(users, present, config.altitude_m, config.gamma0, score)
    pts = np.vstack([users.reshape(-1, 2), config.start_m, config.end_m])
    box = np.concatenate([pts.min(axis=0), pts.max(axis=0)])
    return config, users, present, values, box


def _plan_value(config: OnlineConfig, users, present, q: np.ndarray) -> float:
    gains = normalised_gains(q[1:-1], users[None], present[None], 25.0, config.gamma0)
    return float(slot_scorer(config.min_rate_bps_hz, config.max_power_w)(gains).sum())


def _assert_feasible(q: np.ndarray, start, end, step: float) -> None:
    assert np.array_equal(q[0], start) and np.array_equal(q[-1], end)
    assert np.all(np.linalg.norm(np.diff(q, axis=0), axis=1) <= step * (1 + 1e-12))


@pytest.mark.parametrize("seed", range(8))
def test_plans_are_feasible_and_the_tube_never_worsens_the_lattice_plan(seed: int) -> None:
    rng = np.random.default_rng(seed)
    config, users, present, values, box = _setting(seed, slots=int(rng.integers(4, 10)))
    step = config.max_step_m
    for _ in range(4):
        slots = int(rng.integers(3, config.slots + 1))
        # A start from which the end is reachable in the slots left (sometimes only just).
        direction = rng.normal(size=2)
        reach = slots * step * rng.uniform(0.3, 0.999)
        start = config.end_m + direction / np.linalg.norm(direction) * reach
        lattice = _lattice_plan(values, np.stack([start, config.end_m]), slots, step, box)
        plan = receding_plan(values, start, config.end_m, slots, step, box)
        assert (lattice is None) == (plan is None)
        if lattice is None:
            continue
        _assert_feasible(lattice, start, config.end_m, step)
        _assert_feasible(plan, start, config.end_m, step)
        assert _plan_value(config, users, present, plan) >= _plan_value(
            config, users, present, lattice
        )


def test_tube_keeps_a_plan_that_flies_at_full_speed_feasible() -> None:
    config, users, present, values, _ = _setting(2)
    step = config.max_step_m
    line = config.end_m + np.array([-3 * step, 0.0]) * np.linspace(1.0, 0.0, 4)[:, None]
    refined = tube(values, line, step, step)
    _assert_feasible(refined, line[0], line[-1], step)
    assert _plan_value(config, users, present, refined) >= _plan_value(config, users, present, line)


def test_one_slot_before_the_end_receding_decides_as_greedy() -> None:
    config, users, _, _, _ = _setting(4)
    previous = config.end_m + np.array([-15.0, 6.0])
    n = config.slots - 1
    greedy = OnlineConfig.from_problem(
        problem_from_request(paper_request(4, slots=6, duration_s=12.0))
    )
    group_users = list(users)
    receding_point = decide(config, n, previous, group_users).breaking_point_m
    greedy_point = decide(greedy, n, previous, group_users).breaking_point_m
    assert np.array_equal(receding_point, greedy_point)


ZONES = {
    "boundary_m": [[-60, -50], [60, -50], [60, 50], [-60, 50]],
    "no_fly": [
        {"name": "a", "center_m": [-20.0, 1.0], "radius_m": 6.0},
        {"name": "b", "polygon_m": [[-5, -6], [6, -5], [5, 6], [-4, 5]]},
        {"name": "c", "center_m": [21.0, -2.0], "radius_m": 5.0},
    ],
    "margin_m": 1.0,
}


def _zoned_lattice(seed: int):
    request = paper_request(seed, slots=6, duration_s=12.0)
    request["airspace"] = ZONES
    config = OnlineConfig.from_problem(problem_from_request(request), policy="receding")
    step = config.max_step_m
    start, end = tuple(config.start_m.tolist()), tuple(config.end_m.tolist())
    return config, session_lattice(config.airspace, step, start, end, config.slots * step, 8.0)


def test_session_lattice_moves_are_the_airspace_segment_tests() -> None:
    config, lat = _zoned_lattice(0)
    geom = geometry(config.airspace, config.max_step_m)
    rng = np.random.default_rng(0)
    nx, ny = lat.usable.shape
    for _ in range(400):
        o = int(rng.integers(len(lat.offsets)))
        i, j = int(rng.integers(nx)), int(rng.integers(ny))
        si, sj = i - int(lat.offsets[o, 0]), j - int(lat.offsets[o, 1])
        if not (0 <= si < nx and 0 <= sj < ny and lat.usable[i, j] and lat.usable[si, sj]):
            assert not lat.ok[o, i, j]
            continue
        a = np.array([[lat.xs[si], lat.ys[sj]]])
        b = np.array([[lat.xs[i], lat.ys[j]]])
        assert lat.ok[o, i, j] == geom.segments_allowed(a, b)[0]


def test_partial_moves_by_the_move_table_equal_the_move_by_move_gather() -> None:
    _, lat = _zoned_lattice(1)
    nx, ny = lat.usable.shape
    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(20):
        i0, j0 = int(rng.integers(nx // 2)), int(rng.integers(ny // 2))
        i1, j1 = int(rng.integers(i0 + 1, nx + 1)), int(rng.integers(j0 + 1, ny + 1))
        carried = rng.normal(size=(i1 - i0, j1 - j0))
        carried[rng.random(carried.shape) < 0.3] = -np.inf
        partial = lat.usable[i0:i1, j0:j1] & ~lat.all_ok[i0:i1, j0:j1]
        pi, pj = np.nonzero(partial)
        ok = lat.ok[:, i0:i1, j0:j1]
        expected = _gather(carried, lat.offsets, ok, pi, pj).max(axis=0)
        got = _partial_moves_max(lat, carried, i0, j0, pi, pj)
        np.testing.assert_array_equal(got, expected)
        checked += len(pi)
    assert checked > 100


@pytest.mark.parametrize("seed", range(4))
def test_receding_with_zones_flies_allowed_plans_to_the_end(seed: int) -> None:
    request = paper_request(seed, slots=6, duration_s=12.0)
    request["airspace"] = ZONES
    problem = problem_from_request(request)
    config = OnlineConfig.from_problem(problem, policy="receding")
    geom = geometry(config.airspace, config.max_step_m)
    users_m, present = problem.users_m[0], problem.present[0]
    q = config.start_m
    for n in range(1, config.slots + 1):
        if n < config.slots:
            plan = lattice_receding_plan(config, n, q, users_m, present)
            if plan is not None:
                _assert_feasible(plan, q, config.end_m, config.max_step_m)
                assert geom.path_allowed(plan)
        q = decide(config, n, q, list(users_m)).breaking_point_m
    assert np.array_equal(q, config.end_m)


def test_staircase_dilation_equals_the_disk_maximum_filter() -> None:
    rng = np.random.default_rng(0)
    # 7.05 and 1.5: staircases with a corner of width 0 (a single column).
    for reach in [0.5, 1.0, 1.5, 2.999999, 3.0, 4.4, 7.05, 8.0 * (1 - 1e-9), 8.0, 8.5, 12.3]:
        for shape in [(40, 32), (5, 7), (1, 9), (30, 3), (2, 2), (17, 64)]:
            values = rng.normal(size=shape)
            values[rng.uniform(size=shape) < 0.3] = -np.inf
            assert np.array_equal(disk_dilation(values, reach), disk_max(values, reach))
