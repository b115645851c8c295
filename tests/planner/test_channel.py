"""Probabilistic LoS channel (issue 12): values computed independently, degrees not radians."""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import pytest

from planner import InvalidProblem, plan_request, problem_from_request
from planner.channel import ENVIRONMENTS, parse_channel_model
from planner.model import normalised_gains
from tests.planner.conftest import paper_request


def p_los(theta_deg: float, a: float, b: float) -> float:
    return 1.0 / (1.0 + a * math.exp(-b * (theta_deg - a)))


def mean_gain_db(h_m: float, r_m: float, env: str, mu0_db: float = -30.0) -> float:
    """Al-Hourani et al. (2014), written out: free-space at 1 m, minus the mean excess loss."""
    a, b, eta_los, eta_nlos = ENVIRONMENTS[env]
    theta = math.degrees(math.atan(h_m / r_m))
    p = p_los(theta, a, b)
    return mu0_db - 10 * math.log10(h_m**2 + r_m**2) - (eta_los * p + eta_nlos * (1 - p))


def test_environment_numbers_are_the_issues() -> None:
    assert ENVIRONMENTS["suburban"] == (4.88, 0.43, 0.1, 21.0)
    assert ENVIRONMENTS["urban"] == (9.61, 0.16, 1.0, 20.0)
    assert ENVIRONMENTS["dense_urban"] == (12.08, 0.11, 1.6, 23.0)
    assert ENVIRONMENTS["highrise"] == (27.23, 0.08, 2.3, 34.0)


def test_elevation_is_in_degrees_not_radians() -> None:
    model = parse_channel_model({"model": "probabilistic_los", "environment": "urban"})
    # 45 degrees: P = 1 / (1 + 9.61 exp(-5.6624)) = 1 / (1 + 0.033387) = 0.96769 (by hand)
    p_deg = 1.0 / (1.0 + 9.61 * math.exp(-0.16 * (45.0 - 9.61)))
    assert p_deg == pytest.approx(0.96770, abs=1e-5)
    p_rad = 1.0 / (1.0 + 9.61 * math.exp(-0.16 * (math.pi / 4 - 9.61)))  # the trap: 0.0246
    loss = float(model.excess_loss_db(100.0, np.array(100.0**2 + 100.0**2)))
    assert loss == pytest.approx(1.0 * p_deg + 20.0 * (1 - p_deg), rel=1e-12)
    assert abs(loss - (1.0 * p_rad + 20.0 * (1 - p_rad))) > 10.0


@pytest.mark.parametrize("env", list(ENVIRONMENTS))
@pytest.mark.parametrize(("h", "r"), [(25.0, 1.0), (25.0, 40.0), (100.0, 30.0), (60.0, 500.0)])
def test_gain_matches_independent_formula(env: str, h: float, r: float) -> None:
    model = parse_channel_model({"model": "probabilistic_los", "environment": env})
    gamma0 = 10 ** (-30 / 10) / 10 ** (-90 / 10)
    gain = float(model.gains(gamma0, h, np.array(h * h + r * r)))
    assert 10 * math.log10(gain) == pytest.approx(mean_gain_db(h, r, env) + 90.0, abs=1e-9)


@pytest.mark.parametrize("env", list(ENVIRONMENTS))
def test_gain_falls_with_distance_so_least_gain_is_farthest(env: str) -> None:
    model = parse_channel_model({"model": "probabilistic_los", "environment": env})
    r = np.linspace(0.0, 2000.0, 20001)
    for h in (5.0, 25.0, 150.0):
        g = model.gains(1.0, h, h * h + r * r)
        assert np.all(np.diff(g) < 0.0)


def test_group_gain_is_the_least_user_gain() -> None:
    model = parse_channel_model({"model": "probabilistic_los", "environment": "dense_urban"})
    rng = np.random.default_rng(7)
    users = rng.uniform(-80, 80, size=(1, 3, 4, 2))
    present = np.ones((1, 3), dtype=bool)
    q = np.array([[5.0, -3.0]])
    gains = normalised_gains(q, users, present, 40.0, 1e6, model)
    for g in range(3):
        each = [
            10 ** ((mean_gain_db(40.0, math.dist(q[0], u), "dense_urban") + 90.0) / 10)
            for u in users[0, g]
        ]
        assert gains[0, g] == pytest.approx(min(each), rel=1e-9)


def _los_request(env: str, method: str, seed: int = 2) -> dict[str, Any]:
    request = paper_request(seed, groups=2, users=3, slots=5, method=method, min_rate=0.1)
    request["channel"].update({"model": "probabilistic_los", "environment": env})
    return request


def _reference_rates(request: dict[str, Any], result: dict[str, Any], env: str) -> list[float]:
    """Every slot's rates from the breaking points and powers, with the independent gain."""
    h = request["uav"]["altitude_m"]
    out = []
    for n, row in enumerate(result["power_w"], start=1):
        q = result["breaking_points_m"][n]
        gains = [
            min(
                10 ** ((mean_gain_db(h, math.dist(q, u["position_m"]), env) + 90.0) / 10)
                for u in group["users"]
            )
            for group in request["groups"]
        ]
        for g, a in enumerate(gains):
            interference = a * sum(row[j] for j, b in enumerate(gains) if b > a)
            out.append(math.log2(1 + row[g] * a / (interference + 1.0)))
    return out


@pytest.mark.parametrize("method", ["global", "asm"])
@pytest.mark.parametrize("env", ["suburban", "urban", "dense_urban"])
def test_plans_under_los_report_the_true_rates(method: str, env: str) -> None:
    request = _los_request(env, method)
    result = plan_request(copy.deepcopy(request))
    flat = [v for row in result["rates_bps_hz"] for v in row]
    assert flat == pytest.approx(_reference_rates(request, result, env), rel=1e-9)
    assert min(flat) >= 0.1 - 1e-9
    if method == "global":
        assert result["upper_bound_bps_hz"] >= result["total_rate_bps_hz"] - 1e-9


def test_los_costs_rate_against_free_space() -> None:
    free = plan_request(paper_request(2, groups=2, users=3, slots=5, min_rate=0.1))
    urban = plan_request(_los_request("urban", "global"))
    assert urban["total_rate_bps_hz"] < free["total_rate_bps_hz"]


def test_custom_los_numbers_equal_the_named_environment() -> None:
    named = plan_request(_los_request("urban", "asm"))
    request = _los_request("urban", "asm")
    del request["channel"]["environment"]
    request["channel"]["los"] = {"a": 9.61, "b": 0.16, "eta_los_db": 1.0, "eta_nlos_db": 20.0}
    custom = plan_request(request)
    assert custom["total_rate_bps_hz"] == named["total_rate_bps_hz"]


@pytest.mark.parametrize(
    ("channel", "field"),
    [
        ({"model": "two_ray"}, "channel.model"),
        ({"model": "probabilistic_los"}, "channel.environment"),
        ({"model": "probabilistic_los", "environment": "rural"}, "channel.environment"),
        ({"environment": "urban"}, "channel.environment"),
        (
            {"model": "probabilistic_los", "los": {"a": 1, "b": 1, "eta_los_db": 1}},
            "channel.los.eta_nlos_db",
        ),
        (
            {
                "model": "probabilistic_los",
                "los": {"a": 1, "b": 1, "eta_los_db": 5, "eta_nlos_db": 1},
            },
            "channel.los.eta_nlos_db",
        ),
        (
            {
                "model": "probabilistic_los",
                "los": {"a": -1, "b": 1, "eta_los_db": 1, "eta_nlos_db": 2},
            },
            "channel.los.a",
        ),
        (
            {
                "model": "probabilistic_los",
                "los": {"a": 1, "b": 1, "eta_los_db": 1, "eta_nlos_db": 2, "c": 3},
            },
            "channel.los.c",
        ),
    ],
)
def test_bad_channel_input_names_the_field(channel: dict[str, Any], field: str) -> None:
    request = paper_request(0, groups=1, users=2, slots=4)
    request["channel"].update(channel)
    with pytest.raises(InvalidProblem) as err:
        problem_from_request(request)
    assert err.value.field == field


def test_paper_method_rejects_the_los_channel() -> None:
    request = _los_request("urban", "paper")
    with pytest.raises(InvalidProblem) as err:
        problem_from_request(request)
    assert err.value.field == "channel.model"


@pytest.mark.parametrize("policy", ["greedy", "receding"])
def test_online_decisions_use_the_los_channel(policy: str) -> None:
    from planner import OnlineConfig, decide

    request = _los_request("urban", "global")
    session = {k: v for k, v in request.items() if k != "solver"}
    config = OnlineConfig.from_request(dict(session, policy=policy))
    problem = problem_from_request(request)
    users = [problem.users_m[0, g] for g in range(problem.n_groups)]
    d = decide(config, 1, config.start_m, users)
    result = {
        "breaking_points_m": [list(config.start_m), list(d.breaking_point_m)],
        "power_w": [list(d.power_w)],
    }
    assert list(d.rates_bps_hz) == pytest.approx(_reference_rates(request, result, "urban"))
