"""The paper's inner procedures: SCA-GP trajectory and SCA-D.C. power (planner.paper._gp, _dc).

Instances are the paper's scenario (tests/planner/conftest.py) at small sizes.
The GP is slow to compile (about 1.5 s per step), so each GP instance is run
once per module and its iterates are shared by the tests.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any

import numpy as np
import pytest

from planner.alternation.alternate import paper_initial_power
from planner.errors import InvalidProblem
from planner.evaluation import straight_line, trajectory_gains
from planner.model import BoolArray, FloatArray, rates_bps_hz, segment_lengths
from planner.paper._dc import dc_iterates, dc_power_step
from planner.paper._gp import gp_iterates, gp_trajectory_step
from planner.power import optimal_power
from planner.problem import Problem, problem_from_request
from tests.planner.conftest import paper_request

SPEED_RTOL = 1e-9  # as planner.evaluation.is_feasible
RATE_ATOL = 1e-12
EPS1_M, EPS2_W = 1e-2, 1e-3


def make_problem(
    seed: int, slots: int, groups: int, users: int, absent: tuple[int, int] | None = None
) -> Problem:
    """The paper's scenario; ``absent = (slot row, group)`` empties one group in one slot."""
    problem = problem_from_request(paper_request(seed, groups=groups, users=users, slots=slots))
    if absent is None:
        return problem
    present: BoolArray = problem.present.copy()
    present[absent] = False
    return dataclasses.replace(problem, present=present)


def model_kwargs(problem: Problem) -> dict[str, Any]:
    return {
        "altitude_m": problem.altitude_m,
        "gamma0": problem.gamma0,
        "max_step_m": problem.max_step_m,
        "min_rate_bps_hz": problem.min_rate_bps_hz,
    }


def frozen_order_rates(
    problem: Problem, q: FloatArray, q_order: FloatArray, power_w: FloatArray
) -> FloatArray:
    """Rates (N, G) at ``q`` under the SIC order (strict >) of the gains at ``q_order``."""
    gains, order_gains = trajectory_gains(problem, q), trajectory_gains(problem, q_order)
    out = np.zeros_like(power_w)
    for n, g in itertools.product(*map(range, power_w.shape)):
        interferers = sum(
            power_w[n, j] for j in range(power_w.shape[1]) if order_gains[n, j] > order_gains[n, g]
        )
        out[n, g] = np.log2(1.0 + power_w[n, g] * gains[n, g] / (gains[n, g] * interferers + 1.0))
    return out


def frozen_value(
    problem: Problem, q: FloatArray, q_order: FloatArray, power_w: FloatArray
) -> float:
    return float(frozen_order_rates(problem, q, q_order, power_w).sum())


def assert_trajectory_feasible(
    problem: Problem, q: FloatArray, q_order: FloatArray, power_w: FloatArray
) -> None:
    np.testing.assert_array_equal(q[[0, -1]], [problem.start_m, problem.end_m])
    assert np.all(segment_lengths(q) <= problem.max_step_m * (1.0 + SPEED_RTOL)), segment_lengths(q)
    short = problem.min_rate_bps_hz - frozen_order_rates(problem, q, q_order, power_w)
    assert np.all(short[problem.present] <= RATE_ATOL), short.max()


GP_CASES = {
    "N5-G3-U4": (3, 5, 3, 4, None),
    "N4-G2-U5-one-empty": (8, 4, 2, 5, (1, 0)),
}


@pytest.fixture(scope="module", params=list(GP_CASES), ids=list(GP_CASES))
def gp_run(request: pytest.FixtureRequest) -> dict[str, Any]:
    """A GP step from the straight line with slack: its iterates until eps1, and the result."""
    problem = make_problem(*GP_CASES[request.param])
    q0 = straight_line(problem)
    p0 = paper_initial_power(problem, q0)
    args = (q0, p0, problem.users_m, problem.present)
    history = [q0]
    for q in itertools.islice(gp_iterates(*args, **model_kwargs(problem)), 30):
        history.append(q)
        if np.linalg.norm(q - history[-2]) <= EPS1_M:
            break
    result = gp_trajectory_step(*args, **model_kwargs(problem), tol_m=EPS1_M, max_iterations=30)
    return {"problem": problem, "power": p0, "history": history, "result": result}


def test_gp_iterates_keep_the_speed_limit_end_points_and_frozen_order_qos(
    gp_run: dict[str, Any],
) -> None:
    problem, power, history = gp_run["problem"], gp_run["power"], gp_run["history"]
    assert len(history) > 2
    for q in history[1:]:
        assert_trajectory_feasible(problem, q, history[0], power)


def test_gp_iterates_never_lower_the_fixed_power_frozen_order_sum_rate(
    gp_run: dict[str, Any],
) -> None:
    problem, power, history = gp_run["problem"], gp_run["power"], gp_run["history"]
    values = [frozen_value(problem, q, history[0], power) for q in history]
    assert all(b >= a - 1e-9 * abs(a) for a, b in itertools.pairwise(values)), np.diff(values)
    # The straight line is far from stationary: the step gains more than 0.3 bit/s/Hz.
    assert values[-1] >= values[0] + 0.3, values


def test_gp_step_converges_to_the_last_iterate(gp_run: dict[str, Any]) -> None:
    history, result = gp_run["history"], gp_run["result"]
    assert result.converged
    assert result.iterations == len(history) - 1 <= 20
    np.testing.assert_allclose(result.breaking_points_m, history[-1], rtol=0, atol=1e-9)
    assert np.linalg.norm(history[-1] - history[-2]) <= EPS1_M


def test_gp_step_from_a_tight_start_stays_feasible_and_no_worse(gp_run: dict[str, Any]) -> None:
    """Start at the GP's result with the closed-form power: all rates but one at the minimum."""
    problem = gp_run["problem"]
    q1 = gp_run["result"].breaking_points_m
    p1 = optimal_power(
        trajectory_gains(problem, q1), problem.min_rate_bps_hz, problem.max_power_w
    ).power_w
    result = gp_trajectory_step(q1, p1, problem.users_m, problem.present, **model_kwargs(problem))
    assert result.iterations >= 1
    assert_trajectory_feasible(problem, result.breaking_points_m, q1, p1)
    start = frozen_value(problem, q1, q1, p1)
    assert frozen_value(problem, result.breaking_points_m, q1, p1) >= start - 1e-9 * start
    if not result.converged:  # the documented outcome when no solve is acceptable
        np.testing.assert_array_equal(result.breaking_points_m, q1)


def test_gp_step_with_the_end_exactly_reachable_returns_the_straight_line() -> None:
    problem = problem_from_request(
        paper_request(2, groups=2, users=3, slots=4, start=(-50.0, 0.0), end=(50.0, 0.0))
    )
    q0 = straight_line(problem)
    p0 = paper_initial_power(problem, q0)
    result = gp_trajectory_step(q0, p0, problem.users_m, problem.present, **model_kwargs(problem))
    np.testing.assert_array_equal(result.breaking_points_m, q0)
    assert (result.iterations, result.converged) == (1, False)


def test_gp_step_rejects_an_infeasible_start_and_skips_a_single_slot() -> None:
    problem = make_problem(0, 4, 2, 3)
    q0 = straight_line(problem)
    p0 = paper_initial_power(problem, q0)
    too_far = q0.copy()
    too_far[1] = q0[0] + [0.0, problem.max_step_m * 1.01]
    with pytest.raises(InvalidProblem, match="S_max"):
        gp_trajectory_step(too_far, p0, problem.users_m, problem.present, **model_kwargs(problem))
    single = make_problem(0, 1, 2, 3)
    q_single = straight_line(single)
    p_single = paper_initial_power(single, q_single)
    result = gp_trajectory_step(
        q_single, p_single, single.users_m, single.present, **model_kwargs(single)
    )
    np.testing.assert_array_equal(result.breaking_points_m, q_single)
    assert (result.iterations, result.converged) == (0, True)


DC_CASES = {
    "paper-N6-G3-U5": (0, 6, 3, 5, None),
    "N5-G3-U4": (4, 5, 3, 4, None),
    "N4-G3-U3-one-empty": (5, 4, 3, 3, (2, 1)),
}


def dc_instance(case: str) -> tuple[Problem, FloatArray, FloatArray, float]:
    """Gains on the straight line, the ASM's start power (with slack), the closed-form optimum."""
    problem = make_problem(*DC_CASES[case])
    q = straight_line(problem)
    gains = trajectory_gains(problem, q)
    optimum = optimal_power(gains, problem.min_rate_bps_hz, problem.max_power_w)
    assert np.all(optimum.feasible)
    return problem, gains, paper_initial_power(problem, q), float(optimum.value_bps_hz.sum())


def assert_power_feasible(problem: Problem, gains: FloatArray, power_w: FloatArray) -> None:
    assert np.all(power_w >= 0.0)
    assert np.all(power_w[gains <= 0.0] == 0.0)
    assert np.all(power_w.sum(axis=1) <= problem.max_power_w * (1.0 + 1e-12))
    short = problem.min_rate_bps_hz - rates_bps_hz(gains, power_w)
    assert np.all(short[gains > 0.0] <= RATE_ATOL), short.max()


@pytest.mark.parametrize("case", list(DC_CASES))
def test_dc_iterates_are_feasible_monotone_and_below_the_closed_form(case: str) -> None:
    problem, gains, p0, optimum = dc_instance(case)
    iterates = dc_iterates(
        gains, p0, min_rate_bps_hz=problem.min_rate_bps_hz, max_power_w=problem.max_power_w
    )
    values = [float(rates_bps_hz(gains, p0).sum())]
    for p in itertools.islice(iterates, 60):
        assert_power_feasible(problem, gains, p)
        values.append(float(rates_bps_hz(gains, p).sum()))
    assert all(b >= a - 1e-9 * abs(a) for a, b in itertools.pairwise(values)), np.diff(values)
    assert max(values) <= optimum + 1e-6
    assert values[-1] >= values[0] + 1.0  # the start has much unused power


@pytest.mark.parametrize("case", ["paper-N6-G3-U5", "N4-G3-U3-one-empty"])
def test_dc_step_converges_to_the_closed_form(case: str) -> None:
    """From halfway between the optimum and an equal split (from the ASM start: 1000+ solves)."""
    problem, gains, _, optimum = dc_instance(case)
    best = optimal_power(gains, problem.min_rate_bps_hz, problem.max_power_w).power_w
    equal = np.where(
        gains > 0.0, problem.max_power_w / np.maximum((gains > 0.0).sum(1, keepdims=True), 1), 0.0
    )
    start = 0.5 * best + 0.5 * equal
    kwargs: dict[str, Any] = {
        "min_rate_bps_hz": problem.min_rate_bps_hz,
        "max_power_w": problem.max_power_w,
    }
    result = dc_power_step(gains, start, **kwargs, tol_w=EPS2_W, max_iterations=1000)
    assert result.converged
    assert_power_feasible(problem, gains, result.power_w)
    value = float(rates_bps_hz(gains, result.power_w).sum())
    assert optimum - 1e-4 * optimum <= value <= optimum + 1e-6


def test_dc_step_from_the_closed_form_optimum_stays_there() -> None:
    """A tight start: every group but the strongest exactly at its minimum rate."""
    problem, gains, _, optimum = dc_instance("paper-N6-G3-U5")
    best = optimal_power(gains, problem.min_rate_bps_hz, problem.max_power_w).power_w
    kwargs: dict[str, Any] = {
        "min_rate_bps_hz": problem.min_rate_bps_hz,
        "max_power_w": problem.max_power_w,
    }
    result = dc_power_step(gains, best, **kwargs)
    assert result.iterations >= 1
    assert_power_feasible(problem, gains, result.power_w)
    start = float(rates_bps_hz(gains, best).sum())
    assert (
        start - 1e-9 * start <= float(rates_bps_hz(gains, result.power_w).sum()) <= optimum + 1e-6
    )
    np.testing.assert_allclose(result.power_w, best, atol=EPS2_W)


def test_dc_step_rejects_an_infeasible_start() -> None:
    problem, gains, p0, _ = dc_instance("N5-G3-U4")
    kwargs: dict[str, Any] = {
        "min_rate_bps_hz": problem.min_rate_bps_hz,
        "max_power_w": problem.max_power_w,
    }
    with pytest.raises(InvalidProblem, match="minimum rate"):
        dc_power_step(gains, p0 * 1e-3, **kwargs)
    with pytest.raises(InvalidProblem, match="P_max"):
        dc_power_step(gains, p0 + problem.max_power_w, **kwargs)
