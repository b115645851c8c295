"""A held slot (issue 23): zero power, the least move that keeps the end reachable."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from planner import InvalidProblem, OnlineConfig, decide, problem_from_request
from planner.online.hold import hold
from tests.planner.conftest import paper_request


def _config(**kw: object) -> tuple[OnlineConfig, list[np.ndarray]]:
    problem = problem_from_request(paper_request(0, slots=6, duration_s=12.0))
    users = [problem.users_m[0, g] for g in range(problem.n_groups)]
    return replace(OnlineConfig.from_problem(problem), **kw), users


def test_hold_stays_put_with_zero_power_when_the_end_stays_reachable() -> None:
    config, _ = _config()
    decision = hold(config, 1, config.start_m)
    assert np.array_equal(decision.breaking_point_m, config.start_m)
    assert not decision.power_w.any() and not decision.rates_bps_hz.any()
    assert decision.end_miss_m == 0.0


def test_hold_moves_towards_the_end_exactly_as_far_as_reachability_needs() -> None:
    config, users = _config()
    step, total = config.max_step_m, config.slots
    direction = (config.start_m - config.end_m) / np.linalg.norm(config.start_m - config.end_m)
    far = config.end_m + direction * step * (total - 2 + 0.5)  # half a step too far at slot 2
    decision = hold(config, 2, far)
    left = float(np.linalg.norm(decision.breaking_point_m - config.end_m))
    assert left <= step * (total - 2) * (1 + 1e-12)
    assert left == pytest.approx(step * (total - 2), rel=1e-9)
    # The next slot still has a feasible answer from the held point.
    after = decide(config, 3, decision.breaking_point_m, users)
    assert np.all(after.rates_bps_hz >= config.min_rate_bps_hz - 1e-12)


def test_hold_at_the_last_slot_flies_to_the_end_like_a_decision() -> None:
    config, _ = _config()
    near = config.end_m + np.array([0.5 * config.max_step_m, 0.0])
    decision = hold(config, config.slots, near)
    assert np.array_equal(decision.breaking_point_m, config.end_m)
    assert decision.end_miss_m == 0.0
    unreachable = hold(
        replace(config, reachability=False), config.slots, near + np.array([5e3, 0.0])
    )
    assert unreachable.end_miss_m > 0.0


def test_hold_without_reachability_never_moves() -> None:
    config, _ = _config(reachability=False)
    far = config.end_m + np.array([1e4, 0.0])
    assert np.array_equal(hold(config, 2, far).breaking_point_m, far)


def test_hold_is_refused_with_kinematics_and_out_of_range_slots() -> None:
    config, _ = _config()
    with pytest.raises(InvalidProblem, match="slot"):
        hold(config, 0, config.start_m)
    request = paper_request(0, slots=6, duration_s=12.0)
    request.pop("solver", None)
    request["uav"]["max_accel_mps2"] = 50.0
    kinematic = OnlineConfig.from_request(request)
    with pytest.raises(InvalidProblem) as refused:
        hold(kinematic, 1, kinematic.start_m)
    assert refused.value.field == "uav.max_accel_mps2"
