"""Issue 26: the altitude refined past the grid programme, checked against a fine search."""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import pytest

from planner import plan_request
from planner.altitude import AltitudeRange
from planner.model import FloatArray
from planner.research import _altitude_refine
from tests.planner.conftest import paper_request
from tests.utils.altitude_search import best_altitude, slot_rate

ENVIRONMENTS = ("suburban", "urban", "dense_urban", "highrise")
RATE_RTOL = 1e-6
ALTITUDE_ATOL_M = 1e-3


def one_slot_request(
    env: str, lo_m: float, hi_m: float, r_m: float, method: str, power_w: float = 1.0
) -> dict[str, Any]:
    """The issue's instance: start = end = [0, 0], one slot, one user ``r_m`` away."""
    return {
        "uav": {
            "start_m": [0.0, 0.0],
            "end_m": [0.0, 0.0],
            "altitude_m": {"min": lo_m, "max": hi_m},
            "max_speed_mps": 10.0,
            "max_power_w": power_w,
        },
        "horizon": {"duration_s": 10.0, "slots": 1},
        "channel": {
            "ref_gain_db": -30.0,
            "noise_power_dbw": -90.0,
            "model": "probabilistic_los",
            "environment": env,
        },
        "groups": [
            {
                "name": "g1",
                "min_rate_bps_hz": 0.01,
                "users": [{"name": "u1", "position_m": [r_m, 0]}],
            }
        ],
        "solver": {"method": method},
    }


@pytest.mark.parametrize("method", ["global", "asm"])
def test_issue_instance_flies_at_the_continuous_optimum(method: str) -> None:
    result = plan_request(one_slot_request("urban", 10.0, 300.0, 30.0, method))
    z_best, rate_best = best_altitude(30.0, 10.0, 300.0, "urban", 1.0)
    assert z_best == pytest.approx(27.43, abs=0.005)  # the issue's figures
    assert rate_best == pytest.approx(8.61041, abs=5e-6)
    assert result["altitudes_m"][1] == pytest.approx(z_best, abs=ALTITUDE_ATOL_M)
    assert result["total_rate_bps_hz"] == pytest.approx(rate_best, rel=RATE_RTOL)
    if method == "global":
        assert result["upper_bound_bps_hz"] >= rate_best


@pytest.mark.parametrize("env", ENVIRONMENTS)
@pytest.mark.parametrize(
    ("lo_m", "hi_m"), [(10.0, 300.0), (10.0, 1000.0), (50.0, 1000.0), (12.0, 20.0)]
)
@pytest.mark.parametrize("r_m", [30.0, 150.0])
def test_single_user_altitude_matches_a_fine_search(
    env: str, lo_m: float, hi_m: float, r_m: float
) -> None:
    result = plan_request(one_slot_request(env, lo_m, hi_m, r_m, "asm"))
    z_best, rate_best = best_altitude(r_m, lo_m, hi_m, env, 1.0)
    assert result["altitudes_m"][1] == pytest.approx(z_best, abs=ALTITUDE_ATOL_M)
    assert result["total_rate_bps_hz"] == pytest.approx(rate_best, rel=RATE_RTOL)


@pytest.mark.parametrize("env", ENVIRONMENTS)
def test_global_single_user_on_the_widest_range(env: str) -> None:
    result = plan_request(one_slot_request(env, 10.0, 1000.0, 150.0, "global"))
    z_best, rate_best = best_altitude(150.0, 10.0, 1000.0, env, 1.0)
    assert result["altitudes_m"][1] == pytest.approx(z_best, abs=ALTITUDE_ATOL_M)
    assert result["total_rate_bps_hz"] == pytest.approx(rate_best, rel=RATE_RTOL)
    assert result["upper_bound_bps_hz"] >= rate_best


@pytest.mark.parametrize("env", ["suburban", "highrise"])
def test_every_slot_of_a_forced_path_at_its_own_optimum(env: str) -> None:
    """Start and end N * S_max apart: the path is fixed, each slot has its own distance."""
    request = one_slot_request(env, 10.0, 600.0, 0.0, "asm")
    request["uav"].update(start_m=[-40.0, 0.0], end_m=[40.0, 0.0], max_climb_mps=200.0)
    request["horizon"] = {"duration_s": 8.0, "slots": 4}  # tau 2 s, S_max 20 m
    user = (10.0, 35.0)
    request["groups"][0]["users"] = [{"name": "u1", "position_m": list(user)}]
    result = plan_request(request)
    expected_rate = 0.0
    for n in range(1, 5):
        q = result["breaking_points_m"][n]
        assert q == pytest.approx([-40.0 + 20.0 * n, 0.0], abs=1e-6)
        z_best, rate_best = best_altitude(math.dist(q, user), 10.0, 600.0, env, 1.0)
        assert result["altitudes_m"][n] == pytest.approx(z_best, abs=ALTITUDE_ATOL_M)
        expected_rate += rate_best
    assert result["total_rate_bps_hz"] == pytest.approx(expected_rate, rel=RATE_RTOL)


@pytest.mark.parametrize("start_m", [10.0, 30.0])
def test_a_binding_climb_limit_is_flown_exactly(start_m: float) -> None:
    """Two users 60 m either side, the UAV stays put; from a fixed start altitude the best
    profile climbs at the limit until it reaches the optimum: z[n] = min(start + n s, z*)."""
    request = one_slot_request("urban", 10.0, 300.0, 60.0, "asm", power_w=2.0)
    request["groups"][0]["users"] = [
        {"name": "u1", "position_m": [60.0, 0.0]},
        {"name": "u2", "position_m": [-60.0, 0.0]},
    ]
    request["uav"].update(max_speed_mps=0.01, start_altitude_m=start_m, max_climb_mps=2.5)
    request["horizon"] = {"duration_s": 12.0, "slots": 6}  # tau 2 s: 5 m per slot
    result = plan_request(request)
    z_best, _ = best_altitude(60.0, 10.0, 300.0, "urban", 2.0)
    assert 30.0 + 5.0 * 3 < z_best < 30.0 + 5.0 * 6  # the chain from 30 m reaches it
    expected = [min(start_m + 5.0 * n, z_best) for n in range(7)]
    assert result["altitudes_m"] == pytest.approx(expected, abs=ALTITUDE_ATOL_M)
    rate = sum(float(slot_rate(z, 60.0, "urban", 2.0)) for z in expected[1:])
    assert result["total_rate_bps_hz"] == pytest.approx(rate, rel=RATE_RTOL)


def test_refinement_moves_points_held_together_by_the_climb_limit() -> None:
    r"""Slot 1 wants 10, slot 2 wants 0 ten times as much, the climb limit is 1 per slot:
    the optimum (20/11, 9/11) moves both from (6, 5), where moving either alone loses."""

    def values(levels: FloatArray) -> FloatArray:
        return np.stack([-((levels[0] - 10.0) ** 2), -10.0 * levels[1] ** 2])

    spec = AltitudeRange(0.0, 100.0, max_climb_mps=1.0)
    z = _altitude_refine.refine_profile(spec, 2, 1.0, values, np.array([6.0, 6.0, 5.0]), 1.0)
    assert z[1:] == pytest.approx([20.0 / 11.0, 9.0 / 11.0], abs=1e-6)
    assert abs(z[2] - z[1]) <= 1.0 * (1 + 1e-12) and abs(z[1] - z[0]) <= 1.0 * (1 + 1e-12)


def test_refinement_returns_a_profile_it_cannot_improve_unchanged() -> None:
    """A profile off the climb limit has no feasible candidates: it comes back as it was."""
    spec = AltitudeRange(0.0, 100.0, max_climb_mps=1.0)
    start = np.array([6.0, 6.0, 9.0])  # 3 m in one slot, the limit is 1 m

    def values(levels: FloatArray) -> FloatArray:
        return -((levels - 5.0) ** 2)

    z = _altitude_refine.refine_profile(spec, 2, 1.0, values, start, 0.1)
    assert z.tolist() == start.tolist()


def _without_time(result: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in result.items() if k not in ("solve_time_s", "kernel_load_s")}


@pytest.mark.parametrize("method", ["global", "asm"])
def test_free_space_plans_do_not_depend_on_the_refinement(method: str) -> None:
    request = paper_request(2, groups=2, users=3, slots=5, method=method)
    request["uav"]["altitude_m"] = {"min": 20.0, "max": 150.0}
    with _altitude_refine.switched(False):
        off = plan_request(request)
    on = plan_request(request)
    assert _without_time(on) == _without_time(off)
    assert on["altitudes_m"] == [20.0] * 6


@pytest.mark.parametrize("seed", [3, 4])
def test_refinement_keeps_the_bound_and_does_not_widen_the_gap(seed: int) -> None:
    request = paper_request(seed, groups=2, users=2, slots=4, method="global")
    request["uav"]["altitude_m"] = {"min": 20.0, "max": 120.0}
    request["channel"].update(model="probabilistic_los", environment="urban")
    with _altitude_refine.switched(False):
        off = plan_request(copy.deepcopy(request))
    on = plan_request(request)
    assert on["upper_bound_bps_hz"] == off["upper_bound_bps_hz"]
    assert on["upper_bound_bps_hz"] >= on["total_rate_bps_hz"] > off["total_rate_bps_hz"]
    assert on["optimality_gap"] < off["optimality_gap"]
    z, tau = on["altitudes_m"], on["slot_duration_s"]
    assert all(abs(z[n] - z[n - 1]) <= 3.0 * tau * (1 + 1e-9) for n in range(1, len(z)))
    assert all(20.0 <= h <= 120.0 for h in z)
