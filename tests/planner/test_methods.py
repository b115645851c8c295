"""Every method on the paper's scenarios: constraints, model agreement, monotone histories."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from planner import plan, plan_request, problem_from_request
from tests.planner.conftest import paper_request
from tests.utils.reference import check_result

EXAMPLES = Path(__file__).resolve().parents[2] / "planner" / "examples"


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("method", ["global", "asm"])
def test_fast_methods_satisfy_every_constraint(method: str, seed: int) -> None:
    request = paper_request(seed, method=method)
    result = plan_request(request)
    check_result(request, result)
    history = [it["total_rate_bps_hz"] for it in result["iterations"]]
    assert all(b >= a - 1e-9 for a, b in itertools.pairwise(history)), history
    assert history[-1] == pytest.approx(result["total_rate_bps_hz"], rel=1e-12)
    assert result["status"] in ("converged", "iteration_limit")
    assert result["slot_duration_s"] == pytest.approx(10.0 / 6)
    assert result["altitude_m"] == 25.0


def test_paper_method_on_a_small_instance() -> None:
    small = {
        "groups": 2,
        "users": 3,
        "slots": 4,
        "duration_s": 8.0,
        "start": (-30.0, 0.0),
        "end": (30.0, 0.0),
    }
    request = paper_request(11, method="paper", **small)
    request["solver"]["max_iterations"] = 4
    result = plan_request(request)
    check_result(request, result)
    history = [it["total_rate_bps_hz"] for it in result["iterations"]]
    assert len(history) == 5 and history[-1] > history[0]  # it moved, within the cap
    assert result["status"] == "iteration_limit"
    assert all(b >= a - 1e-9 for a, b in itertools.pairwise(history))
    fast = plan_request(paper_request(11, method="global", **small))
    assert fast["total_rate_bps_hz"] >= result["total_rate_bps_hz"] - 1e-9


@pytest.mark.parametrize("seed", range(3))
def test_global_is_at_least_asm_and_below_its_bound(seed: int) -> None:
    g = plan(problem_from_request(paper_request(seed, method="global")))
    a = plan(problem_from_request(paper_request(seed, method="asm")))
    # Relative: global's refinement itself stops at gains below 1e-9 of the total (plan.py).
    assert g.total_rate_bps_hz >= a.total_rate_bps_hz * (1.0 - 1e-9)
    assert g.upper_bound_bps_hz is not None
    assert g.total_rate_bps_hz <= g.upper_bound_bps_hz + 1e-9
    assert a.upper_bound_bps_hz is None


def test_tracks_and_fixed_users_mix() -> None:
    request = json.loads((EXAMPLES / "issue.json").read_text())
    result = plan_request(request)
    check_result(request, result)


def test_mobile_users_with_known_tracks() -> None:
    request = paper_request(2, slots=6, duration_s=12.0)
    rng = np.random.default_rng(0)
    for group in request["groups"]:
        for user in group["users"]:
            start = np.array(user.pop("position_m"))
            steps = rng.uniform(-3, 3, size=(6, 2)) * 2.0
            user["track_m"] = (start + np.cumsum(steps, axis=0)).tolist()
    result = plan_request(request)
    check_result(request, result)


def test_end_exactly_reachable_gives_the_straight_line() -> None:
    request = paper_request(4, start=(-50.0, 0.0), end=(50.0, 0.0))  # 100 m in 10 s at 10 m/s
    result = plan_request(request)
    check_result(request, result)
    q = np.array(result["breaking_points_m"])
    np.testing.assert_allclose(q[:, 1], 0.0, atol=1e-6)


def test_single_slot() -> None:
    request = paper_request(6, slots=1, duration_s=10.0)
    result = plan_request(request)
    check_result(request, result)
    assert len(result["breaking_points_m"]) == 2


@pytest.mark.parametrize("seed", range(3))
def test_asm_alternation_against_a_rival(seed: int) -> None:
    """A rival far above stops the alternation after one iteration; one far below changes
    nothing (the same iterates as without a rival)."""
    from planner.alternation.alternate import Rival, alternate
    from planner.evaluation import evaluate, straight_line

    problem = problem_from_request(paper_request(seed, method="asm"))
    line = evaluate(problem, straight_line(problem))
    free = alternate(problem, line.breaking_points_m, line.power_w, "asm", 20)
    assert len(free.history) > 2
    far = line.breaking_points_m + 1e3
    below = alternate(
        problem, line.breaking_points_m, line.power_w, "asm", 20, rival=Rival(0.0, far, 1.0)
    )
    assert below.history == free.history
    top = 2 * free.history[-1]
    above = alternate(
        problem, line.breaking_points_m, line.power_w, "asm", 20, rival=Rival(top, far, 1.0)
    )
    assert above.history == free.history[:2]
    assert not above.converged
    # Its own end as the rival, just above its total: it stops once within the radius.
    end = free.evaluation.breaking_points_m
    near = Rival(free.history[-1] + 1e-12, end, 1e3)
    stopped = alternate(problem, line.breaking_points_m, line.power_w, "asm", 20, rival=near)
    assert stopped.history == free.history[:2]


def test_asm_alternation_from_a_given_evaluation_is_the_same() -> None:
    from planner.alternation.alternate import alternate
    from planner.evaluation import evaluate, straight_line

    problem = problem_from_request(paper_request(1, method="asm"))
    line = evaluate(problem, straight_line(problem))
    fresh = alternate(problem, line.breaking_points_m, line.power_w, "asm", 20)
    given = alternate(
        problem, line.breaking_points_m, line.power_w, "asm", 20, evaluated=line
    )
    assert given.history == fresh.history
    assert np.array_equal(given.evaluation.breaking_points_m, fresh.evaluation.breaking_points_m)
