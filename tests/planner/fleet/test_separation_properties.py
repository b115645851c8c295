"""Hypothesis: random 2–3 UAV fleets planned by ``global`` pass the independent fleet check.

Small on purpose (2–3 slots, 2–3 groups of 1–2 users): every plan, in both band
modes and at any minimum separation, must be separated along every slot's chords
(closed form), reachable, within budgets and report the rates the model gives
(:func:`tests.utils.fleet_check.check_fleet_result`).  A fleet that cannot be
separated may be refused as infeasible, never planned closer than d.
"""

from __future__ import annotations

import json
import math
from typing import Any

import pytest
from hypothesis import HealthCheck, assume, event, given, note, settings
from hypothesis import strategies as st

import planner
from tests.planner.fleet.requests import ends_apart, off_degenerate, small_fleet
from tests.utils.fleet_check import check_fleet_result, fleet_planner_present

coordinate = st.floats(-60.0, 60.0, allow_nan=False).map(lambda v: round(v, 3))
point = st.tuples(coordinate, coordinate)


@st.composite
def fleet_requests(draw: Any) -> dict[str, Any]:
    k = draw(st.integers(2, 3))
    slots = draw(st.integers(2, 3))
    d = draw(st.sampled_from([5.0, 10.0, 20.0]))
    duration_s = 2.0 * slots
    uavs = []
    for i in range(k):
        start = draw(point)
        # an end within reach: at most V_max T from the start (V_max = 10 m/s)
        angle = draw(st.floats(0.0, 2.0 * math.pi))
        reach = draw(st.floats(0.0, 0.9)) * 10.0 * duration_s
        end = (
            round(start[0] + reach * math.cos(angle), 3),
            round(start[1] + reach * math.sin(angle), 3),
        )
        uavs.append(
            {
                "name": f"u{i}",
                "start_m": list(start),
                "end_m": list(end),
                "altitude_m": 25.0,
                "max_speed_mps": 10.0,
                "max_power_w": draw(st.sampled_from([1.0, 2.0])),
            }
        )
    assume(ends_apart(uavs, d))
    groups = [
        {
            "name": f"g{g}",
            "min_rate_bps_hz": 0.01,
            "users": [
                {"name": f"v{u}", "position_m": list(draw(point))}
                for u in range(draw(st.integers(1, 2)))
            ],
        }
        for g in range(draw(st.integers(2, 3)))
    ]
    assume(off_degenerate(uavs, groups))
    bands = draw(st.sampled_from(["orthogonal", "shared"]))
    return small_fleet(uavs, groups, d, bands, slots)


# Needs the fleet planner (issue 25, branch fleetplan): skipped, loudly, without it.
pytestmark = pytest.mark.skipif(
    not fleet_planner_present(), reason="planner.fleet (fleetplan's global) is not merged"
)


@settings(
    max_examples=25,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
@given(fleet_requests())
def test_random_fleets_are_separated_along_their_chords(fleet):
    note(json.dumps(fleet))  # the request, printed when the case fails
    try:
        result = planner.plan_request(fleet)
    except planner.Infeasible:
        event("refused as infeasible")
        return  # refused: never a plan closer than d
    event("planned")
    check_fleet_result(fleet, result)


@pytest.mark.parametrize("method", ["global", "asm"])
@pytest.mark.parametrize("bands", ["orthogonal", "shared"])
def test_two_uavs_whose_straight_chords_cross_are_planned_apart(method, bands):
    """Straight lines would meet at the origin mid-horizon; the plan must keep d."""
    request = {
        "uavs": [
            {
                "name": "a",
                "start_m": [-30.0, 0.0],
                "end_m": [30.0, 0.0],
                "altitude_m": 25.0,
                "max_speed_mps": 10.0,
                "max_power_w": 2.0,
            },
            {
                "name": "b",
                "start_m": [0.0, -30.0],
                "end_m": [0.0, 30.0],
                "altitude_m": 25.0,
                "max_speed_mps": 10.0,
                "max_power_w": 2.0,
            },
        ],
        "fleet": {"bands": bands, "min_separation_m": 10.0},
        "horizon": {"duration_s": 8.0, "slots": 4},
        "channel": {"ref_gain_db": -30.0, "noise_power_dbw": -90.0},
        "groups": [
            {"name": "g1", "min_rate_bps_hz": 0.1, "users": [{"name": "v", "position_m": [0, 0]}]},
            {"name": "g2", "min_rate_bps_hz": 0.1, "users": [{"name": "v", "position_m": [5, 5]}]},
        ],
        "solver": {"method": method},
    }
    result = planner.plan_request(request)
    check_fleet_result(request, result)
    assert result["min_separation_m"] >= 10.0 * (1 - 1e-9)


def test_a_kinematic_fleet_is_separated_on_its_samples():
    """With max_accel_mps2 the separation and min_separation_m are the sampled trajectories'."""
    uav = {"altitude_m": 25.0, "max_speed_mps": 10.0, "max_power_w": 1.0, "max_accel_mps2": 4.0}
    request = {
        "uavs": [
            {"name": "a", "start_m": [-30.0, 0.0], "end_m": [-10.0, 0.0], **uav},
            {"name": "b", "start_m": [10.0, 0.0], "end_m": [30.0, 0.0], **uav},
        ],
        "fleet": {"bands": "orthogonal", "min_separation_m": 10.0},
        "horizon": {"duration_s": 6.0, "slots": 3},
        "channel": {"ref_gain_db": -30.0, "noise_power_dbw": -90.0},
        "groups": [
            {
                "name": "g1",
                "min_rate_bps_hz": 0.1,
                "users": [{"name": "v", "position_m": [-15, 5]}],
            },
            {"name": "g2", "min_rate_bps_hz": 0.1, "users": [{"name": "v", "position_m": [15, 5]}]},
        ],
        "solver": {"method": "global"},
    }
    result = planner.plan_request(request)
    assert all("trajectory" in u for u in result["uavs"])
    check_fleet_result(request, result)
