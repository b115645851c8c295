"""Issue 25 with issue 21: fleets where some or every UAV has kinematics, by ``global`` and
``asm``; separation along the sampled trajectories (a UAV without kinematics sampled on its
chords), every result through the independent check (tests/utils/fleet_check.py)."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import HealthCheck, assume, event, given, note, settings
from hypothesis import strategies as st

from planner import plan_request
from planner.errors import Infeasible, InvalidProblem
from tests.planner.fleet.requests import fleet_request
from tests.planner.fleet.test_separation_properties import fleet_requests
from tests.utils.fleet_check import check_fleet_result, least_separation_m


def _kinematic(method: str, bands: str, which: tuple[int, ...], seed: int = 1) -> dict[str, Any]:
    request = fleet_request(2, 3, seed=seed, fleet={"bands": bands}, method=method)
    request["horizon"] = {"duration_s": 16.0, "slots": 8}
    for k in which:
        request["uavs"][k]["max_accel_mps2"] = 2.5
    return request


@pytest.mark.parametrize("method", ["global", "asm"])
@pytest.mark.parametrize("bands", ["orthogonal", "shared"])
def test_a_mixed_fleet_is_planned_with_trajectories_where_there_are_kinematics(
    method: str, bands: str
) -> None:
    request = _kinematic(method, bands, which=(0,))
    result = plan_request(request)
    check_fleet_result(request, result)
    assert {"velocities_mps", "trajectory"} <= set(result["uavs"][0])
    assert "trajectory" not in result["uavs"][1]  # today's shape for a UAV without
    least, where = least_separation_m(result)
    assert "sample" in where or "slot" in where
    assert result["min_separation_m"] == pytest.approx(least, rel=1e-9)


@pytest.mark.parametrize("bands", ["orthogonal", "shared"])
def test_the_fleet_asm_plans_kinematics_on_every_uav(bands: str) -> None:
    request = _kinematic("asm", bands, which=(0, 1))
    result = plan_request(request)
    check_fleet_result(request, result)
    assert all("trajectory" in uav for uav in result["uavs"])
    assert result["method"] == "asm"
    assert any("kinematics: trajectories fitted" in note for note in result["notes"])


def test_a_kinematic_asm_fleet_on_crossing_lanes_stays_apart_on_its_samples() -> None:
    request = fleet_request(2, 3, seed=4, spacing_m=20.0, method="asm")
    a, b = request["uavs"]
    a["end_m"], b["end_m"] = list(b["end_m"]), list(a["end_m"])
    request["horizon"] = {"duration_s": 16.0, "slots": 8}
    request["fleet"] = {"min_separation_m": 12.0}
    for uav in request["uavs"]:
        uav["max_accel_mps2"] = 2.5
    result = plan_request(request)
    check_fleet_result(request, result)
    assert result["min_separation_m"] >= 12.0 * (1 - 1e-9)


@pytest.mark.parametrize("method", ["global", "asm"])
def test_a_mixed_fleet_on_crossing_lanes_stays_apart_on_the_samples(method: str) -> None:
    request = fleet_request(2, 3, seed=4, spacing_m=20.0, method=method)
    a, b = request["uavs"]
    a["end_m"], b["end_m"] = list(b["end_m"]), list(a["end_m"])
    request["horizon"] = {"duration_s": 16.0, "slots": 8}
    request["fleet"] = {"min_separation_m": 12.0}
    a["max_accel_mps2"] = 2.5  # b flies chords, sampled at a's instants for the check
    result = plan_request(request)
    check_fleet_result(request, result)
    assert result["min_separation_m"] >= 12.0 * (1 - 1e-9)


def test_an_energy_budget_with_kinematics_in_the_fleet_asm_is_refused_by_name() -> None:
    request = _kinematic("asm", "orthogonal", which=(0, 1))
    request["uavs"][1]["energy_budget_j"] = 1e6
    with pytest.raises(InvalidProblem) as err:
        plan_request(request)
    assert err.value.field == "uavs[1].energy_budget_j"
    assert "global" in err.value.message


@settings(
    max_examples=12,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
@given(
    fleet=fleet_requests(),
    which=st.lists(st.booleans(), min_size=3, max_size=3),
    method=st.sampled_from(["global", "asm"]),
)
def test_random_fleets_with_kinematics_on_some_uavs_keep_d_on_their_samples(
    fleet: dict[str, Any], which: list[bool], method: str
) -> None:
    assume(any(which[: len(fleet["uavs"])]))
    for uav, kinematic in zip(fleet["uavs"], which, strict=False):
        if kinematic:
            uav["max_accel_mps2"] = 6.0
    fleet["solver"] = {"method": method}
    note(repr(fleet))
    try:
        result = plan_request(fleet)
    except Infeasible as exc:
        event("refused")
        assert str(exc)
        return
    event("planned")
    check_fleet_result(fleet, result)
