"""Today's single-UAV ``global`` on degenerate inputs, found by the fleet property tests
(issue 25, tests/planner/fleet/test_separation_properties.py).

A known failure is a strict xfail: it fails loudly (XPASS) once fixed, so that the mark is
removed then.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import planner
from planner.errors import PlannerError
from planner.power import optimal_power
from tests.utils.reference import check_result


def _request(groups: int, start: tuple[float, float]) -> dict[str, Any]:
    return {
        "uav": {
            "start_m": list(start),
            "end_m": list(start),
            "altitude_m": 25.0,
            "max_speed_mps": 10.0,
            "max_power_w": 1.0,
        },
        "horizon": {"duration_s": 4.0, "slots": 2},
        "channel": {"ref_gain_db": -30.0, "noise_power_dbw": -90.0},
        "groups": [
            {
                "name": f"g{g}",
                "min_rate_bps_hz": 0.01,
                "users": [{"name": "v", "position_m": [0, 0]}],
            }
            for g in range(groups)
        ],
        "solver": {"method": "global"},
    }


def test_one_user_below_a_hovering_uav_is_planned():
    """It divided by zero in the SOCP step (a search box of no size; fixed on fleetplan)."""
    result = planner.plan_request(_request(1, (0.0, 0.0)))
    assert result["upper_bound_bps_hz"] >= result["total_rate_bps_hz"] * (1 - 1e-9)


def test_the_bound_holds_for_groups_of_equal_gain():
    """Three groups on one user: equal gains everywhere.  It was a strict xfail: with the SIC
    order strict on gains alone, equal-gain groups did not interfere and the achieved total
    exceeded the closed-form bound; the order now breaks ties by index (planner.model)."""
    request = _request(3, (0.0, 1.0))
    result = planner.plan_request(copy.deepcopy(request))
    total = check_result(request, result, rtol=1e-9)  # the reference's order breaks ties too
    assert result["upper_bound_bps_hz"] >= total * (1 - 1e-9)
    # the closed form of one slot at the UAV's point is the achieved slot total, to rounding
    for n, rates in enumerate(result["rates_bps_hz"], start=1):
        q = result["breaking_points_m"][n]
        gain = 10 ** (-3.0) / (25.0**2 + q[0] ** 2 + q[1] ** 2) / 10 ** (-9.0)
        alloc = optimal_power(np.full((1, 3), gain), np.full(3, 0.01), 1.0)
        assert sum(rates) == pytest.approx(float(alloc.value_bps_hz[0]), rel=1e-9)


# Tie-heavy instances: every user on one of a few lattice points, groups drawn from them
# (often the same worst user for several groups), start and end on lattice points too.
_SPOTS = [(-30.0, 0.0), (30.0, 0.0), (0.0, 30.0), (0.0, 0.0)]


@st.composite
def _tied_requests(draw: st.DrawFn) -> dict[str, Any]:
    spot = st.sampled_from(_SPOTS)
    groups = [
        {
            "name": f"g{g}",
            "min_rate_bps_hz": draw(st.sampled_from([0.01, 0.05])),
            "users": [
                {"name": f"v{u}", "position_m": list(draw(spot))}
                for u in range(draw(st.integers(1, 2)))
            ],
        }
        for g in range(draw(st.integers(2, 4)))
    ]
    start, end = draw(spot), draw(spot)
    slots = draw(st.integers(2, 4))
    return {
        "uav": {
            "start_m": list(start),
            "end_m": list(end),
            "altitude_m": 25.0,
            "max_speed_mps": 20.0,
            "max_power_w": 1.0,
        },
        "horizon": {"duration_s": 4.0 * slots, "slots": slots},
        "channel": {"ref_gain_db": -30.0, "noise_power_dbw": -90.0},
        "groups": groups,
        "solver": {"method": "global"},
    }


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_tied_requests())
def test_the_certified_bound_is_never_below_the_total_on_tie_heavy_instances(
    request_: dict[str, Any],
) -> None:
    try:
        result = planner.plan_request(copy.deepcopy(request_))
    except PlannerError:  # an unreachable minimum rate: nothing to certify
        return
    total = check_result(request_, result, rtol=1e-9)
    assert result["upper_bound_bps_hz"] is not None
    assert result["upper_bound_bps_hz"] >= total * (1 - 1e-9)
