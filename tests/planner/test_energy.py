"""Propulsion energy (issue 12): closed-form P(V), energy of known paths, reporting, bad input."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planner import InvalidProblem, OnlineConfig, decide, plan_request, problem_from_request
from planner.energy import (
    DEFAULT_PROPULSION,
    flight_energy,
    least_energy_j,
    least_energy_path,
    least_power_speed_mps,
)
from tests.planner.conftest import paper_request
from tests.utils.solver_tolerance import assert_result_close, for_method

BASELINE = Path(__file__).parent / "data" / "baseline_before_issue12.json"


def zeng_power(v: float, **overrides: float) -> float:
    """Eq. (12) of Zeng, Xu, Zhang (TWC 2019) written out from Table I, independently."""
    p = dict(
        W=20.0, rho=1.225, R=0.4, A=0.503, Omega=300.0, U=120.0, s=0.05, d0=0.6, k=0.1, delta=0.012
    )
    p.update(overrides)
    p0 = p["delta"] / 8 * p["rho"] * p["s"] * p["A"] * p["Omega"] ** 3 * p["R"] ** 3
    pi = (1 + p["k"]) * p["W"] ** 1.5 / math.sqrt(2 * p["rho"] * p["A"])
    v0 = math.sqrt(p["W"] / (2 * p["rho"] * p["A"]))
    induced = math.sqrt(math.sqrt(1 + v**4 / (4 * v0**4)) - v**2 / (2 * v0**2))
    return (
        p0 * (1 + 3 * v**2 / p["U"] ** 2)
        + pi * induced
        + 0.5 * p["d0"] * p["rho"] * p["s"] * p["A"] * v**3
    )


def test_hover_power_is_profile_plus_induced_at_table_one() -> None:
    # P0 = 0.012/8 * 1.225 * 0.05 * 0.503 * 120^3 = 79.856 W
    # Pi = 1.1 * 20^1.5 / sqrt(1.23235) = 88.628 W
    assert float(DEFAULT_PROPULSION.power_w(0.0)) == pytest.approx(79.85628 + 88.62794, rel=1e-6)
    assert float(DEFAULT_PROPULSION.power_w(0.0)) == pytest.approx(168.5, abs=0.05)


@pytest.mark.parametrize("speed", [0.0, 3.0, 10.2, 18.0, 30.0])
def test_power_matches_independent_formula(speed: float) -> None:
    assert float(DEFAULT_PROPULSION.power_w(speed)) == pytest.approx(zeng_power(speed), rel=1e-12)


def test_least_power_near_ten_metres_per_second() -> None:
    v = least_power_speed_mps(DEFAULT_PROPULSION, 30.0)
    assert v == pytest.approx(10.2, abs=0.1)
    assert float(DEFAULT_PROPULSION.power_w(v)) == pytest.approx(126.0, abs=0.5)
    grid = np.linspace(0, 30, 30001)
    assert float(DEFAULT_PROPULSION.power_w(v)) <= min(zeng_power(x) for x in grid) + 1e-9


def test_energy_of_hover_and_of_constant_speed_line() -> None:
    tau = 2.0
    hover = np.zeros((6, 2))
    e = flight_energy(DEFAULT_PROPULSION, hover, tau)
    assert e.energy_j == pytest.approx(5 * tau * zeng_power(0.0), rel=1e-12)
    line = np.stack([np.linspace(0, 50, 6), np.zeros(6)], axis=-1)  # 10 m per slot: 5 m/s
    e = flight_energy(DEFAULT_PROPULSION, line, tau)
    assert e.power_w == pytest.approx([zeng_power(5.0)] * 5, rel=1e-12)
    assert e.energy_j == pytest.approx(5 * tau * zeng_power(5.0), rel=1e-12)


def test_climb_adds_weight_times_height_and_descent_nothing() -> None:
    q = np.zeros((3, 2))
    e = flight_energy(DEFAULT_PROPULSION, q, 1.0, altitudes_m=np.array([20.0, 30.0, 25.0]))
    assert e.energy_j == pytest.approx(2 * zeng_power(0.0) + 20.0 * 10.0, rel=1e-12)


def test_least_energy_is_flying_at_the_least_power_speed_or_the_line() -> None:
    p = DEFAULT_PROPULSION
    # 80 m in 6 slots of 10/6 s needs 8 m/s < 10.2: fly every slot at 10.2 m/s on an arc.
    e = least_energy_j(p, 80.0, 6, 10 / 6, 10.0 + 1e-9)
    vstar = least_power_speed_mps(p, 10.0)
    assert e == pytest.approx(6 * (10 / 6) * zeng_power(vstar), rel=1e-9)
    # Far apart: the straight line at D/T is forced up to the speed limit.
    e = least_energy_j(p, 150.0, 6, 1.0, 30.0)
    assert e == pytest.approx(6 * zeng_power(25.0), rel=1e-12)
    q = least_energy_path(np.array([-40.0, 0.0]), np.array([40.0, 0.0]), 6, vstar * 10 / 6)
    assert np.linalg.norm(np.diff(q, axis=0), axis=1) == pytest.approx([vstar * 10 / 6] * 6)
    assert q[0] == pytest.approx([-40, 0]) and q[-1] == pytest.approx([40, 0])


def _without_time(result: dict[str, Any]) -> dict[str, Any]:
    out = dict(result)
    out.pop("solve_time_s")
    out.pop("kernel_load_s", None)  # issue 22: only where this process loaded kernels
    return out


@pytest.mark.parametrize("case", ["paper3_global", "paper3_asm", "paper3_paper", "issue_global"])
def test_default_request_gives_yesterdays_result(case: str) -> None:
    # Clarabel's output: compared to its stated accuracy (tests/utils/solver_tolerance.py).
    stored = json.loads(BASELINE.read_text())[case]
    result = _without_time(plan_request(copy.deepcopy(stored["request"])))
    want = dict(stored["result"])
    bound = want.pop("upper_bound_bps_hz")
    assert_result_close(result, want, stored["result"]["method"])
    if bound is not None:
        # Issue 11 tightened global's certificate: never looser, still above the plan.
        loosest = bound * (1 + for_method(want["method"]).total_rtol)
        assert result["total_rate_bps_hz"] <= result["upper_bound_bps_hz"] <= loosest
    # New result keys since the baseline: issue 12's propulsion, issue 11's optimality_gap,
    # issue 9's airspace (null without one).
    assert set(result) - set(stored["result"]) == {
        "propulsion_energy_j",
        "propulsion_power_w",
        "optimality_gap",
        "airspace",
        "airspace_clearance_m",
    }
    assert result["airspace"] is None and result["airspace_clearance_m"] is None


def test_online_decisions_unchanged_bit_for_bit() -> None:
    stored = json.loads(BASELINE.read_text())["online"]
    problem = problem_from_request(stored["request"])
    for policy, rows in stored["decisions"].items():
        session = {k: v for k, v in stored["request"].items() if k != "solver"}  # strict keys
        config = OnlineConfig.from_request(dict(session, policy=policy))
        previous = config.start_m
        for n, row in enumerate(rows, start=1):
            users = [problem.users_m[n - 1, g] for g in range(problem.n_groups)]
            d = decide(config, n, previous, users)
            assert d.breaking_point_m.tolist() == row["breaking_point_m"]
            assert d.power_w.tolist() == row["power_w"]
            assert d.rates_bps_hz.tolist() == row["rates_bps_hz"]
            gap = float(np.linalg.norm(d.breaking_point_m - previous))
            tau = config.slot_duration_s
            assert d.propulsion_energy_j == pytest.approx(tau * zeng_power(gap / tau), rel=1e-12)
            previous = d.breaking_point_m


@pytest.mark.parametrize("method", ["global", "asm", "paper"])
def test_every_method_reports_the_energy_of_its_trajectory(method: str) -> None:
    request = paper_request(1, groups=2, users=3, slots=5, method=method)
    if method == "paper":
        request["solver"]["max_iterations"] = 2
    result = plan_request(request)
    q = result["breaking_points_m"]
    tau = result["slot_duration_s"]
    speeds = [math.dist(q[n], q[n - 1]) / tau for n in range(1, len(q))]
    assert result["propulsion_power_w"] == pytest.approx([zeng_power(v) for v in speeds], rel=1e-12)
    assert result["propulsion_energy_j"] == pytest.approx(
        tau * sum(zeng_power(v) for v in speeds), rel=1e-12
    )


def test_propulsion_overrides_change_the_reported_energy() -> None:
    request = paper_request(1, groups=1, users=2, slots=4)
    request["uav"]["propulsion"] = {"weight_n": 30.0, "induced_power_correction": 0.0}
    result = plan_request(request)
    q, tau = result["breaking_points_m"], result["slot_duration_s"]
    speeds = [math.dist(q[n], q[n - 1]) / tau for n in range(1, len(q))]
    expected = [zeng_power(v, W=30.0, k=0.0) for v in speeds]
    assert result["propulsion_power_w"] == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize(
    ("patch", "field"),
    [
        ({"propulsion": {"weight_n": -1}}, "uav.propulsion.weight_n"),
        ({"propulsion": {"rotor_radius_m": 0}}, "uav.propulsion.rotor_radius_m"),
        (
            {"propulsion": {"induced_power_correction": -0.1}},
            "uav.propulsion.induced_power_correction",
        ),
        ({"propulsion": {"tip_speed_mps": "fast"}}, "uav.propulsion.tip_speed_mps"),
        ({"propulsion": {"wingspan_m": 1.0}}, "uav.propulsion.wingspan_m"),
        ({"propulsion": [1, 2]}, "uav.propulsion"),
        ({"energy_budget_j": 0}, "uav.energy_budget_j"),
        ({"energy_budget_j": True}, "uav.energy_budget_j"),
    ],
)
def test_bad_propulsion_input_names_the_field(patch: dict[str, Any], field: str) -> None:
    request = paper_request(0, groups=1, users=2, slots=4)
    request["uav"].update(patch)
    with pytest.raises(InvalidProblem) as err:
        problem_from_request(request)
    assert err.value.field == field


def test_paper_method_rejects_an_energy_budget() -> None:
    request = paper_request(0, groups=1, users=2, slots=4, method="paper")
    request["uav"]["energy_budget_j"] = 5000.0
    with pytest.raises(InvalidProblem) as err:
        problem_from_request(request)
    assert err.value.field == "uav.energy_budget_j"
    assert "paper" in err.value.message
