"""Fleet sessions with kinematics and an airspace (issues 25 and 21, "Online"): every UAV's
decision reachable from its previous decided state, the end reachable, the slot's sampled
segment, separation along the samples, the airspace clear; all through the independent
evaluator :func:`tests.utils.fleet_check.check_fleet_session`, whose own checks are tested
here too."""

from __future__ import annotations

import copy
import json
import re
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner import OnlineConfig, decide
from planner.fleet.online import decide_fleet, fleet_slot_json
from planner.fleet.session import FleetSessionConfig, fleet_session_from_request
from tests.planner.fleet.test_online import fleet_request
from tests.utils.fleet_check import _check_end_reachable, check_fleet_session

RNG_USERS = np.random.default_rng(7)


def kinematic_request(
    k: int = 3,
    policy: str = "greedy",
    gap_m: float = 30.0,
    separation_m: float = 20.0,
    jerk: float | None = 5.0,
    groups: int = 3,
) -> dict[str, Any]:
    request = fleet_request(k=k, groups=groups, policy=policy, gap_m=gap_m)
    request["horizon"]["duration_s"] = 20.0  # 80 m from rest to rest at A = 2.5 m/s^2
    request["fleet"] = {"min_separation_m": separation_m, "reassociate": True}
    for uav in request["uavs"]:
        uav["max_accel_mps2"] = 2.5
        if jerk is not None:
            uav["max_jerk_mps3"] = jerk
    return request


def users_per_slot(request: dict[str, Any], seed: int, spread_m: float = 40.0) -> list[Any]:
    """Users drifting 1 m per slot around the fleet's middle, 4 per group."""
    rng = np.random.default_rng(seed)
    n, groups = request["horizon"]["slots"], len(request["groups"])
    base = rng.uniform(-spread_m, spread_m, size=(groups, 4, 2))
    out = []
    for _ in range(n):
        base = base + rng.normal(0.0, 1.0, size=base.shape)
        out.append(base.tolist())
    return out


def fly(
    request: dict[str, Any], users: list[Any], slots: int | None = None
) -> list[dict[str, Any]]:
    """A session through the plain-data path the service's worker takes (fleet_slot_json)."""
    previous = [u["start_m"] for u in request["uavs"]]
    association = velocity = accel = None
    answers = []
    for n in range(1, (slots or len(users)) + 1):
        answer = fleet_slot_json(request, n, previous, users[n - 1], association, velocity, accel)
        answers.append(answer)
        previous = [u["breaking_point_m"] for u in answer["uavs"]]
        association = answer["association"]
        velocity = [u.get("velocity_mps") for u in answer["uavs"]]
        accel = [
            u["trajectory"]["acceleration_mps2"][-1] if "trajectory" in u else None
            for u in answer["uavs"]
        ]
    return answers


@pytest.mark.parametrize("policy", ["greedy", "receding"])
@pytest.mark.parametrize("jerk", [None, 5.0])
@pytest.mark.parametrize(
    ("gap", "separation"), [(30.0, 20.0), (20.0, 20.0)], ids=["apart", "crowded"]
)
def test_kinematic_fleet_sessions_keep_every_rule(
    policy: str, jerk: float | None, gap: float, separation: float
) -> None:
    request = kinematic_request(policy=policy, gap_m=gap, separation_m=separation, jerk=jerk)
    users = users_per_slot(request, seed=3, spread_m=30.0)
    answers = fly(request, users)
    total = check_fleet_session(request, users, answers)
    assert total > 0.0
    for answer in answers:  # tau = 20/6 s: m = 34 samples per slot, dt = tau / 34
        for uav in answer["uavs"]:
            assert len(uav["trajectory"]["position_m"]) == 35
            assert uav["trajectory"]["dt_s"] == pytest.approx(20.0 / 6 / 34, rel=1e-12)


def test_a_start_velocity_and_a_free_end_velocity_are_kept() -> None:
    request = kinematic_request(jerk=None)
    for k, uav in enumerate(request["uavs"]):
        uav["start_velocity_mps"] = [3.0, 0.0]
        if k == 1:
            uav["end_velocity_mps"] = None
    users = users_per_slot(request, seed=5)
    answers = fly(request, users)
    check_fleet_session(request, users, answers)
    assert answers[0]["uavs"][0]["trajectory"]["velocity_mps"][0] == pytest.approx([3.0, 0.0])


def test_kinematic_decisions_are_a_pure_function_of_their_inputs() -> None:
    request = kinematic_request(gap_m=20.0)
    users = users_per_slot(request, seed=11, spread_m=30.0)
    answers = fly(request, users, slots=3)
    again = fly(request, users, slots=3)
    assert json.dumps(answers) == json.dumps(again)
    # a re-send of slot 3 alone, from the stored state, is the same answer
    prev = answers[1]
    resent = fleet_slot_json(
        request,
        3,
        [u["breaking_point_m"] for u in prev["uavs"]],
        users[2],
        prev["association"],
        [u["velocity_mps"] for u in prev["uavs"]],
        [u["trajectory"]["acceleration_mps2"][-1] for u in prev["uavs"]],
    )
    assert json.dumps(resent) == json.dumps(answers[2])


@pytest.mark.parametrize("policy", ["greedy", "receding"])
def test_a_kinematic_fleet_of_one_is_todays_kinematic_decision(policy: str) -> None:
    request = kinematic_request(k=1, policy=policy)
    single = {k: v for k, v in request.items() if k not in ("uavs", "fleet")}
    single["uav"] = {k: v for k, v in request["uavs"][0].items() if k != "name"}
    config = OnlineConfig.from_request(single)
    fleet = FleetSessionConfig(names=("uav0",), uavs=(config,))
    users = users_per_slot(request, seed=2)
    q, v, a = config.start_m, None, None
    for n in range(1, config.slots + 1):
        groups = [np.asarray(g) for g in users[n - 1]]
        want = decide(config, n, q, groups, v, a)
        got = decide_fleet(
            fleet, n, q[None], groups, None, None if v is None else [v], None if a is None else [a]
        ).uavs[0]
        assert np.array_equal(got.breaking_point_m, want.breaking_point_m)
        assert np.array_equal(got.power_w, want.power_w)
        assert got.velocity_mps is not None and want.velocity_mps is not None
        assert np.array_equal(got.velocity_mps, want.velocity_mps)
        assert got.trajectory is not None and want.trajectory is not None
        assert np.array_equal(got.trajectory.position_m, want.trajectory.position_m)
        q, v, a = want.breaking_point_m, want.velocity_mps, want.acceleration_mps2


def test_a_mixed_fleet_samples_the_chords_of_the_uav_without_kinematics() -> None:
    request = kinematic_request(gap_m=25.0)
    for key in ("max_accel_mps2", "max_jerk_mps3"):
        del request["uavs"][1][key]
    users = users_per_slot(request, seed=4, spread_m=30.0)
    answers = fly(request, users)
    check_fleet_session(request, users, answers)
    assert all("trajectory" not in a["uavs"][1] for a in answers)
    assert all("trajectory" in a["uavs"][0] for a in answers)


def test_after_slot_1_the_previous_velocity_is_required() -> None:
    request = kinematic_request()
    config = fleet_session_from_request(request)
    assert config is not None
    users = [np.asarray(g) for g in users_per_slot(request, seed=1)[0]]
    from planner import InvalidProblem

    with pytest.raises(InvalidProblem, match=r"previous_velocity_mps\[0\]"):
        decide_fleet(config, 2, config.starts_m, users, [0, 0, 0])


ZONE = {"center_m": [0.0, 0.0], "radius_m": 8.0}


@pytest.mark.parametrize("kinematics", [False, True], ids=["chords", "kinematics"])
@pytest.mark.parametrize("policy", ["greedy", "receding"])
def test_an_airspace_fleet_session_keeps_every_uav_clear(kinematics: bool, policy: str) -> None:
    request = kinematic_request(policy=policy, gap_m=30.0)
    if not kinematics:
        for uav in request["uavs"]:
            del uav["max_accel_mps2"], uav["max_jerk_mps3"]
    request["airspace"] = {"no_fly": [ZONE], "margin_m": 1.0}
    users = users_per_slot(request, seed=9, spread_m=15.0)  # around the zone: pulled into it
    answers = fly(request, users)
    check_fleet_session(request, users, answers)
    for answer in answers:
        assert all(u["airspace_clearance_m"] >= 1.0 - 1e-9 for u in answer["uavs"])


# --- the checker's own checks: each kind of wrong answer fails, naming it --------------


@pytest.fixture(scope="module")
def valid() -> tuple[dict[str, Any], list[Any], list[dict[str, Any]]]:
    request = kinematic_request(gap_m=20.0)
    request["airspace"] = {"no_fly": [{"center_m": [0.0, 60.0], "radius_m": 5.0}], "margin_m": 1.0}
    users = users_per_slot(request, seed=3, spread_m=30.0)
    answers = fly(request, users)
    check_fleet_session(request, users, answers)
    return request, users, answers


def _shift(traj: dict[str, Any], start: int, offset: list[float]) -> None:
    for p in traj["position_m"][start:]:
        p[0] += offset[0]
        p[1] += offset[1]


def _break_sample(answers: list[dict[str, Any]]) -> None:
    answers[2]["uavs"][0]["trajectory"]["position_m"][5][0] += 0.5


def _break_start_state(answers: list[dict[str, Any]]) -> None:
    answers[2]["uavs"][1]["trajectory"]["velocity_mps"][0][1] += 0.1


def _break_end_velocity(answers: list[dict[str, Any]]) -> None:
    answers[1]["uavs"][2]["velocity_mps"][0] += 0.1


def _break_speed(answers: list[dict[str, Any]]) -> None:
    for v in answers[1]["uavs"][0]["trajectory"]["velocity_mps"][3:6]:
        v[0] *= 20.0


def _break_separation(answers: list[dict[str, Any]]) -> None:
    a, b = answers[1]["uavs"][0], answers[1]["uavs"][1]
    b["trajectory"]["position_m"] = copy.deepcopy(a["trajectory"]["position_m"])


def _break_min_separation(answers: list[dict[str, Any]]) -> None:
    answers[1]["min_separation_m"] += 5.0


def _break_rate(answers: list[dict[str, Any]]) -> None:
    answers[0]["rates_bps_hz"][0] *= 1.01


def _break_association(answers: list[dict[str, Any]]) -> None:
    answers[0]["association"][0] = "nobody"


def _break_airspace(answers: list[dict[str, Any]]) -> None:
    traj = answers[2]["uavs"][2]["trajectory"]["position_m"]
    traj[8] = [0.0, 60.0]


@pytest.mark.parametrize(
    ("breaker", "named"),
    [
        (_break_sample, "kinematics"),
        (_break_start_state, "kinematics"),
        (_break_end_velocity, "kinematics"),
        (_break_speed, "kinematics"),
        (_break_separation, "separation"),
        (_break_min_separation, "min_separation_m"),
        (_break_rate, "rate"),
        (_break_association, "association"),
        (_break_airspace, "airspace"),
    ],
)
def test_the_session_checker_fails_each_kind_of_wrong_answer(
    valid: tuple[dict[str, Any], list[Any], list[dict[str, Any]]], breaker: Any, named: str
) -> None:
    request, users, answers = valid
    broken = copy.deepcopy(answers)
    breaker(broken)
    with pytest.raises(AssertionError, match=named):
        check_fleet_session(request, users, broken)


def test_the_checker_fails_an_end_out_of_reach() -> None:
    spec = {"end_m": [40.0, 0.0], "max_accel_mps2": 2.5, "max_speed_mps": 10.0}
    _check_end_reachable(spec, 0, 5, 6, 20.0 / 6, [38.0, 0.0], [1.0, 0.0])  # fine
    with pytest.raises(AssertionError, match="out of reach"):  # too fast to stop at the end
        _check_end_reachable(spec, 0, 5, 6, 20.0 / 6, [38.0, 0.0], [9.0, 0.0])


def test_a_shared_band_kinematic_fleet_meets_the_rates_under_interference() -> None:
    request = kinematic_request(k=2, gap_m=60.0, separation_m=20.0)
    request["fleet"]["bands"] = "shared"
    for group in request["groups"]:
        group["min_rate_bps_hz"] = 0.05
    users = users_per_slot(request, seed=6, spread_m=40.0)
    answers = fly(request, users)
    check_fleet_session(request, users, answers)  # rates recomputed with the interference


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    gap=st.floats(20.0, 40.0),
    separation=st.floats(5.0, 20.0),
    policy=st.sampled_from(["greedy", "receding"]),
    jerk=st.sampled_from([None, 5.0]),
)
def test_random_kinematic_fleets_never_answer_a_broken_decision(
    seed: int, gap: float, separation: float, policy: str, jerk: float | None
) -> None:
    """Every slot answered keeps every rule; a session may stop only with a separation
    (or rate) refusal that names its slot."""
    from planner.errors import Infeasible

    request = kinematic_request(policy=policy, gap_m=gap, separation_m=separation, jerk=jerk)
    users = users_per_slot(request, seed=seed, spread_m=40.0)
    answers: list[dict[str, Any]] = []
    previous = [u["start_m"] for u in request["uavs"]]
    association = velocity = accel = None
    for n in range(1, len(users) + 1):
        try:
            answer = fleet_slot_json(
                request, n, previous, users[n - 1], association, velocity, accel
            )
        except Infeasible as exc:
            assert re.search(rf"slot:? {n}\b", str(exc)), exc
            break
        answers.append(answer)
        previous = [u["breaking_point_m"] for u in answer["uavs"]]
        association = answer["association"]
        velocity = [u["velocity_mps"] for u in answer["uavs"]]
        accel = [u["trajectory"]["acceleration_mps2"][-1] for u in answer["uavs"]]
    check_fleet_session(request, users[: len(answers)], answers)
