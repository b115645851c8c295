"""Today's single-UAV ``global`` on degenerate inputs, found by the fleet property tests
(issue 25, tests/planner/fleet/test_separation_properties.py).

A known failure is a strict xfail: it fails loudly (XPASS) once fixed, so that the mark is
removed then.
"""

from __future__ import annotations

from typing import Any

import pytest

import planner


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


@pytest.mark.xfail(
    strict=True,
    reason="groups of equal gain do not interfere (strict O_g), above the closed-form bound; "
    "the fleet bound is withheld there (planner.fleet), the single-UAV one is not",
)
def test_the_bound_holds_for_groups_of_equal_gain():
    result = planner.plan_request(_request(3, (0.0, 1.0)))
    assert result["upper_bound_bps_hz"] >= result["total_rate_bps_hz"] * (1 - 1e-9)
