"""Fleet session decisions (issue 25, "Online"): separation along the chords, reachability,
the minimum rates, the association rules, and a fleet of one equal to today's session."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner import InvalidProblem, OnlineConfig, decide
from planner.errors import SeparationInfeasible
from planner.fleet.online import FleetSlotDecision, decide_fleet
from planner.fleet.session import (
    FleetSessionConfig,
    fleet_session_from_request,
    single_session_request,
)
from planner.model import normalised_gains, rates_bps_hz
from planner.problem import pack_users

PAPER_USERS = [
    [[27.7, -28.2], [47.3, 1.6], [19.1, -39.7], [6.9, -22.7], [-26.8, 5.5]],
    [[-26.0, -9.1], [26.4, -0.7], [6.7, -24.3], [-24.0, -23.2], [35.4, -2.5]],
    [[-23.1, -2.2], [-19.6, 4.2], [34.0, -19.5], [-7.2, -7.6], [-9.4, -0.8]],
]


def _uav(name: str, start: list[float], end: list[float]) -> dict[str, Any]:
    return {
        "name": name,
        "start_m": start,
        "end_m": end,
        "altitude_m": 25,
        "max_speed_mps": 10,
        "max_power_w": 2.0,
    }


def fleet_request(
    k: int = 3, groups: int = 3, slots: int = 6, policy: str = "greedy", gap_m: float = 30.0
) -> dict[str, Any]:
    """K UAVs flying east side by side ``gap_m`` apart, over the paper's platform."""
    return {
        "uavs": [
            _uav(f"uav{i}", [-40.0, gap_m * (i - (k - 1) / 2)], [40.0, gap_m * (i - (k - 1) / 2)])
            for i in range(k)
        ],
        "horizon": {"duration_s": 10.0, "slots": slots},
        "channel": {"ref_gain_db": -30, "noise_power_dbw": -90},
        "groups": [{"name": f"g{g + 1}", "min_rate_bps_hz": 0.25} for g in range(groups)],
        "policy": policy,
        "fleet": {"min_separation_m": 20.0},
    }


def _fly(config: FleetSessionConfig, users_at: Any) -> tuple[list[FleetSlotDecision], np.ndarray]:
    previous, association, out = config.starts_m, None, []
    points = [previous]
    for n in range(1, config.slots + 1):
        decision = decide_fleet(config, n, previous, users_at(n), association)
        out.append(decision)
        previous, association = decision.breaking_points_m, decision.association
        points.append(previous)
    return out, np.stack(points)  # (N+1, K, 2)


def _check_fleet(
    config: FleetSessionConfig, decisions: list[FleetSlotDecision], q: np.ndarray, users_at: Any
) -> None:
    """Every rule of a fleet decision, recomputed from the model."""
    d = config.min_separation_m
    for n, decision in enumerate(decisions, start=1):
        for i, j in itertools.combinations(range(len(config.uavs)), 2):
            # Sampled densely along the chords, independent of the closed form.
            t = np.linspace(0.0, 1.0, 2001)[:, None]
            a = q[n - 1, i] + t * (q[n, i] - q[n - 1, i])
            b = q[n - 1, j] + t * (q[n, j] - q[n - 1, j])
            assert np.hypot(*(a - b).T).min() >= d * (1 - 1e-9)
        assert decision.min_separation_m is not None
        assert decision.min_separation_m >= d * (1 - 1e-9)
        users = [np.asarray(u, float).reshape(-1, 2) for u in users_at(n)]
        rates = np.zeros(len(config.group_names))
        for k, uav in enumerate(config.uavs):
            step = uav.max_step_m
            assert np.linalg.norm(q[n, k] - q[n - 1, k]) <= step * (1 + 1e-9)
            assert np.linalg.norm(q[n, k] - uav.end_m) <= step * (config.slots - n) * (1 + 1e-9)
            mine = decision.association == k
            own = [u if mine[g] else np.zeros((0, 2)) for g, u in enumerate(users)]
            packed, present = pack_users([own])
            gains = normalised_gains(
                q[n, k], packed[0], present[0], uav.altitude_m, uav.gamma0, uav.channel_model
            )
            power = decision.uavs[k].power_w
            assert np.all(power[~mine] == 0.0)
            assert power.sum() <= uav.max_power_w * (1 + 1e-9)
            np.testing.assert_allclose(decision.uavs[k].rates_bps_hz, rates_bps_hz(gains, power))
            rates += rates_bps_hz(gains, power)
        np.testing.assert_allclose(decision.rates_bps_hz, rates)
        present = np.array([len(u) > 0 for u in users])
        assert np.all(rates[present] >= config.uavs[0].min_rate_bps_hz[present] - 1e-9)


def _paper_users(n: int) -> list[list[list[float]]]:
    return [[[x + 3.0 * n, y] for x, y in g] for g in PAPER_USERS]


@pytest.mark.parametrize("policy", ["greedy", "receding"])
def test_a_fleet_of_one_decides_what_todays_session_decides(policy: str) -> None:
    request = fleet_request(k=1, policy=policy)
    single = single_session_request(request)
    assert single is not None and "uavs" not in single and "name" not in single["uav"]
    today = OnlineConfig.from_request(single)
    assert fleet_session_from_request(request) is None  # a fleet of one is not a fleet
    # The fleet decision itself with K = 1 decides today's decision.
    config = FleetSessionConfig(names=("uav0",), uavs=(today,))
    decisions, _ = _fly(config, _paper_users)
    previous = today.start_m
    for n, fleet in enumerate(decisions, start=1):
        mine = decide(today, n, previous, [np.array(u) for u in _paper_users(n)])
        (got,) = fleet.uavs
        assert got.breaking_point_m.tobytes() == mine.breaking_point_m.tobytes()
        assert got.power_w.tobytes() == mine.power_w.tobytes()
        assert got.rates_bps_hz.tobytes() == mine.rates_bps_hz.tobytes()
        assert got.propulsion_energy_j == mine.propulsion_energy_j
        assert fleet.min_separation_m is None
        previous = mine.breaking_point_m


@pytest.mark.parametrize("policy", ["greedy", "receding"])
def test_crowded_fleet_keeps_separation_reachability_and_rates(policy: str) -> None:
    # Three UAVs 20 m apart drawn to the same users: their own points would collide.
    request = fleet_request(k=3, policy=policy, gap_m=20.0)
    request["fleet"] = {"min_separation_m": 20.0, "reassociate": True}
    config = fleet_session_from_request(request)
    assert config is not None
    decisions, q = _fly(config, _paper_users)
    _check_fleet(config, decisions, q, _paper_users)
    assert np.allclose(q[-1], config.ends_m)


def test_a_fixed_association_is_respected() -> None:
    request = fleet_request(k=2, gap_m=40.0)
    request["fleet"] = {"association": {"g1": "uav1", "g2": "uav0", "g3": "uav1"}}
    config = fleet_session_from_request(request)
    assert config is not None and config.association == (1, 0, 1)
    decisions, q = _fly(config, _paper_users)
    _check_fleet(config, decisions, q, _paper_users)
    for decision in decisions:
        assert decision.association.tolist() == [1, 0, 1]


def test_auto_without_reassociate_keeps_the_first_slots_choice() -> None:
    config = fleet_session_from_request(fleet_request(k=2, gap_m=40.0))
    assert config is not None and not config.reassociate
    decisions, _ = _fly(config, _paper_users)
    first = decisions[0].association.tolist()
    assert all(d.association.tolist() == first for d in decisions)
    with pytest.raises(InvalidProblem) as info:
        decide_fleet(config, 2, config.starts_m, _paper_users(2))
    assert info.value.field == "previous_association"


def test_an_absent_group_gets_no_power() -> None:
    config = fleet_session_from_request(fleet_request(k=2, gap_m=40.0))
    assert config is not None

    def users_at(n: int) -> list[list[list[float]]]:
        users = _paper_users(n)
        users[1] = []
        return users

    decisions, q = _fly(config, users_at)
    _check_fleet(config, decisions, q, users_at)
    assert all(d.rates_bps_hz[1] == 0.0 and d.power_w[:, 1].sum() == 0.0 for d in decisions)


def test_no_room_to_separate_is_a_separation_error() -> None:
    request = fleet_request(k=2, gap_m=21.0, slots=2)
    request["fleet"] = {"min_separation_m": 20.0}
    config = fleet_session_from_request(request)
    assert config is not None
    # The ends move 40 m in one slot; UAV 1's chord crosses UAV 0's: swap the ends.
    crossed = FleetSessionConfig(
        names=config.names,
        uavs=(config.uavs[0], config.uavs[1]),
        min_separation_m=20.0,
    )
    from dataclasses import replace

    swapped = replace(
        crossed,
        uavs=(
            replace(config.uavs[0], end_m=config.uavs[1].end_m),
            replace(config.uavs[1], end_m=config.uavs[0].end_m),
        ),
    )
    with pytest.raises(SeparationInfeasible, match=r"uav0.*uav1"):
        _fly(swapped, _paper_users)


def _shared_rates(
    config: FleetSessionConfig, q: np.ndarray, decision: FleetSlotDecision, users: list[Any]
) -> np.ndarray:
    """The contract's shared-band SINR, user by user (free space), independent of the
    planner's evaluator."""
    power = decision.power_w  # (K, G)
    total = power.sum(axis=1)

    def h(uav_index: int, user: Any) -> float:
        uav = config.uavs[uav_index]
        dist2 = float(np.sum((np.asarray(user) - q[uav_index]) ** 2))
        return float(uav.gamma0 / (uav.altitude_m**2 + dist2))

    out = np.zeros(len(users))
    for g, group in enumerate(users):
        if not len(group):
            continue
        k = int(decision.association[g])
        gain = {j: min(h(k, u) for u in users[j]) for j in range(len(users)) if len(users[j])}
        stronger = [
            j for j in gain if j != g and decision.association[j] == k and gain[j] > gain[g]
        ]
        rates = []
        for user in group:
            own = h(k, user)
            heard = sum(total[o] * h(o, user) for o in range(len(config.uavs)) if o != k)
            sinr = power[k, g] * own / (own * sum(power[k, j] for j in stronger) + heard + 1.0)
            rates.append(np.log2(1.0 + sinr))
        out[g] = min(rates)
    return out


def test_a_shared_band_fleet_meets_the_rates_under_interference() -> None:
    request = fleet_request(k=2, gap_m=60.0)
    request["fleet"] = {"bands": "shared", "min_separation_m": 20.0, "reassociate": True}
    request["groups"] = [{"name": f"g{g + 1}", "min_rate_bps_hz": 0.05} for g in range(3)]
    config = fleet_session_from_request(request)
    assert config is not None and config.bands == "shared"

    def users_at(n: int) -> list[list[list[float]]]:
        users = _paper_users(n)
        users[2] = [[x, y + 60.0] for x, y in users[2]]  # one group under the other UAV
        return users

    decisions, q = _fly(config, users_at)
    for n, decision in enumerate(decisions, start=1):
        expected = _shared_rates(config, q[n], decision, users_at(n))
        np.testing.assert_allclose(decision.rates_bps_hz, expected, rtol=1e-9, atol=1e-12)
        assert np.all(expected >= 0.05 - 1e-9)
        for k, uav in enumerate(config.uavs):
            assert decision.power_w[k].sum() <= uav.max_power_w * (1 + 1e-9)
        assert decision.min_separation_m is not None and decision.min_separation_m >= 20.0


@settings(max_examples=12, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    seed=st.integers(0, 10**6),
    k=st.integers(2, 3),
    separation=st.floats(5.0, 25.0),
    reassociate=st.booleans(),
)
def test_random_fleets_keep_every_rule(
    seed: int, k: int, separation: float, reassociate: bool
) -> None:
    rng = np.random.default_rng(seed)
    request = fleet_request(k=k, groups=3, slots=5, gap_m=separation + 5.0)
    request["fleet"] = {"min_separation_m": separation, "reassociate": reassociate}
    request["groups"] = [{"name": f"g{g + 1}", "min_rate_bps_hz": 0.1} for g in range(3)]
    centres = rng.uniform(-40.0, 40.0, (3, 2))
    spread = rng.normal(0.0, 8.0, (3, 3, 2))
    config = fleet_session_from_request(request)
    assert config is not None

    def users_at(n: int) -> list[list[list[float]]]:
        return [(centres[g] + spread[g] + 2.0 * n).tolist() for g in range(3)]

    decisions, q = _fly(config, users_at)
    _check_fleet(config, decisions, q, users_at)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda r: r.update(uav=r["uavs"][0]), "uavs"),
        (lambda r: r["uavs"][1].update(name="uav0"), "uavs[1].name"),
        (lambda r: r["uavs"][1].update(name=""), "uavs[1].name"),
        (lambda r: r["uavs"][1].update(name="x" * 65), "uavs[1].name"),
        (lambda r: r["uavs"][1].update(start_m=[-40.0, -15.0]), "uavs[1].start_m"),
        (lambda r: r["uavs"][2].update(end_m=[40.0, 10.0]), "uavs[2].end_m"),
        (lambda r: r["uavs"][2].update(max_speed_mps=-1), "uavs[2].max_speed_mps"),
        (lambda r: r["uavs"][0].pop("altitude_m"), "uavs[0].altitude_m"),
        (lambda r: r["uavs"][1].update(max_accel_mps2=-1.0), "uavs[1].max_accel_mps2"),
        (lambda r: r["fleet"].update(bands="both"), "fleet.bands"),
        (lambda r: r["fleet"].update(min_separation_m=0), "fleet.min_separation_m"),
        (lambda r: r["fleet"].update(reassociate="yes"), "fleet.reassociate"),
        (lambda r: r["fleet"].update(association={"g1": "uav0"}), "fleet.association.g2"),
        (
            lambda r: r["fleet"].update(association={"g1": "uav9", "g2": "uav0", "g3": "uav0"}),
            "fleet.association.g1",
        ),
        (
            lambda r: r["fleet"].update(association={"g4": "uav0", "g2": "uav0", "g3": "uav0"}),
            "fleet.association.g4",
        ),
        (
            lambda r: r["fleet"].update(
                association={"g1": "uav0", "g2": "uav0", "g3": "uav0"}, reassociate=True
            ),
            "fleet.reassociate",
        ),
        (lambda r: r["fleet"].update(seperation=3), "fleet.seperation"),
        (
            lambda r: r.update(airspace={"no_fly": [{"center_m": [0, 0], "radius_m": -1}]}),
            "airspace.no_fly[0].radius_m",
        ),
        (
            lambda r: r.update(airspace={"no_fly": [{"center_m": [-40, 0], "radius_m": 5}]}),
            "uavs[1].start_m",
        ),
    ],
)
def test_bad_fleet_requests_name_the_field(change: Any, field: str) -> None:
    request = fleet_request(k=3)
    change(request)
    with pytest.raises(InvalidProblem) as info:
        fleet_session_from_request(request)
    assert info.value.field == field, info.value


def test_fleet_without_uavs_is_refused() -> None:
    request = fleet_request(k=1)
    request["uav"] = {k: v for k, v in request.pop("uavs")[0].items() if k != "name"}
    with pytest.raises(InvalidProblem) as info:
        fleet_session_from_request(request)
    assert info.value.field == "fleet"
    del request["fleet"]
    assert fleet_session_from_request(request) is None
