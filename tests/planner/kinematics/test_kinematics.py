"""Issue 21: kinematics in every planner, checked by tests/utils/kinematics_check.py."""

from __future__ import annotations

import copy
import itertools
from typing import Any

import numpy as np
import pytest

from planner.errors import InvalidProblem, KinematicsInfeasible
from planner.online.config import OnlineConfig
from planner.online.decision import OnlinePlanner, decide
from planner.plan import plan_request
from tests.planner.conftest import paper_request
from tests.utils.kinematics_check import check_clearance, check_trajectory, joined_segments

NEW_KEYS = {"velocities_mps", "trajectory", "path_rates_bps_hz", "path_total_rate_bps_hz"}


def _kin_request(method: str, jerk: float | None = None, **uav: Any) -> dict[str, Any]:
    r = paper_request(1, slots=8, duration_s=16.0, method=method)
    r["uav"]["max_accel_mps2"] = 2.5
    if jerk is not None:
        r["uav"]["max_jerk_mps3"] = jerk
    r["uav"].update(uav)
    return r


def _check_result(request: dict[str, Any], result: dict[str, Any]) -> None:
    uav = request["uav"]
    tau = request["horizon"]["duration_s"] / request["horizon"]["slots"]
    check_trajectory(
        result["trajectory"],
        result["breaking_points_m"],
        result["velocities_mps"],
        tau,
        uav["max_speed_mps"],
        uav["max_accel_mps2"],
        uav.get("max_jerk_mps3"),
        uav.get("start_velocity_mps", [0.0, 0.0]),
        uav.get("end_velocity_mps", [0.0, 0.0]),
    )
    n, g = request["horizon"]["slots"], len(request["groups"])
    path = np.asarray(result["path_rates_bps_hz"])
    assert path.shape == (n, g)
    assert result["path_total_rate_bps_hz"] == pytest.approx(path.sum())
    rates = np.asarray(result["rates_bps_hz"])
    assert rates.min() >= request["groups"][0]["min_rate_bps_hz"] - 1e-9
    if result["upper_bound_bps_hz"] is not None:  # the velocity-only bound stays a bound
        assert result["upper_bound_bps_hz"] >= result["total_rate_bps_hz"] - 1e-9


@pytest.mark.parametrize("method", ["global", "asm"])
@pytest.mark.parametrize("jerk", [None, 5.0])
def test_every_offline_method_plans_a_checked_trajectory(method: str, jerk: float | None) -> None:
    request = _kin_request(method, jerk)
    result = plan_request(copy.deepcopy(request))
    assert set(result) >= NEW_KEYS
    _check_result(request, result)
    plain = plan_request(paper_request(1, slots=8, duration_s=16.0, method=method))
    # kinematics only restrict: the breaking-point total cannot beat the velocity-only plan
    # by more than its refinement tolerance
    assert result["total_rate_bps_hz"] <= plain["total_rate_bps_hz"] * (1 + 1e-6)


def test_start_and_free_end_velocity_hold() -> None:
    request = _kin_request("asm", start_velocity_mps=[5.0, 0.0], end_velocity_mps=None)
    result = plan_request(copy.deepcopy(request))
    _check_result(request, result)
    assert result["velocities_mps"][0] == [5.0, 0.0]


def test_without_kinematics_no_new_key_and_the_same_result() -> None:
    request = paper_request(1, slots=8, duration_s=16.0, method="asm")
    first = plan_request(copy.deepcopy(request))
    assert not NEW_KEYS & set(first)
    second = plan_request(copy.deepcopy(request))
    first.pop("solve_time_s"), second.pop("solve_time_s")
    assert first == second


@pytest.mark.parametrize(
    ("uav", "field"),
    [
        ({"max_accel_mps2": -1.0}, "uav.max_accel_mps2"),
        ({"max_accel_mps2": "fast"}, "uav.max_accel_mps2"),
        ({"max_accel_mps2": 2.5, "max_jerk_mps3": 0.0}, "uav.max_jerk_mps3"),
        ({"max_jerk_mps3": 5.0}, "uav.max_jerk_mps3"),
        ({"start_velocity_mps": [1.0, 0.0]}, "uav.start_velocity_mps"),
        ({"max_accel_mps2": 2.5, "start_velocity_mps": [1.0]}, "uav.start_velocity_mps"),
        ({"max_accel_mps2": 2.5, "end_velocity_mps": [1.0, "x"]}, "uav.end_velocity_mps[1]"),
        ({"max_accel_mps2": 2.5, "max_acel_mps2": 1.0}, "uav.max_acel_mps2"),
    ],
)
def test_bad_values_name_the_field(uav: dict[str, Any], field: str) -> None:
    request = paper_request(1, slots=8, duration_s=16.0, method="asm")
    request["uav"].update(uav)
    with pytest.raises(InvalidProblem) as err:
        plan_request(request)
    assert err.value.field == field


def test_paper_with_kinematics_is_refused() -> None:
    with pytest.raises(InvalidProblem) as err:
        plan_request(_kin_request("paper"))
    assert err.value.field == "solver.method"


@pytest.mark.parametrize(
    ("uav", "field"),
    [
        ({"start_velocity_mps": [11.0, 0.0]}, "uav.start_velocity_mps"),
        ({"end_velocity_mps": [0.0, -10.5]}, "uav.end_velocity_mps"),
        ({"max_accel_mps2": 0.3}, "uav.end_m"),  # 80 m rest to rest in 16 s needs 1.25 m/s^2
        ({"start_velocity_mps": [-10.0, 0.0], "max_accel_mps2": 1.0}, "uav.end_m"),
    ],
)
def test_infeasible_limits_name_what_cannot_hold(uav: dict[str, Any], field: str) -> None:
    with pytest.raises(KinematicsInfeasible) as err:
        plan_request(_kin_request("asm", **uav))
    assert err.value.field_name == field
    assert field in str(err.value)


def test_airspace_clearance_of_the_sampled_path() -> None:
    request = _kin_request("global")
    zone = {"center_m": [0.0, -30.0], "radius_m": 8.0}
    request["airspace"] = {"no_fly": [zone]}
    result = plan_request(copy.deepcopy(request))
    _check_result(request, result)
    sag = 2.5 * result["trajectory"]["dt_s"] ** 2 / 8
    assert check_clearance(result["trajectory"]["position_m"], [zone], sag) >= 0.0
    assert result["airspace_clearance_m"] >= 0.0


def _session(policy: str, jerk: float | None) -> tuple[OnlineConfig, list[np.ndarray], dict]:
    request = paper_request(2, slots=10, duration_s=30.0)
    request.pop("solver")
    request["policy"] = policy
    request["uav"]["max_accel_mps2"] = 2.5
    if jerk is not None:
        request["uav"]["max_jerk_mps3"] = jerk
    users = [np.array([u["position_m"] for u in g["users"]]) for g in request["groups"]]
    return OnlineConfig.from_request(request), users, request


@pytest.mark.parametrize("policy", ["greedy", "receding"])
@pytest.mark.parametrize("jerk", [None, 5.0])
def test_online_decisions_join_into_a_checked_trajectory(policy: str, jerk: float | None) -> None:
    config, users, _request = _session(policy, jerk)
    planner = OnlinePlanner(config)
    for n in range(config.slots):
        moved = [u + np.array([2.0 * n, 0.0]) for u in users]
        planner.step(moved)
    d = planner.decisions
    segments = [x.trajectory for x in d]
    assert all(s is not None for s in segments)
    m = len(segments[0].position_m) - 1
    traj = joined_segments(segments)
    assert m == 30  # tau = 3 s: dt = 0.1 s
    q = planner.breaking_points_m
    vel = np.vstack([np.zeros(2)] + [x.velocity_mps for x in d])
    check_trajectory(traj, q.tolist(), vel.tolist(), 3.0, 10.0, 2.5, jerk)
    np.testing.assert_array_equal(q[-1], config.end_m)
    if jerk is not None:  # C2: each segment starts with the previous one's last acceleration
        for prev, nxt in itertools.pairwise(segments):
            np.testing.assert_allclose(
                nxt.acceleration_mps2[0], prev.acceleration_mps2[-1], atol=1e-6
            )


def test_online_decision_is_a_pure_function_of_its_inputs() -> None:
    config, users, _ = _session("greedy", 5.0)
    first = decide(config, 1, config.start_m, users)
    again = decide(config, 1, config.start_m, users)
    np.testing.assert_array_equal(first.breaking_point_m, again.breaking_point_m)
    second = decide(
        config, 2, first.breaking_point_m, users, first.velocity_mps, first.acceleration_mps2
    )
    repeat = decide(
        config, 2, first.breaking_point_m, users, first.velocity_mps, first.acceleration_mps2
    )
    np.testing.assert_array_equal(second.breaking_point_m, repeat.breaking_point_m)
    np.testing.assert_array_equal(second.trajectory.position_m, repeat.trajectory.position_m)
    with pytest.raises(InvalidProblem):
        decide(config, 2, first.breaking_point_m, users)  # the previous velocity is required


def test_online_kinematics_refuse_dropped_reachability() -> None:
    _, _, request = _session("greedy", None)
    request["reachability"] = False
    with pytest.raises(InvalidProblem) as err:
        OnlineConfig.from_request(request)
    assert err.value.field == "reachability"


@pytest.mark.parametrize("jerk", [None, 5.0])
@pytest.mark.parametrize("end", [None, [1.0, -2.0]])
def test_asm_kinematic_rows_template_equals_the_direct_build(jerk, end) -> None:
    from planner.alternation import _kinematic_cone as kc

    rng = np.random.default_rng(0)
    q0 = rng.normal(size=(7, 2)) * 10
    spec = kc.KinematicCone(
        10.0, 2.5, jerk, 2.0, np.array([1.0, 0.5]), None if end is None else np.array(end)
    )
    n_new, blocks, rhs, cones = kc.kinematic_rows(q0, spec, 3.0, 11)
    ref_blocks, ref_rhs, ref_cones = kc._build(q0, spec, 3.0 / 20.0, 11)
    from scipy import sparse

    ref = sparse.vstack(ref_blocks).toarray()
    got = sparse.coo_matrix(
        (blocks[0].data, (blocks[0].row, blocks[0].col)), shape=blocks[0].shape
    ).toarray()
    np.testing.assert_allclose(got, ref, atol=1e-12)
    np.testing.assert_allclose(rhs[0], np.concatenate(ref_rhs), atol=1e-12)
    assert n_new == 14 and len(cones) == len(ref_cones)


@pytest.mark.parametrize("method", ["global", "asm"])
def test_airspace_near_the_path_every_point_of_the_curve_clear(method: str) -> None:
    # The velocity-only plan passes within a few metres of the zone: the fit keeps every
    # Bezier control polygon on the free side of the plan's separating lines.
    request = paper_request(1, slots=10, duration_s=20.0, method=method)
    zone = {"center_m": [0.0, 5.0], "radius_m": 8.0}
    request["airspace"] = {"no_fly": [zone], "margin_m": 1.0}
    request["uav"]["max_accel_mps2"] = 2.5
    result = plan_request(copy.deepcopy(request))
    _check_result(request, result)
    sag = 2.5 * result["trajectory"]["dt_s"] ** 2 / 8
    assert check_clearance(result["trajectory"]["position_m"], [zone], sag) >= 1.0


def test_online_start_velocity_and_free_end() -> None:
    request = paper_request(3, slots=8, duration_s=24.0)
    request.pop("solver")
    request["uav"].update(
        {"max_accel_mps2": 2.0, "start_velocity_mps": [3.0, -1.0], "end_velocity_mps": None}
    )
    config = OnlineConfig.from_request(request)
    users = [np.array([u["position_m"] for u in g["users"]]) for g in request["groups"]]
    planner = OnlinePlanner(config)
    for _ in range(config.slots):
        planner.step(users)
    segments = [d.trajectory for d in planner.decisions]
    assert all(s is not None for s in segments)
    traj = joined_segments(segments)
    vel = np.vstack([[3.0, -1.0]] + [d.velocity_mps for d in planner.decisions])
    check_trajectory(
        traj,
        planner.breaking_points_m.tolist(),
        vel.tolist(),
        3.0,
        10.0,
        2.0,
        None,
        [3.0, -1.0],
        None,
    )
    np.testing.assert_array_equal(planner.breaking_points_m[-1], config.end_m)
