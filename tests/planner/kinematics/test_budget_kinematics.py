"""Issue 12 + 21: an energy budget with kinematics is kept along the kinematic trajectory."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest

from planner.energy import DEFAULT_PROPULSION
from planner.errors import Infeasible, InvalidProblem
from planner.plan import plan_request
from tests.planner.conftest import paper_request
from tests.planner.kinematics.test_kinematics import _check_result


def _request(method: str) -> dict[str, Any]:
    r = paper_request(1, slots=8, duration_s=16.0, method=method)
    r["uav"]["max_accel_mps2"] = 2.5
    return r


def _energy_along(traj: dict[str, Any]) -> float:
    """Independent: the propulsion model integrated over the samples (trapezoid, all of T)."""
    speeds = np.linalg.norm(np.asarray(traj["velocity_mps"]), axis=1)
    power = DEFAULT_PROPULSION.power_w(speeds)
    return float(np.trapezoid(power, dx=traj["dt_s"]))


@pytest.mark.parametrize("method", ["global", "asm"])
def test_a_budget_is_kept_along_the_kinematic_trajectory(method: str) -> None:
    request = _request(method)
    free = plan_request(copy.deepcopy(request))
    used = free["propulsion_energy_j"]
    assert used == pytest.approx(_energy_along(free["trajectory"]), rel=1e-9)
    request["uav"]["energy_budget_j"] = 1.0005 * used
    result = plan_request(copy.deepcopy(request))
    budget = request["uav"]["energy_budget_j"]
    assert result["propulsion_energy_j"] <= budget * (1 + 1e-9)
    assert _energy_along(result["trajectory"]) <= budget * (1 + 1e-9)
    _check_result(request, result)
    assert np.asarray(result["rates_bps_hz"]).min() >= 0.25 - 1e-9
    assert any("keeps the budget" in n for n in result["notes"])


def test_a_budget_the_trajectory_breaks_is_refused_naming_the_field() -> None:
    # Binding on the chords and along the curve: the path's energy is dominated by the slow
    # start and stop, which a tighter chord budget does not move.
    request = _request("global")
    free = plan_request(copy.deepcopy(request))
    request["uav"]["energy_budget_j"] = 0.985 * free["propulsion_energy_j"]
    with pytest.raises(InvalidProblem) as err:
        plan_request(copy.deepcopy(request))
    assert err.value.field == "uav.energy_budget_j"
    assert "along the kinematic trajectory" in str(err.value)


def test_a_loose_budget_changes_nothing() -> None:
    request = _request("global")
    free = plan_request(copy.deepcopy(request))
    request["uav"]["energy_budget_j"] = 10.0 * free["propulsion_energy_j"]
    result = plan_request(copy.deepcopy(request))
    assert result["breaking_points_m"] == free["breaking_points_m"]
    assert result["propulsion_energy_j"] == free["propulsion_energy_j"]


def test_a_budget_below_any_plan_is_infeasible() -> None:
    request = _request("global")
    request["uav"]["energy_budget_j"] = 1.0
    with pytest.raises(Infeasible):
        plan_request(copy.deepcopy(request))


def test_an_altitude_range_with_kinematics_stays_refused_naming_the_field() -> None:
    request = _request("global")
    request["uav"]["altitude_m"] = {"min": 20.0, "max": 40.0}
    request["uav"]["max_climb_mps"] = 2.0
    with pytest.raises(InvalidProblem) as err:
        plan_request(copy.deepcopy(request))
    assert err.value.field == "uav.altitude_m"
    assert "vertical kinematics" in str(err.value)
