"""Issue 21: ``solver.rate_model: path`` with kinematics optimises the path-averaged total.

Each result is checked independently: the trajectory by the suite's kinematic checker
(every limit at and between the samples, p(n tau) = q[n], the start and end states), the
path-averaged rates recomputed from the samples with the reference rates, the minimum rates
on those averages, the airspace clearance of the samples and the energy along them.  The
baseline is what ``path`` did before the search: the breaking-point plan's trajectory with
the path powers chosen again (:func:`planner.path_model.slot_path`).
"""

from __future__ import annotations

import copy
import re
from typing import Any

import numpy as np
import pytest

from planner.path_model import KIN_SEARCH_MAX_FITS, slot_path
from planner.plan import plan_request
from planner.problem import problem_from_request
from tests.planner.conftest import paper_request
from tests.planner.kinematics.test_budget_kinematics import _energy_along
from tests.planner.kinematics.test_rate_model import _path_rates
from tests.utils.kinematics_check import check_clearance, check_trajectory


def _request(method: str, seed: int, jerk: float | None) -> dict[str, Any]:
    r = paper_request(seed, slots=8, duration_s=16.0, method=method)
    r["uav"]["max_accel_mps2"] = 2.5
    if jerk is not None:
        r["uav"]["max_jerk_mps3"] = jerk
    return r


def _slot_samples(result: dict[str, Any], slots: int) -> np.ndarray:
    traj = np.asarray(result["trajectory"]["position_m"])
    m = (len(traj) - 1) // slots
    return np.stack([traj[n * m : n * m + m + 1] for n in range(slots)])


def _baseline(request: dict[str, Any]) -> float:
    """The re-chosen-powers baseline: the breaking-point plan's trajectory, path powers."""
    return _baselines(request)[0]


def _baselines(request: dict[str, Any]) -> tuple[float, float]:
    """The re-chosen-powers baseline, and the breaking-point plan's own path total."""
    plain = copy.deepcopy(request)
    plain["solver"].pop("rate_model", None)
    result = plan_request(plain)
    problem = problem_from_request(plain)
    q = np.asarray(result["breaking_points_m"])
    _, rates = slot_path(problem, q, _slot_samples(result, problem.slots))
    return float(rates.sum()), float(result["path_total_rate_bps_hz"])


def _check_path_result(request: dict[str, Any], result: dict[str, Any]) -> np.ndarray:
    uav = request["uav"]
    slots = request["horizon"]["slots"]
    check_trajectory(
        result["trajectory"],
        result["breaking_points_m"],
        result["velocities_mps"],
        request["horizon"]["duration_s"] / slots,
        uav["max_speed_mps"],
        uav["max_accel_mps2"],
        uav.get("max_jerk_mps3"),
        uav.get("start_velocity_mps", [0.0, 0.0]),
        uav.get("end_velocity_mps", [0.0, 0.0]),
    )
    np.testing.assert_allclose(result["breaking_points_m"][-1], uav["end_m"], atol=1e-9)
    independent = _path_rates(request, result, _slot_samples(result, slots))
    np.testing.assert_allclose(result["path_rates_bps_hz"], independent, rtol=1e-9, atol=1e-12)
    assert result["path_total_rate_bps_hz"] == pytest.approx(independent.sum(), rel=1e-12)
    minimum = request["groups"][0]["min_rate_bps_hz"]
    assert independent.min() >= minimum - 1e-9  # the minimum rates hold for the averages
    assert np.asarray(result["power_w"]).sum(axis=1).max() <= uav["max_power_w"] * (1 + 1e-9)
    assert result["upper_bound_bps_hz"] is None
    return independent


@pytest.mark.parametrize("method", ["global", "asm"])
@pytest.mark.parametrize("jerk", [None, 5.0])
@pytest.mark.parametrize("seed", [1, 2])
def test_the_path_total_never_falls_below_the_rechosen_powers_baseline(
    method: str, jerk: float | None, seed: int
) -> None:
    request = _request(method, seed, jerk)
    request["solver"]["rate_model"] = "path"
    result = plan_request(copy.deepcopy(request))
    independent = _check_path_result(request, result)
    rechosen, own = _baselines(request)
    assert independent.sum() >= rechosen - 1e-9
    # the breaking-point plan's path total (its own powers, where they keep the path
    # minimums) is not beaten by the path model's start either
    plain = copy.deepcopy(request)
    plain["solver"].pop("rate_model")
    plain_result = plan_request(plain)
    plain_path = _path_rates(plain, plain_result, _slot_samples(plain_result, 8))
    if plain_path.min() >= request["groups"][0]["min_rate_bps_hz"]:
        assert independent.sum() >= own - 1e-9
    note = next(n for n in result["notes"] if n.startswith("rate_model path"))
    refits = int(re.search(r"\((\d+) refits", note).group(1))  # type: ignore[union-attr]
    assert 0 < refits <= KIN_SEARCH_MAX_FITS


def test_the_search_gains_on_the_paper_instance() -> None:
    """Not only no loss: on this instance the search moves the curve and gains."""
    request = _request("asm", 1, None)
    request["solver"]["rate_model"] = "path"
    result = plan_request(copy.deepcopy(request))
    independent = _check_path_result(request, result)
    assert independent.sum() > _baseline(request) * (1 + 1e-4)


@pytest.mark.parametrize("method", ["global", "asm"])
def test_every_candidate_keeps_the_airspace_clear(method: str) -> None:
    request = paper_request(1, slots=10, duration_s=20.0, method=method)
    zone = {"center_m": [0.0, 5.0], "radius_m": 8.0}
    request["airspace"] = {"no_fly": [zone], "margin_m": 1.0}
    request["uav"]["max_accel_mps2"] = 2.5
    request["solver"]["rate_model"] = "path"
    result = plan_request(copy.deepcopy(request))
    _check_path_result(request, result)
    sag = 2.5 * result["trajectory"]["dt_s"] ** 2 / 8
    assert check_clearance(result["trajectory"]["position_m"], [zone], sag) >= 1.0
    assert result["airspace_clearance_m"] >= 1.0 - 1e-9
    assert _baseline(request) <= result["path_total_rate_bps_hz"] + 1e-9


def test_an_energy_budget_holds_along_the_searched_trajectory() -> None:
    request = _request("global", 2, None)  # a seed whose free search flies faster
    request["solver"]["rate_model"] = "path"
    free = plan_request(copy.deepcopy(request))
    plain = copy.deepcopy(request)
    plain["solver"].pop("rate_model")
    used = plan_request(plain)["propulsion_energy_j"]
    # a budget the breaking-point trajectory keeps and the free search would break
    budget = 1.0005 * used
    assert free["propulsion_energy_j"] > budget
    request["uav"]["energy_budget_j"] = budget
    result = plan_request(copy.deepcopy(request))
    _check_path_result(request, result)
    assert _energy_along(result["trajectory"]) <= budget * (1 + 1e-9)
    assert result["propulsion_energy_j"] <= budget * (1 + 1e-9)
    assert result["path_total_rate_bps_hz"] >= _baseline(request) - 1e-9


def test_a_moving_start_and_a_free_end_hold_for_the_searched_trajectory() -> None:
    request = _request("asm", 1, None)
    request["uav"].update({"start_velocity_mps": [5.0, 0.0], "end_velocity_mps": None})
    request["solver"]["rate_model"] = "path"
    result = plan_request(copy.deepcopy(request))
    independent = _check_path_result(request, result)  # start velocity checked, end free
    assert independent.sum() >= _baseline(request) - 1e-9
