"""Issue 25: fleet requests parsed, planned by ``global`` in both band modes, checked."""

from __future__ import annotations

import copy
import json
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import plan_request
from planner.errors import Infeasible, InvalidProblem
from planner.fleet import chord_min_distances, fleet_from_request, pair_min_distance_m
from tests.planner.conftest import paper_request
from tests.planner.fleet.requests import PAPER, fleet_request
from tests.utils.fleet_check import check_fleet_result

TIMING = ("solve_time_s", "kernel_load_s")


def chord_distance(a0: Any, a1: Any, b0: Any, b1: Any, samples: int = 400) -> float:
    """The least distance of two constant-speed chords, by sampling (an upper estimate)."""
    t = np.linspace(0.0, 1.0, samples + 1)[:, None]
    a = np.asarray(a0) + t * (np.asarray(a1) - np.asarray(a0))
    b = np.asarray(b0) + t * (np.asarray(b1) - np.asarray(b0))
    return float(np.linalg.norm(a - b, axis=1).min())


def _as_fleet_of_one(request: dict[str, Any], **fleet: Any) -> dict[str, Any]:
    out = copy.deepcopy(request)
    out["uavs"] = [{"name": "solo", **out.pop("uav")}]
    if fleet:
        out["fleet"] = fleet
    return out


def _same(a: dict[str, Any], b: dict[str, Any]) -> bool:
    a, b = dict(a), dict(b)
    for key in TIMING:
        a.pop(key, None)
        b.pop(key, None)
    return json.dumps(a) == json.dumps(b)


@pytest.mark.parametrize("method", ["global", "asm"])
def test_a_fleet_of_one_is_todays_result_bit_for_bit(method: str) -> None:
    request = json.loads(PAPER.read_text())  # the paper example (planner/examples)
    request["solver"] = {"method": method}
    assert _same(plan_request(request), plan_request(_as_fleet_of_one(request)))
    fixed = {"association": {g["name"]: "solo" for g in request["groups"]}}
    assert _same(plan_request(request), plan_request(_as_fleet_of_one(request, **fixed)))


def test_a_fleet_of_one_with_kinematics_is_todays_result_bit_for_bit() -> None:
    request = paper_request(1, slots=8, duration_s=16.0, method="asm")
    request["uav"]["max_accel_mps2"] = 2.5
    today = plan_request(request)
    assert "trajectory" in today
    assert _same(today, plan_request(_as_fleet_of_one(request, bands="shared")))


def test_a_fleet_of_one_names_its_fields_as_uavs_0() -> None:
    request = _as_fleet_of_one(paper_request(0))
    request["uavs"][0]["max_power_w"] = -1
    with pytest.raises(InvalidProblem) as err:
        plan_request(request)
    assert err.value.field == "uavs[0].max_power_w"


def _two() -> dict[str, Any]:
    return fleet_request(2, 3, seed=1)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda r: r.update(uav=r["uavs"][0]), "uavs"),
        (lambda r: r.update(uavs=[]), "uavs"),
        (lambda r: r.update(uavs="a"), "uavs"),
        (lambda r: r["uavs"][1].update(name="uav1"), "uavs[1].name"),
        (lambda r: r["uavs"][1].pop("name"), "uavs[1].name"),
        (lambda r: r["uavs"][1].update(name=""), "uavs[1].name"),
        (lambda r: r["uavs"][1].update(name="x" * 65), "uavs[1].name"),
        (lambda r: r["uavs"][1].update(max_speed_mps=0), "uavs[1].max_speed_mps"),
        (lambda r: r["uavs"][0].update(altitude_m={"min": 20, "max": 30}), "uavs[0].altitude_m"),
        (lambda r: r["uavs"][1].update(speed=3), "uavs[1].speed"),
        (lambda r: r["uavs"][1].update(start_m=[-40.0, -25.0]), "uavs[1].start_m"),
        (lambda r: r["uavs"][1].update(end_m=[40.0, -25.0]), "uavs[1].end_m"),
        (lambda r: r.update(fleet=[]), "fleet"),
        (lambda r: r.update(fleet={"band": "shared"}), "fleet.band"),
        (lambda r: r.update(fleet={"bands": "tdma"}), "fleet.bands"),
        (lambda r: r.update(fleet={"min_separation_m": 0}), "fleet.min_separation_m"),
        (lambda r: r.update(fleet={"reassociate": 1}), "fleet.reassociate"),
        (lambda r: r.update(fleet={"association": "best"}), "fleet.association"),
        (
            lambda r: r.update(fleet={"association": {"g1": "uav1", "g2": "uav2", "g9": "uav1"}}),
            "fleet.association.g9",
        ),
        (
            lambda r: r.update(fleet={"association": {"g1": "uav1", "g2": "nobody", "g3": "uav1"}}),
            "fleet.association.g2",
        ),
        (
            lambda r: r.update(fleet={"association": {"g1": "uav1", "g2": "uav2"}}),
            "fleet.association.g3",
        ),
        (
            lambda r: r.update(
                fleet={
                    "association": {"g1": "uav1", "g2": "uav2", "g3": "uav1"},
                    "reassociate": True,
                }
            ),
            "fleet.reassociate",
        ),
        (lambda r: r.update(solver={"method": "paper"}), "solver.method"),
    ],
)
def test_fleet_errors_name_the_field(change: Any, field: str) -> None:
    request = _two()
    change(request)
    with pytest.raises(InvalidProblem) as err:
        plan_request(request)
    assert err.value.field == field, err.value


def test_fleet_without_uavs_is_an_error_naming_fleet() -> None:
    request = paper_request(0)
    request["fleet"] = {}
    with pytest.raises(InvalidProblem) as err:
        plan_request(request)
    assert err.value.field == "fleet"


def test_paper_refuses_a_fleet_with_its_reason() -> None:
    request = fleet_request(2, 3, method="paper")
    with pytest.raises(InvalidProblem, match="paper plans one UAV"):
        plan_request(request)


def test_rate_model_path_in_a_fleet_is_refused_by_name() -> None:
    request = _two()
    request["solver"] = {"method": "global", "rate_model": "path"}
    with pytest.raises(InvalidProblem) as err:
        plan_request(request)
    assert err.value.field == "solver.rate_model"
    assert "not built yet" in err.value.message


@pytest.mark.parametrize("bands", ["orthogonal", "shared"])
def test_a_fleet_with_kinematics_keeps_d_on_its_sampled_trajectories(bands: str) -> None:
    request = fleet_request(2, 3, seed=1, fleet={"bands": bands})
    request["horizon"] = {"duration_s": 16.0, "slots": 8}
    for uav in request["uavs"]:
        uav["max_accel_mps2"] = 2.5
    result = plan_request(request)
    check_fleet_result(request, result)
    for uav in result["uavs"]:
        assert {"velocities_mps", "trajectory"} <= set(uav)


def test_starts_closer_than_d_name_both_uavs() -> None:
    request = _two()
    request["fleet"] = {"min_separation_m": 50.0}
    with pytest.raises(InvalidProblem) as err:
        plan_request(request)
    assert err.value.field == "uavs[1].start_m"
    assert "uavs[0].start_m" in err.value.message and "uav1" in err.value.message


@pytest.mark.parametrize("bands", ["orthogonal", "shared"])
@pytest.mark.parametrize("seed", [0, 1])
def test_global_fleet_results_keep_every_rule(bands: str, seed: int) -> None:
    request = fleet_request(3, 4, seed=seed, fleet={"bands": bands})
    result = plan_request(request)
    check_fleet_result(request, result)
    assert result["method"] == "global"
    assert result["fleet"] == {
        "bands": bands,
        "min_separation_m": 10.0,
        "association": "auto",
        "reassociate": False,
    }
    assert set(result) == {
        "status", "method", "groups", "slot_duration_s", "uavs", "association",
        "rates_bps_hz", "total_rate_bps_hz", "min_separation_m", "upper_bound_bps_hz",
        "optimality_gap", "fleet", "iterations", "solve_time_s", "notes",
    }  # fmt: skip


def test_the_fleet_beats_its_best_single_uav_with_orthogonal_bands() -> None:
    request = fleet_request(3, 6, seed=2)
    fleet = plan_request(request)
    for uav in request["uavs"]:
        single = {k: v for k, v in request.items() if k != "uavs"}
        single["uav"] = {k: v for k, v in uav.items() if k != "name"}
        alone = plan_request(single)
        assert fleet["total_rate_bps_hz"] >= alone["total_rate_bps_hz"] - 1e-9


def test_a_fixed_association_is_respected() -> None:
    request = fleet_request(3, 4, seed=3)
    fixed = {"g1": "uav3", "g2": "uav3", "g3": "uav1", "g4": "uav1"}
    request["fleet"] = {"association": fixed}
    result = plan_request(request)
    check_fleet_result(request, result)
    assert all(row == ["uav3", "uav3", "uav1", "uav1"] for row in result["association"])
    assert result["uavs"][1]["total_rate_bps_hz"] == 0.0  # uav2 serves nobody
    assert result["fleet"]["association"] == fixed


def test_crossing_lanes_are_repaired_or_refused_naming_the_pair() -> None:
    request = fleet_request(2, 3, seed=4, spacing_m=20.0)
    a, b = request["uavs"]
    a["end_m"], b["end_m"] = list(b["end_m"]), list(a["end_m"])  # the straight lines cross
    request["fleet"] = {"min_separation_m": 15.0}
    try:
        result = plan_request(request)
    except Infeasible as exc:
        assert "uav1" in str(exc) and "uav2" in str(exc)
        return
    check_fleet_result(request, result)
    assert result["min_separation_m"] >= 15.0 * (1 - 1e-9)


def test_reassociate_keeps_a_valid_bound() -> None:
    request = fleet_request(2, 3, seed=5, fleet={"reassociate": True})
    result = plan_request(request)
    check_fleet_result(request, result)
    assert result["upper_bound_bps_hz"] >= result["total_rate_bps_hz"]


def test_the_bound_of_a_fleet_is_at_least_each_single_plans_total() -> None:
    # Any UAV serving every group alone is a feasible fleet plan (the others idle and,
    # here, far away): the fleet bound must not be below it.
    request = fleet_request(2, 3, seed=6, spacing_m=200.0)
    fleet = plan_request(request)
    single = {k: v for k, v in request.items() if k != "uavs"}
    single["uav"] = {k: v for k, v in request["uavs"][0].items() if k != "name"}
    assert fleet["upper_bound_bps_hz"] >= plan_request(single)["total_rate_bps_hz"] - 1e-9


def test_fleet_from_request_is_none_for_single_uavs() -> None:
    assert fleet_from_request(paper_request(0)) is None
    assert fleet_from_request(_as_fleet_of_one(paper_request(0))) is None
    assert fleet_from_request(_two()) is not None


_coord = st.floats(-100, 100, allow_nan=False)
_point = st.tuples(_coord, _coord)


@settings(max_examples=200, deadline=None)
@given(a0=_point, a1=_point, b0=_point, b1=_point)
def test_chord_distance_in_closed_form_is_the_least_of_the_samples(
    a0: Any, a1: Any, b0: Any, b1: Any
) -> None:
    exact = pair_min_distance_m(np.array(a0), np.array(a1), np.array(b0), np.array(b1))
    sampled = chord_distance(a0, a1, b0, b1, samples=2000)
    assert exact <= sampled + 1e-9
    assert sampled - exact <= 1e-3 * max(1.0, float(np.ptp(np.array([a0, a1, b0, b1]))))
    q = np.array([[a0, a1], [b0, b1]], dtype=np.float64)
    assert chord_min_distances(q)[0, 1, 0] == pytest.approx(exact, abs=1e-9)


def _tied_fleet() -> dict[str, Any]:
    """Two hovering UAVs, each exactly between two one-user groups (equal gains: the model's
    strict SIC order has no interference between them)."""
    groups = [
        {"name": f"g{i + 1}", "min_rate_bps_hz": 0.1, "users": [{"name": "u", "position_m": p}]}
        for i, p in enumerate([[-100.0, 0.0], [100.0, 0.0], [-100.0, 300.0], [100.0, 300.0]])
    ]
    uav = {"altitude_m": 100.0, "max_speed_mps": 20.0, "max_power_w": 0.1}
    return {
        "uavs": [
            {"name": "a", "start_m": [0.0, 0.0], "end_m": [0.0, 0.0], **uav},
            {"name": "b", "start_m": [0.0, 300.0], "end_m": [0.0, 300.0], **uav},
        ],
        "horizon": {"duration_s": 20.0, "slots": 4},
        "channel": {"ref_gain_db": -60.0, "noise_power_dbw": -140.0},
        "groups": groups,
    }


def test_a_plan_on_exact_gain_ties_reports_no_bound_below_its_total() -> None:
    request = _tied_fleet()
    result = plan_request(request)
    check_fleet_result(request, result)  # bound None or >= total
    if result["upper_bound_bps_hz"] is None:
        assert any("equal gain" in note or "below" in note for note in result["notes"])


def test_a_uav_hovering_on_its_only_user_plans() -> None:
    # The single-UAV planner's refinement radius was 0 there (a box of no size).
    request = _tied_fleet()
    single = {k: v for k, v in request.items() if k != "uavs"}
    single["uav"] = {k: v for k, v in request["uavs"][0].items() if k != "name"}
    single["uav"]["start_m"] = single["uav"]["end_m"] = [-100.0, 0.0]
    single["groups"] = request["groups"][:1]
    result = plan_request(single)
    assert result["breaking_points_m"][1] == [-100.0, 0.0]


def test_fleet_platform_from_request_reads_a_session_request() -> None:
    from planner import OnlineConfig
    from planner.fleet import fleet_platform_from_request
    from planner.online.config import SESSION_KEYS

    request = _two()
    del request["solver"]
    request["policy"] = "greedy"
    for group in request["groups"]:
        del group["users"]
    platform = fleet_platform_from_request(request, top_keys=SESSION_KEYS)
    assert platform is not None
    assert platform.names == ("uav1", "uav2") and len(platform.platforms) == 2
    assert platform.platforms[1].start_m.tolist() == request["uavs"][1]["start_m"]
    assert [g["name"] for g in platform.groups] == ["g1", "g2", "g3"]
    one = copy.deepcopy(request)
    one["uavs"] = one["uavs"][:1]
    assert fleet_platform_from_request(one, top_keys=SESSION_KEYS) is None
    config = OnlineConfig.from_request(one)  # a fleet of one is today's session
    assert config.start_m.tolist() == one["uavs"][0]["start_m"]
