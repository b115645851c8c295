"""The kinematic refinement keeps a trajectory step's own velocities only when they fly the
path: a matching path, every limit at every instant, and (with J) a continuous acceleration."""

from __future__ import annotations

from typing import Any

import numpy as np

from planner.kinematic_plan import _step_spline
from planner.kinematics.fit import fit, within_limits
from planner.kinematics.spline import Spline
from planner.problem import problem_from_request
from tests.planner.conftest import paper_request


def _problem_and_spline(weight: float = 1.0) -> tuple[Any, Spline]:
    request = paper_request(1, slots=8, duration_s=16.0, method="asm")
    request["uav"].update({"max_accel_mps2": 2.5, "max_jerk_mps3": 5.0})
    problem = problem_from_request(request)
    t = np.linspace(0.0, 1.0, problem.slots + 1)[:, None]
    line = problem.start_m + t * (problem.end_m - problem.start_m)
    spline = fit(
        line,
        np.full(problem.slots + 1, weight),
        problem.kinematic_limits(),
        problem.kinematic_boundary(),
    )
    assert spline is not None
    return problem, spline


def test_velocities_that_fly_the_path_are_kept() -> None:
    problem, spline = _problem_and_spline()
    other = spline.q + 1.0
    kept = _step_spline(problem, spline.q.copy(), [(other, spline.v), (spline.q, spline.v)])
    assert kept is not None
    np.testing.assert_array_equal(kept.q, spline.q)
    np.testing.assert_allclose(kept.v, spline.v)
    assert within_limits(kept, problem.kinematic_limits())


def test_no_matching_step_or_a_broken_limit_or_continuity_is_refused() -> None:
    problem, spline = _problem_and_spline()
    assert _step_spline(problem, spline.q, []) is None
    assert _step_spline(problem, spline.q, [(spline.q + 1e-9, spline.v)]) is None
    fast = spline.v.copy()
    fast[3] *= 40.0  # far beyond V (and A)
    assert _step_spline(problem, spline.q, [(spline.q, fast)]) is None
    # The least-acceleration trajectory (zero weights) is well inside V, A and J; a small
    # change of one interior velocity keeps them but breaks the acceleration's continuity
    # at its breaking point by far more than the tolerance.
    problem, gentle = _problem_and_spline(weight=0.0)
    nudged = gentle.v.copy()
    nudged[4] += np.array([1e-3, 0.0])
    assert within_limits(Spline(gentle.q, nudged, gentle.tau), problem.kinematic_limits())
    assert _step_spline(problem, gentle.q, [(gentle.q, gentle.v)]) is not None
    assert _step_spline(problem, gentle.q, [(gentle.q, nudged)]) is None
