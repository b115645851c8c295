r"""Issue 12: plans under a propulsion-energy budget (``uav.energy_budget_j``).

``global``
    1. The least energy any plan needs, :func:`planner.energy.least_energy_j`:
       a smaller budget is :class:`~planner.errors.Infeasible` (stating it).
    2. The plain ``global`` plan; if it keeps the budget it is optimal for it too.
    3. Otherwise a Lagrangian relaxation: the lattice DP and its tube refinement
       maximise :math:`\sum_n R_n(q[n]) - \lambda E(q)`, with the multiplier
       :math:`\lambda` found by bisection (the smallest one whose path keeps the
       budget); the least-energy path (:func:`planner.energy.least_energy_path`)
       and the straight line are further candidates.
    4. The best candidate that keeps the budget and every minimum rate is refined
       by ``asm`` iterations whose trajectory step keeps the budget
       (:mod:`planner.alternation._energy_cone`).
    The reported upper bound is the plain one (it ignores the budget, so it
    stays valid, but it is not tightened by it).
``asm``
    From the straight line if it keeps the budget, else from the least-energy
    path, else from the Lagrangian lattice path; then the ``asm`` iterations.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from planner.energy import least_energy_j, least_energy_path, least_energy_speed_mps
from planner.errors import Infeasible
from planner.evaluation import Evaluation, evaluate, propulsion_energy_j, straight_line
from planner.lattice.grid import plan_lattice, search_box
from planner.lattice.search import lattice_search, tube_refine
from planner.model import FloatArray
from planner.problem import Problem

#: Bisection steps on the multiplier, and the range it is searched in (times rate / energy).
MULTIPLIER_STEPS = 6
MULTIPLIER_MAX_DOUBLINGS = 12
LAGRANGE_TUBE_ROUNDS = 3


def least_energy(problem: Problem) -> float:
    """Least propulsion energy (J) of any plan of ``problem`` (level flight)."""
    gap = float(np.linalg.norm(problem.end_m - problem.start_m))
    return least_energy_j(
        problem.propulsion, gap, problem.slots, problem.slot_duration_s, problem.max_speed_mps
    )


def check_budget(problem: Problem) -> float:
    """Raise :class:`Infeasible` when the budget is below the least energy; return that energy."""
    least = least_energy(problem)
    budget = problem.energy_budget_j
    if budget is not None and budget < least * (1.0 - 1e-9):
        raise Infeasible(
            slots=[],
            max_common_min_rate_bps_hz=0.0,
            detail=f"uav.energy_budget_j is {budget:.6g} J",
            least_energy_j=least,
        )
    return least


def least_energy_trajectory(problem: Problem, side: float = 1.0) -> FloatArray:
    """A path of ``problem`` that uses exactly the least energy (``side``: which mirror arc)."""
    gap = float(np.linalg.norm(problem.end_m - problem.start_m))
    tau = problem.slot_duration_s
    speed = least_energy_speed_mps(
        problem.propulsion, gap, problem.slots, tau, problem.max_speed_mps
    )
    step = min(speed * tau, problem.max_step_m * (1.0 - 1e-12))
    return least_energy_path(
        problem.start_m, problem.end_m, problem.slots, max(step, 0.0), side=side
    )


def lagrangian_candidates(problem: Problem, rate_scale: float) -> list[Evaluation]:
    """Feasible (budget and minimum rates) paths of the Lagrangian lattice search.

    ``rate_scale`` (bit/s/Hz) sets the first multiplier, ``rate_scale / budget``;
    it is doubled until the path keeps the budget, then bisected.
    """
    budget = problem.energy_budget_j
    assert budget is not None
    relaxed = replace(problem, energy_budget_j=None)
    patch = 4.0 * plan_lattice(relaxed, search_box(relaxed)).spacing_m
    found: list[Evaluation] = []

    def path_for(weight: float) -> FloatArray | None:
        path = lattice_search(relaxed, energy_weight=weight)
        if path is None or not evaluate(relaxed, path).feasible:
            return None
        return tube_refine(relaxed, path, patch, rounds=LAGRANGE_TUBE_ROUNDS, energy_weight=weight)

    def keeps(weight: float) -> bool | None:
        path = path_for(weight)
        if path is None:
            return None
        trial = evaluate(problem, path)
        if trial.feasible:
            found.append(trial)
        return propulsion_energy_j(problem, path) <= budget

    lo, hi = 0.0, rate_scale / budget
    for _ in range(MULTIPLIER_MAX_DOUBLINGS):
        ok = keeps(hi)
        if ok is None:
            return found
        if ok:
            break
        lo, hi = hi, 2.0 * hi
    else:
        return found
    for _ in range(MULTIPLIER_STEPS):
        mid = 0.5 * (lo + hi)
        ok = keeps(mid)
        if ok is None:
            break
        lo, hi = (lo, mid) if ok else (mid, hi)
    return found


def budget_start(
    problem: Problem,
    candidates: list[Evaluation],
    notes: list[str],
    rate_scale: Callable[[], float],
) -> Evaluation:
    """The best feasible start: given candidates, the straight line, the least-energy path,
    and (when none of those is feasible) the Lagrangian lattice paths."""
    pool = [c for c in candidates if c.feasible]
    for name, path in (
        ("straight line", straight_line(problem)),
        ("least-energy path (left arc)", least_energy_trajectory(problem, 1.0)),
        ("least-energy path (right arc)", least_energy_trajectory(problem, -1.0)),
    ):
        trial = evaluate(problem, path)
        if trial.feasible:
            pool.append(trial)
            notes.append(f"energy budget: the {name} keeps it")
    if not pool or problem.method == "global":
        lagrange = lagrangian_candidates(problem, rate_scale())
        if lagrange:
            notes.append(
                f"energy budget: {len(lagrange)} Lagrangian lattice paths (multiplier bisection)"
            )
        pool += lagrange
    if not pool:
        raise Infeasible(
            slots=[],
            max_common_min_rate_bps_hz=0.0,
            detail=(
                f"uav.energy_budget_j is {problem.energy_budget_j:.6g} J and no trajectory "
                "found within it meets every minimum rate"
            ),
            least_energy_j=least_energy(problem),
        )
    return max(pool, key=lambda e: e.total_rate_bps_hz)
