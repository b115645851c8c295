"""Altitude as a variable (issue 12): free space flies lowest, LoS has an interior optimum."""

from __future__ import annotations

import copy
import math
from typing import Any

import pytest

from planner import InvalidProblem, plan_request, problem_from_request
from planner.channel import ENVIRONMENTS
from planner.energy import DEFAULT_PROPULSION
from tests.planner.conftest import paper_request
from tests.utils.altitude_search import best_altitude


def los_gain(h: float, r: float, env: str) -> float:
    """Normalised mean gain (mu0 -30 dB, sigma^2 -90 dBW), written out independently."""
    a, b, eta_los, eta_nlos = ENVIRONMENTS[env]
    theta = math.degrees(math.atan2(h, r))
    p = 1.0 / (1.0 + a * math.exp(-b * (theta - a)))
    return 1e6 / (h * h + r * r) * 10 ** (-(eta_los * p + eta_nlos * (1 - p)) / 10)


def _range(request: dict[str, Any], lo: float, hi: float, **extra: float) -> dict[str, Any]:
    out = copy.deepcopy(request)
    out["uav"]["altitude_m"] = {"min": lo, "max": hi}
    out["uav"].update(extra)
    return out


@pytest.mark.parametrize("method", ["global", "asm"])
def test_free_space_flies_at_the_minimum_altitude_everywhere(method: str) -> None:
    request = _range(paper_request(2, groups=2, users=3, slots=5, method=method), 20.0, 150.0)
    result = plan_request(request)
    assert result["altitudes_m"] == [20.0] * 6
    assert result["altitude_m"] == 20.0
    fixed = copy.deepcopy(request)
    fixed["uav"]["altitude_m"] = 20.0
    assert result["total_rate_bps_hz"] == pytest.approx(
        plan_request(fixed)["total_rate_bps_hz"], rel=1e-4
    )


def test_free_space_descends_as_fast_as_allowed_from_a_fixed_start() -> None:
    request = _range(
        paper_request(2, groups=1, users=3, slots=5, method="asm"),
        20.0,
        150.0,
        start_altitude_m=40.0,
        max_climb_mps=3.0,
    )
    result = plan_request(request)
    tau = result["slot_duration_s"]
    expected = [max(20.0, 40.0 - 3.0 * tau * n) for n in range(6)]
    assert result["altitudes_m"] == pytest.approx(expected)
    assert result["altitude_m"] == 40.0


def _hover_request(env: str, method: str) -> dict[str, Any]:
    """Two users 60 m either side; the UAV can barely move: the altitude decides."""
    request = paper_request(0, groups=1, users=2, slots=3, method=method, min_rate=0.1)
    request["groups"][0]["users"] = [
        {"name": "u1", "position_m": [60.0, 0.0]},
        {"name": "u2", "position_m": [-60.0, 0.0]},
    ]
    request["uav"].update(start_m=[0.0, 0.0], end_m=[0.0, 0.0], max_speed_mps=0.01)
    request["uav"]["max_climb_mps"] = 100.0
    request["uav"]["altitude_m"] = {"min": 10.0, "max": 300.0}
    request["channel"].update(model="probabilistic_los", environment=env)
    return request


@pytest.mark.parametrize("env", ["urban", "dense_urban", "highrise"])
@pytest.mark.parametrize("method", ["global", "asm"])
def test_los_altitude_is_the_interior_optimum_of_a_fine_search(env: str, method: str) -> None:
    result = plan_request(_hover_request(env, method))
    h_best, slot_best = best_altitude(60.0, 10.0, 300.0, env, 2.0)  # tests.utils.altitude_search
    assert 12.0 < h_best < 290.0  # interior
    rate_best = 3 * slot_best
    for z in result["altitudes_m"][1:]:
        assert z == pytest.approx(h_best, abs=1e-3)  # refined past the 1.2 m grid (issue 26)
    assert result["total_rate_bps_hz"] == pytest.approx(rate_best, rel=1e-6)
    if method == "global":
        assert result["upper_bound_bps_hz"] >= rate_best * (1 - 1e-9)


def test_climb_limit_and_energy_of_a_climb() -> None:
    request = _range(
        paper_request(1, groups=2, users=3, slots=5, method="asm", min_rate=0.1),
        20.0,
        150.0,
        start_altitude_m=20.0,
        max_climb_mps=2.0,
    )
    request["channel"].update(model="probabilistic_los", environment="dense_urban")
    result = plan_request(request)
    z, tau = result["altitudes_m"], result["slot_duration_s"]
    assert len(z) == 6 and z[0] == 20.0
    assert all(abs(z[n] - z[n - 1]) <= 2.0 * tau * (1 + 1e-9) for n in range(1, 6))
    assert max(z) > 20.0  # dense urban wants height
    q = result["breaking_points_m"]
    energy = sum(
        tau * float(DEFAULT_PROPULSION.power_w(math.dist(q[n], q[n - 1]) / tau))
        + 20.0 * max(z[n] - z[n - 1], 0.0)
        for n in range(1, 6)
    )
    assert result["propulsion_energy_j"] == pytest.approx(energy, rel=1e-9)


def test_rates_are_those_of_each_slots_altitude() -> None:
    request = _range(paper_request(3, groups=2, users=2, slots=4, method="global"), 20.0, 120.0)
    request["channel"].update(model="probabilistic_los", environment="urban")
    result = plan_request(request)
    for n, row in enumerate(result["power_w"], start=1):
        q, h = result["breaking_points_m"][n], result["altitudes_m"][n]
        gains = [
            min(los_gain(h, math.dist(q, u["position_m"]), "urban") for u in g["users"])
            for g in request["groups"]
        ]
        for g, a in enumerate(gains):
            interference = a * sum(row[j] for j, b in enumerate(gains) if b > a)
            expected = math.log2(1 + row[g] * a / (interference + 1))
            assert result["rates_bps_hz"][n - 1][g] == pytest.approx(expected, rel=1e-9)
    assert result["upper_bound_bps_hz"] >= result["total_rate_bps_hz"]


@pytest.mark.parametrize(
    ("uav", "field"),
    [
        ({"altitude_m": {"min": 20}}, "uav.altitude_m.max"),
        ({"altitude_m": {"min": 50, "max": 20}}, "uav.altitude_m.max"),
        ({"altitude_m": {"min": -1, "max": 20}}, "uav.altitude_m.min"),
        ({"altitude_m": {"min": 10, "max": 20, "mid": 15}}, "uav.altitude_m.mid"),
        ({"altitude_m": {"min": 10, "max": 20}, "max_climb_mps": 0}, "uav.max_climb_mps"),
        ({"altitude_m": {"min": 10, "max": 20}, "start_altitude_m": 30}, "uav.start_altitude_m"),
        ({"altitude_m": 25, "max_climb_mps": 2}, "uav.max_climb_mps"),
        (
            {
                "altitude_m": {"min": 10, "max": 200},
                "start_altitude_m": 10,
                "end_altitude_m": 200,
                "max_climb_mps": 1,
            },
            "uav.end_altitude_m",
        ),
        ({"altitude_m": {"min": 10, "max": 20}, "energy_budget_j": 5000.0}, "uav.energy_budget_j"),
    ],
)
def test_bad_altitude_input_names_the_field(uav: dict[str, Any], field: str) -> None:
    request = paper_request(0, groups=1, users=2, slots=4)
    request["uav"].update(uav)
    with pytest.raises(InvalidProblem) as err:
        problem_from_request(request)
    assert err.value.field == field


def test_paper_method_rejects_an_altitude_range() -> None:
    request = _range(paper_request(0, groups=1, users=2, slots=4, method="paper"), 20.0, 50.0)
    with pytest.raises(InvalidProblem) as err:
        problem_from_request(request)
    assert err.value.field == "uav.altitude_m"


def test_fixed_altitude_results_have_no_altitudes_key() -> None:
    result = plan_request(paper_request(0, groups=1, users=2, slots=4))
    assert "altitudes_m" not in result


@pytest.mark.parametrize(
    ("uav", "field"),
    [
        ({"altitude_m": {"min": 20, "max": 60}}, "uav.altitude_m"),
        ({"energy_budget_j": 5e3}, "uav.energy_budget_j"),
    ],
)
def test_simulate_refuses_options_the_online_policies_ignore(
    uav: dict[str, Any], field: str
) -> None:
    from planner import simulate

    request = paper_request(0, groups=1, users=2, slots=4)
    request["uav"].update(uav)
    with pytest.raises(InvalidProblem) as err:
        simulate(problem_from_request(request))
    assert err.value.field == field
