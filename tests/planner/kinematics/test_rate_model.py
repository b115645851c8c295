"""Issue 21: ``solver.rate_model`` — path-averaged rates, recomputed independently."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest

from planner.errors import InvalidProblem
from planner.plan import plan_request
from tests.planner.conftest import paper_request
from tests.utils.reference import rates as reference_rates
from tests.utils.reference import slot_users


def _path_rates(request: dict[str, Any], result: dict[str, Any], samples: np.ndarray) -> np.ndarray:
    """(N, G): trapezoid means of the reference rates at ``samples`` (N, K, 2) with the
    result's powers."""
    out = []
    for n, slot in enumerate(samples, start=1):
        users = slot_users(request, n)
        values = np.array(
            [
                reference_rates(
                    p,
                    users,
                    result["power_w"][n - 1],
                    request["uav"]["altitude_m"],
                    request["channel"]["ref_gain_db"],
                    request["channel"]["noise_power_dbw"],
                )
                for p in slot
            ]
        )
        out.append((values.sum(0) - 0.5 * (values[0] + values[-1])) / (len(values) - 1))
    return np.array(out)


@pytest.mark.parametrize("method", ["global", "asm"])
def test_path_model_without_kinematics_along_the_chords(method: str) -> None:
    request = paper_request(1, slots=8, duration_s=16.0, method=method)
    base = plan_request(copy.deepcopy(request))
    assert "path_rates_bps_hz" not in base  # the default model adds no key
    request["solver"]["rate_model"] = "path"
    result = plan_request(copy.deepcopy(request))
    assert "velocities_mps" not in result and "trajectory" not in result
    q = np.asarray(result["breaking_points_m"])
    m = 20  # tau = 2 s: 20 samples of 0.1 s
    s = np.arange(m + 1) / m
    chords = q[:-1, None, :] + s[None, :, None] * (q[1:] - q[:-1])[:, None, :]
    independent = _path_rates(request, result, chords)
    np.testing.assert_allclose(result["path_rates_bps_hz"], independent, rtol=1e-9, atol=1e-12)
    assert independent.min() >= 0.25 - 1e-9  # the minimum rates hold for the path averages
    assert result["path_total_rate_bps_hz"] == pytest.approx(independent.sum())
    assert result["upper_bound_bps_hz"] is None
    assert np.all(np.linalg.norm(np.diff(q, axis=0), axis=1) <= 10.0 * 2.0 * (1 + 1e-9))
    # the search starts from the breaking-point plan: its chord average with path powers is
    # what it improves on (the note reports both)
    assert "->" in result["notes"][-1]


def test_path_model_with_kinematics_along_the_curve() -> None:
    request = paper_request(1, slots=8, duration_s=16.0, method="asm")
    request["uav"]["max_accel_mps2"] = 2.5
    request["solver"]["rate_model"] = "path"
    result = plan_request(copy.deepcopy(request))
    traj = np.asarray(result["trajectory"]["position_m"])
    m = 20
    slots = np.stack([traj[n * m : n * m + m + 1] for n in range(8)])
    independent = _path_rates(request, result, slots)
    np.testing.assert_allclose(result["path_rates_bps_hz"], independent, rtol=1e-9, atol=1e-12)
    assert independent.min() >= 0.25 - 1e-9


def test_path_model_refused_for_paper_and_bad_name() -> None:
    request = paper_request(1, slots=8, duration_s=16.0, method="paper")
    request["solver"]["rate_model"] = "path"
    with pytest.raises(InvalidProblem) as err:
        plan_request(request)
    assert err.value.field == "solver.rate_model"
    request["solver"] = {"method": "asm", "rate_model": "chords"}
    with pytest.raises(InvalidProblem) as err:
        plan_request(request)
    assert err.value.field == "solver.rate_model"
