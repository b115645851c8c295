"""The independent fleet evaluator (tests/utils/fleet_check.py) on hand-built results.

Two UAVs hover over their own single-user group, 100 m apart: H = 25 m,
μ0 = −30 dB, σ² = −90 dBW, so γ0 = 1e6; a UAV's gain to the user below it is
γ0 / H² = 1600, to the other user γ0 / (100² + H²) = 1e6 / 10625.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import pytest

import planner
from tests.utils.fleet_check import (
    check_fleet_result,
    fleet_planner_present,
    pair_min_distance_m,
    slot_rates,
)
from tests.utils.reference import slot_users

NEAR, FAR = 1e6 / 625.0, 1e6 / 10625.0


def fleet_request(bands: str = "orthogonal", **fleet: Any) -> dict[str, Any]:
    def uav(name: str, x: float) -> dict[str, Any]:
        return {
            "name": name,
            "start_m": [x, 0.0],
            "end_m": [x, 0.0],
            "altitude_m": 25.0,
            "max_speed_mps": 10.0,
            "max_power_w": 1.0,
        }

    return {
        "uavs": [uav("a", -50.0), uav("b", 50.0)],
        "fleet": {"bands": bands, "min_separation_m": 10.0, **fleet},
        "horizon": {"duration_s": 4.0, "slots": 2},
        "channel": {"ref_gain_db": -30.0, "noise_power_dbw": -90.0},
        "groups": [
            {
                "name": "g1",
                "min_rate_bps_hz": 0.25,
                "users": [{"name": "u", "position_m": [-50, 0]}],
            },
            {
                "name": "g2",
                "min_rate_bps_hz": 0.25,
                "users": [{"name": "u", "position_m": [50, 0]}],
            },
        ],
        "solver": {"method": "global"},
    }


def hovering_result(bands: str = "orthogonal") -> dict[str, Any]:
    """Each UAV gives its whole 1 W to the group below it (rates by hand)."""
    rate = math.log2(1 + NEAR) if bands == "orthogonal" else math.log2(1 + NEAR / (FAR + 1))

    def uav(name: str, x: float, g: int) -> dict[str, Any]:
        power = [[1.0 if j == g else 0.0 for j in range(2)] for _ in range(2)]
        rates = [[rate if j == g else 0.0 for j in range(2)] for _ in range(2)]
        return {
            "name": name,
            "breaking_points_m": [[x, 0.0]] * 3,
            "power_w": power,
            "rates_bps_hz": rates,
            "total_rate_bps_hz": 2 * rate,
            "altitude_m": 25.0,
            "propulsion_energy_j": 0.0,
            "propulsion_power_w": [0.0, 0.0],
        }

    return {
        "status": "optimal",
        "method": "global",
        "groups": ["g1", "g2"],
        "slot_duration_s": 2.0,
        "uavs": [uav("a", -50.0, 0), uav("b", 50.0, 1)],
        "association": [["a", "b"], ["a", "b"]],
        "rates_bps_hz": [[rate, rate], [rate, rate]],
        "total_rate_bps_hz": 4 * rate,
        "min_separation_m": 100.0,
        "upper_bound_bps_hz": None,
        "optimality_gap": None,
        "fleet": {
            "bands": bands,
            "min_separation_m": 10.0,
            "association": "auto",
            "reassociate": False,
        },
        "iterations": [],
        "solve_time_s": 0.0,
        "notes": [],
    }


@pytest.mark.parametrize("bands", ["orthogonal", "shared"])
def test_correct_hand_built_result_passes(bands):
    total = check_fleet_result(fleet_request(bands), hovering_result(bands))
    want = 4 * (math.log2(1601) if bands == "orthogonal" else math.log2(1 + 1600 / (FAR + 1)))
    assert math.isclose(total, want, rel_tol=1e-12)


def test_shared_rates_are_not_accepted_as_orthogonal():
    result = hovering_result("shared")
    result["fleet"]["bands"] = "orthogonal"
    with pytest.raises(AssertionError, match="rate: slot 1 group g1"):
        check_fleet_result(fleet_request("orthogonal"), result)
    with pytest.raises(AssertionError, match=r"fleet\.bands: not the requested bands"):
        check_fleet_result(fleet_request("orthogonal"), hovering_result("shared"))


def test_shared_interference_is_per_user_min_over_users():
    """A second user of g1 far from a and below b: its SINR (b's 1 W interferes) sets g1's rate."""
    req = fleet_request("shared")
    req["groups"][0]["users"].append({"name": "v", "position_m": [50, 0]})
    res = hovering_result("shared")
    # user v: gain from a is FAR, from b (interferer, 1 W) is NEAR; g1 is a's only group
    g1 = math.log2(1 + FAR / (NEAR + 1))
    g2 = math.log2(1 + NEAR / (FAR + 1))
    for n in range(2):
        res["rates_bps_hz"][n][0] = res["uavs"][0]["rates_bps_hz"][n][0] = g1
    res["uavs"][0]["total_rate_bps_hz"] = 2 * g1
    res["total_rate_bps_hz"] = 2 * (g1 + g2)
    req["groups"][0]["min_rate_bps_hz"] = 0.0
    assert math.isclose(check_fleet_result(req, res), 2 * (g1 + g2), rel_tol=1e-12)


def test_noma_within_one_uav_orders_by_group_gain():
    """b serves both groups: g2 (below it, stronger) is decoded after removing g1."""
    req = fleet_request("orthogonal", association={"g1": "b", "g2": "b"})
    req["groups"][0]["min_rate_bps_hz"] = 0.0
    res = hovering_result()
    p1, p2 = 0.7, 0.3
    g1 = math.log2(1 + p1 * FAR / (FAR * p2 + 1))  # weaker: g2's power interferes
    g2 = math.log2(1 + p2 * NEAR)  # stronger: g1 cancelled by SIC
    a, b = res["uavs"]
    a.update(power_w=[[0.0, 0.0]] * 2, rates_bps_hz=[[0.0, 0.0]] * 2, total_rate_bps_hz=0.0)
    b.update(power_w=[[p1, p2]] * 2, rates_bps_hz=[[g1, g2]] * 2, total_rate_bps_hz=2 * (g1 + g2))
    res.update(
        association=[["b", "b"]] * 2, rates_bps_hz=[[g1, g2]] * 2, total_rate_bps_hz=2 * (g1 + g2)
    )
    res["fleet"]["association"] = {"g1": "b", "g2": "b"}
    check_fleet_result(req, res)


def _broken(change: str) -> tuple[dict[str, Any], dict[str, Any]]:
    req, res = fleet_request(), hovering_result()
    a, b = res["uavs"]
    if change == "rate":
        res["rates_bps_hz"][1][1] *= 1.001
    elif change == "uav rate":
        b["rates_bps_hz"][0][1] *= 0.99
    elif change == "total":
        res["total_rate_bps_hz"] += 0.01
    elif change == "uav total":
        a["total_rate_bps_hz"] += 0.01
    elif change == "budget":
        a["power_w"][0][0] = 1.01
    elif change == "unserved":
        a["power_w"][1] = [0.9, 0.0001]
    elif change == "min rate":
        req["groups"][1]["min_rate_bps_hz"] = 20.0
    elif change == "unknown server":
        res["association"][0][0] = "c"
    elif change == "reassociated":
        req["groups"][0]["min_rate_bps_hz"] = 0.0
        res["association"][1][0] = "b"
    elif change == "fixed":
        req["fleet"]["association"] = {"g1": "b", "g2": "a"}
    elif change == "reach":
        b["breaking_points_m"] = [[50.0, 0.0], [71.0, 0.0], [50.0, 0.0]]
    elif change == "start":
        req["uavs"][0]["start_m"] = [-49.0, 0.0]
    elif change == "airspace":
        req["airspace"] = {"no_fly": [{"center_m": [50.0, 5.0], "radius_m": 10.0}]}
    elif change == "min_separation_m":
        res["min_separation_m"] = 99.0
    return req, res


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ("rate", "rate: slot 2 group g2 reported"),
        ("uav rate", r"rate: uavs\[1\] slot 1 group g2"),
        ("total", "total: total_rate_bps_hz"),
        ("uav total", r"total: uavs\[0\].total_rate_bps_hz"),
        ("budget", r"power budget: uavs\[0\] slot 1"),
        ("unserved", r"unserved power: uavs\[0\] slot 2 gives 0.0001 W to group 1"),
        ("min rate", "min rate: slot 1 group g2"),
        ("unknown server", r"association\[0\]\[0\]: 'c' is not a UAV"),
        ("reassociated", "association: group g1 changes server between slots"),
        ("fixed", "association: slot 1 group g1 served by a, fixed to b"),
        ("reach", r"reachability: uavs\[1\] slot 1 flies 21 m > V_max·τ = 20 m"),
        ("start", r"reachability: uavs\[0\] not at start"),
        ("min_separation_m", "min_separation_m: reported 99.0, least distance 100.0"),
        ("airspace", r"airspace: uavs\[1\]: segments"),
    ],
)
def test_each_kind_of_wrong_result_fails_with_its_message(change, message):
    req, res = _broken(change)
    with pytest.raises(AssertionError, match=message):
        check_fleet_result(req, res)


def test_chords_that_cross_between_breaking_points_fail_separation():
    """a and b swap places in slot 1: 40 m apart at every breaking point, 0 m at mid-slot."""
    req, res = fleet_request(), hovering_result()
    req["uavs"][0].update(start_m=[-20.0, 0.0], end_m=[20.0, 0.0], max_speed_mps=20.0)
    req["uavs"][1].update(start_m=[20.0, 0.0], end_m=[-20.0, 0.0], max_speed_mps=20.0)
    res["uavs"][0]["breaking_points_m"] = [[-20.0, 0.0], [20.0, 0.0], [20.0, 0.0]]
    res["uavs"][1]["breaking_points_m"] = [[20.0, 0.0], [-20.0, 0.0], [-20.0, 0.0]]
    with pytest.raises(AssertionError, match="separation: a/b slot 1 comes 0 m close"):
        check_fleet_result(req, res)


def test_sampled_trajectories_are_checked_sample_by_sample():
    req, res = fleet_request(), hovering_result()
    samples = {"dt_s": 0.1}
    res["uavs"][0]["trajectory"] = {**samples, "position_m": [[-50.0, 0.0], [-3.0, 0.0]]}
    res["uavs"][1]["trajectory"] = {**samples, "position_m": [[50.0, 0.0], [3.0, 0.0]]}
    with pytest.raises(AssertionError, match="separation: a/b sample 1 comes 6 m close"):
        check_fleet_result(req, res)


def test_pair_min_distance_is_the_least_over_the_slot():
    rng = np.random.default_rng(25)
    t = np.linspace(0.0, 1.0, 20001)[:, None]
    for _ in range(50):
        a0, a1, b0, b1 = rng.uniform(-30, 30, size=(4, 2))
        sampled = np.linalg.norm((a0 + t * (a1 - a0)) - (b0 + t * (b1 - b0)), axis=1).min()
        exact = pair_min_distance_m(a0, a1, b0, b1)
        assert exact <= sampled + 1e-12
        assert sampled - exact <= 1e-3  # the grid's resolution
    assert pair_min_distance_m((0, 0), (0, 0), (3, 4), (3, 4)) == 5.0
    assert pair_min_distance_m((-1, 0), (1, 0), (1, 1), (-1, 1)) == 1.0


def test_fleet_of_one_is_checked_as_todays_result():
    req = fleet_request()
    req["uavs"] = req["uavs"][:1]
    req["uavs"][0].update(start_m=[-20.0, 0.0], end_m=[20.0, 0.0], max_power_w=2.0)
    req["horizon"] = {"duration_s": 8.0, "slots": 4}
    del req["fleet"]
    single = {k: v for k, v in req.items() if k != "uavs"}
    single["uav"] = {k: v for k, v in req["uavs"][0].items() if k != "name"}
    result = planner.plan_request(single)
    assert check_fleet_result(req, result) == pytest.approx(result["total_rate_bps_hz"])
    wrong = copy.deepcopy(result)
    wrong["uavs"] = []
    with pytest.raises(AssertionError, match="fleet of one"):
        check_fleet_result(req, wrong)


@pytest.mark.skipif(not fleet_planner_present(), reason="planner.fleet is not merged")
@pytest.mark.parametrize("bands", ["orthogonal", "shared"])
def test_the_planners_fleet_rates_agree_with_the_independent_model(bands):
    """Random positions, associations and powers: planner.fleet.evaluate = fleet_check."""
    from planner.fleet import evaluate, problem

    rng = np.random.default_rng(2502)
    for trial in range(20):
        req = fleet_request(bands, reassociate=True)
        req["uavs"].append({**req["uavs"][0], "name": "c", "start_m": [0, 40], "end_m": [0, 40]})
        req["groups"].append(
            {
                "name": "g3",
                "min_rate_bps_hz": 0.0,
                "users": [
                    {"name": f"v{u}", "position_m": list(rng.uniform(-80, 80, 2))} for u in range(3)
                ],
            }
        )
        fp = problem.fleet_from_request(req)
        q_m = rng.uniform(-60, 60, size=(3, 3, 2))
        assoc = rng.integers(0, 3, size=(2, 3))
        power_w = rng.uniform(0, 0.5, size=(3, 2, 3)) * (assoc[None] == np.arange(3)[:, None, None])
        want = evaluate.fleet_rates(fp, q_m, assoc, power_w)
        for n in range(2):
            users = slot_users(req, n + 1)
            got = slot_rates(
                bands, q_m[:, n + 1], [25.0] * 3, users, assoc[n], power_w[:, n], 1e-3, 1e-9
            )
            np.testing.assert_allclose(got, want[n], rtol=1e-10, err_msg=f"trial {trial}")
