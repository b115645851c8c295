"""Online mode (Section IV-B): greedy and receding policies, reachability, churn, simulation."""

from __future__ import annotations

import numpy as np
import pytest

from planner import (
    Infeasible,
    InvalidProblem,
    OnlineConfig,
    OnlinePlanner,
    decide,
    problem_from_request,
    simulate,
)
from planner.simulation.mobility import Area, simulate_tracks
from tests.planner.conftest import paper_request
from tests.utils.reference import rates as reference_rates


def _config(
    seed: int = 0, policy: str = "greedy", reachability: bool = True, **kw
) -> tuple[OnlineConfig, list]:
    problem = problem_from_request(paper_request(seed, **kw))
    users = [problem.users_m[0, g] for g in range(problem.n_groups)]
    return OnlineConfig.from_problem(problem, policy=policy, reachability=reachability), users


@pytest.mark.parametrize("policy", ["greedy", "receding"])
def test_policy_reaches_the_end_within_the_speed_limit(policy: str) -> None:
    config, users = _config(1, policy=policy, slots=6, duration_s=12.0)
    online = OnlinePlanner(config)
    for _ in range(config.slots):
        decision = online.step(users)
        assert np.all(decision.rates_bps_hz >= config.min_rate_bps_hz - 1e-12)
        assert decision.power_w.sum() <= config.max_power_w * (1 + 1e-12)
    q = online.breaking_points_m
    assert np.array_equal(q[-1], config.end_m)
    assert np.all(np.linalg.norm(np.diff(q, axis=0), axis=1) <= config.max_step_m * (1 + 1e-12))
    assert online.decisions[-1].end_miss_m == 0.0


def test_decision_rates_match_the_reference_model() -> None:
    config, users = _config(2)
    d = decide(config, 1, config.start_m, users)
    ref = reference_rates(
        d.breaking_point_m, [u.tolist() for u in users], d.power_w, 25.0, -30.0, -90.0
    )
    np.testing.assert_allclose(d.rates_bps_hz, ref, rtol=1e-9)


def test_greedy_decision_is_the_best_reachable_point() -> None:
    config, users = _config(3)
    d = decide(config, 2, config.start_m + np.array([10.0, 3.0]), users)
    prev = config.start_m + np.array([10.0, 3.0])
    theta = np.linspace(0, 2 * np.pi, 721)
    radius = np.linspace(0, config.max_step_m, 200)
    pts = prev + (
        radius[:, None, None] * np.stack([np.cos(theta), np.sin(theta)], -1)[None]
    ).reshape(-1, 2)
    pts = pts[np.linalg.norm(pts - config.end_m, axis=1) <= config.max_step_m * (config.slots - 2)]
    best = max(
        sum(
            reference_rates(
                p, [u.tolist() for u in users], decide_power(config, p, users), 25.0, -30.0, -90.0
            )
        )
        for p in pts[:: max(1, len(pts) // 3000)]
    )
    assert d.total_rate_bps_hz >= best - 1e-6 * best
    assert np.linalg.norm(d.breaking_point_m - prev) <= config.max_step_m


def decide_power(config: OnlineConfig, point: np.ndarray, users: list) -> np.ndarray:
    from planner.model import normalised_gains
    from planner.power import optimal_power

    packed = np.stack([u for u in users])
    gains = normalised_gains(
        point, packed, np.ones(len(users), bool), config.altitude_m, config.gamma0
    )
    return optimal_power(gains, config.min_rate_bps_hz, config.max_power_w).power_w


def test_last_slot_is_the_end_point_with_power_only() -> None:
    config, users = _config(4)
    prev = config.end_m + np.array([-5.0, 2.0])
    d = decide(config, config.slots, prev, users)
    assert np.array_equal(d.breaking_point_m, config.end_m)
    assert d.end_miss_m == 0.0


def test_without_reachability_the_end_can_be_missed_and_is_reported() -> None:
    # Users far from the end and a long horizon: the greedy UAV stays near them.
    request = paper_request(5, slots=6, duration_s=12.0, start=(-40.0, 0.0), end=(60.0, 0.0))
    problem = problem_from_request(request)
    result = simulate(
        problem, policy="greedy", reachability=False, seed=1, user_speed_mps=(0.0, 0.0)
    )
    assert result["reached_end"] is False
    assert result["online"]["end_miss_m"] > 0.0
    with_reach = simulate(
        problem, policy="greedy", reachability=True, seed=1, user_speed_mps=(0.0, 0.0)
    )
    assert with_reach["reached_end"] is True


def test_groups_may_change_and_be_empty() -> None:
    config, users = _config(6)
    online = OnlinePlanner(config)
    online.step(users)
    online.step([users[0][:2], np.empty((0, 2)), users[2]])
    d = online.step([np.empty((0, 2)), users[1], users[2][:1]])
    assert d.power_w[0] == 0.0 and d.rates_bps_hz[0] == 0.0


def test_wrong_number_of_groups_and_bad_slot_are_invalid() -> None:
    config, users = _config(7)
    with pytest.raises(InvalidProblem, match="groups"):
        decide(config, 1, config.start_m, users[:2])
    with pytest.raises(InvalidProblem, match="slot"):
        decide(config, 0, config.start_m, users)


def test_the_first_non_finite_user_is_named() -> None:
    config, users = _config(7)
    bad = [np.array(u, dtype=np.float64) for u in users]
    bad[1][1, 0] = np.nan
    bad[2][0, 1] = np.inf
    with pytest.raises(InvalidProblem) as caught:
        decide(config, 1, config.start_m, bad)
    assert caught.value.field == "groups[1].users[1].position_m"


def test_unservable_slot_raises_infeasible_with_the_groups() -> None:
    config, _ = _config(8, min_rate=3.0)
    far = [np.array([[0.0, 0.0]]), np.array([[400.0, 400.0]]), np.array([[-400.0, 300.0]])]
    with pytest.raises(Infeasible) as info:
        decide(config, 1, config.start_m, far)
    assert info.value.slots[0].slot == 1 and info.value.slots[0].groups


@pytest.mark.parametrize("policy", ["greedy", "receding"])
def test_online_never_beats_the_offline_oracle(policy: str) -> None:
    problem = problem_from_request(paper_request(9, slots=6, duration_s=12.0))
    for seed in range(3):
        out = simulate(problem, policy=policy, seed=seed)
        assert out["reached_end"]
        assert out["online"]["total_rate_bps_hz"] <= out["offline"]["total_rate_bps_hz"] + 1e-9
        assert len(out["tracks_m"]) == 6 and len(out["tracks_m"][0]) == 3


def test_mobility_is_seeded_and_stays_in_the_area() -> None:
    area = Area(np.zeros(2), 50.0)
    start = [area.uniform(np.random.default_rng(0), 5) for _ in range(3)]
    a = simulate_tracks(np.random.default_rng(4), start, 8, 2.0, (0.0, 3.0), area)
    b = simulate_tracks(np.random.default_rng(4), start, 8, 2.0, (0.0, 3.0), area)
    assert all(
        np.array_equal(x, y)
        for sa, sb in zip(a, b, strict=True)
        for x, y in zip(sa, sb, strict=True)
    )
    for slot in a:
        for users in slot:
            assert np.all(np.linalg.norm(users, axis=1) <= 50.0 + 1e-9)
    moved = np.linalg.norm(a[1][0] - a[0][0], axis=1)
    assert np.all(moved <= 3.0 * 2.0 + 1e-9)


def test_poisson_group_sizes_vary() -> None:
    area = Area(np.zeros(2), 50.0)
    start = [area.uniform(np.random.default_rng(0), 5) for _ in range(3)]
    tracks = simulate_tracks(
        np.random.default_rng(2), start, 6, 2.0, (0.0, 3.0), area, poisson_rate=4.0
    )
    sizes = {len(users) for slot in tracks[1:] for users in slot}
    assert len(sizes) > 1


def test_a_full_speed_slot_is_the_one_point_that_still_reaches_the_end() -> None:
    config, users = _config(1, slots=6, duration_s=12.0)
    step = config.max_step_m
    prev = config.end_m + np.array([-2.0 * step, 0.0])  # two moves from the end, two slots left
    d = decide(config, config.slots - 1, prev, users)
    np.testing.assert_allclose(d.breaking_point_m, config.end_m - np.array([step, 0.0]), atol=1e-9)
