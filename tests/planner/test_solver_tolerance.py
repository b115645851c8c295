"""The stored-result comparison of solver outputs: wide enough for a solver's drift, no wider."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest

import planner.alternation._socp as socp
import planner.paper._dc as paper_dc
from planner import plan_request
from tests.utils.solver_tolerance import assert_result_close, for_method

BASELINE = Path(__file__).parent / "data" / "baseline_before_issue12.json"


def _stored(case: str) -> tuple[dict[str, Any], dict[str, Any]]:
    stored = json.loads(BASELINE.read_text())[case]
    want = dict(stored["result"])
    want.pop("upper_bound_bps_hz")  # tightened since the baseline (test_energy checks it)
    return stored["request"], want


@pytest.mark.parametrize("case", ["paper3_asm", "paper3_paper"])
def test_a_solver_ten_times_less_accurate_still_compares_equal(
    case: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # What a solver release can do: stop at another point within its accuracy.
    loose = 1e-7
    monkeypatch.setattr(socp, "TOL_GAP", loose)
    monkeypatch.setattr(socp, "TOL_FEAS", loose)
    # paper's GP and D.C. steps both take the settings from paper_dc.first_acceptable.
    attempts = ({"tol_gap_abs": loose, "tol_gap_rel": loose, "tol_feas": loose},)
    monkeypatch.setattr(paper_dc, "CLARABEL_ATTEMPTS", attempts + paper_dc.CLARABEL_ATTEMPTS[1:])
    request, want = _stored(case)
    got = plan_request(copy.deepcopy(request))
    assert got["breaking_points_m"] != want["breaking_points_m"]  # it did move
    assert_result_close(got, want, want["method"])


@pytest.mark.parametrize("field", ["breaking_points_m", "power_w", "rates_bps_hz"])
@pytest.mark.parametrize("method", ["asm", "paper"])
def test_a_move_past_the_tolerance_is_caught(field: str, method: str) -> None:
    _, want = _stored(f"paper3_{method}")
    tol = for_method(method)
    step = {"breaking_points_m": tol.position_m, "power_w": tol.power_w}.get(
        field, tol.rate_bps_hz
    )
    got = copy.deepcopy(want)
    row = got[field][1]
    row[0] += 0.9 * step
    assert_result_close(got, want, method)  # inside: equal
    row[0] += 0.2 * step
    with pytest.raises(AssertionError, match=field):
        assert_result_close(got, want, method)
    total = dict(want, total_rate_bps_hz=want["total_rate_bps_hz"] * (1 + 2 * tol.total_rtol))
    with pytest.raises(AssertionError, match="total_rate"):
        assert_result_close(total, want, method)
