"""Energy budget (issue 12): feasible, infeasible with the least energy, unchanged when loose."""

from __future__ import annotations

import copy
import math
from typing import Any

import pytest

from planner import Infeasible, plan_request
from planner.energy import DEFAULT_PROPULSION, least_power_speed_mps
from tests.planner.conftest import paper_request


def _energy(result: dict[str, Any]) -> float:
    """The trajectory's propulsion energy recomputed from its breaking points."""
    q, tau = result["breaking_points_m"], result["slot_duration_s"]
    return sum(
        tau * float(DEFAULT_PROPULSION.power_w(math.dist(q[n], q[n - 1]) / tau))
        for n in range(1, len(q))
    )


def _with_budget(request: dict[str, Any], budget_j: float) -> dict[str, Any]:
    out = copy.deepcopy(request)
    out["uav"]["energy_budget_j"] = budget_j
    return out


def _least_energy_j(request: dict[str, Any]) -> float:
    # start and end 80 m apart in 10 s: 8 m/s is slower than the least-power speed,
    # so the least energy is every slot at that speed.
    v = least_power_speed_mps(DEFAULT_PROPULSION, request["uav"]["max_speed_mps"])
    return float(DEFAULT_PROPULSION.power_w(v)) * request["horizon"]["duration_s"]


@pytest.mark.parametrize("method", ["global", "asm"])
def test_budget_below_the_least_energy_is_infeasible_and_says_it(method: str) -> None:
    request = paper_request(2, method=method)
    least = _least_energy_j(request)
    with pytest.raises(Infeasible) as err:
        plan_request(_with_budget(request, 0.99 * least))
    assert err.value.least_energy_j == pytest.approx(least, rel=1e-6)
    assert "least propulsion energy" in str(err.value)


@pytest.mark.parametrize("method", ["global", "asm"])
@pytest.mark.parametrize("fraction", [0.0, 0.4, 0.8])
def test_plans_keep_the_budget_and_trade_rate_for_energy(method: str, fraction: float) -> None:
    request = paper_request(2, method=method)
    plain = plan_request(copy.deepcopy(request))
    least = _least_energy_j(request)
    assert plain["propulsion_energy_j"] > least  # the budget can bind
    budget = least + fraction * (plain["propulsion_energy_j"] - least)
    result = plan_request(_with_budget(request, budget))
    assert _energy(result) <= budget * (1 + 1e-9)
    assert result["propulsion_energy_j"] == pytest.approx(_energy(result), rel=1e-12)
    assert result["total_rate_bps_hz"] <= plain["total_rate_bps_hz"] + 1e-6
    for row in result["rates_bps_hz"]:
        assert min(row) >= 0.25 - 1e-9
    if method == "global":
        assert result["upper_bound_bps_hz"] >= result["total_rate_bps_hz"]


def test_rate_does_not_fall_as_the_budget_grows() -> None:
    request = paper_request(4, method="global")
    least = _least_energy_j(request)
    plain = plan_request(copy.deepcopy(request))
    rates = [
        plan_request(_with_budget(request, least + f * (plain["propulsion_energy_j"] - least)))[
            "total_rate_bps_hz"
        ]
        for f in (0.0, 0.5, 1.0)
    ]
    assert rates[0] <= rates[1] + 1e-3 <= rates[2] + 2e-3


def test_a_loose_budget_gives_the_plain_global_plan() -> None:
    request = paper_request(3, groups=2, users=3, slots=5)
    plain = plan_request(copy.deepcopy(request))
    loose = plan_request(_with_budget(request, 10 * plain["propulsion_energy_j"]))
    assert loose["breaking_points_m"] == plain["breaking_points_m"]
    assert loose["total_rate_bps_hz"] == plain["total_rate_bps_hz"]
