r"""Issue 12: plans with the altitude as a variable (:mod:`planner.altitude`).

Block-coordinate ascent over the horizontal path ``q`` and the altitude
profile ``z``, every step judged on the true model and kept only when it
does not lower the total rate:

* the altitude step: for a fixed ``q`` the objective is
  :math:`\sum_n R_n(q[n], z[n])` linked only by the climb limit, solved exactly
  on a 241-level grid by a dynamic programme (:func:`planner.altitude.best_profile`),
  then refined continuously (issue 26, :mod:`planner._altitude_refine`: zoomed
  programmes over per-point windows, to 1e-7 m), the refined profile kept when
  the true total rate does not fall;
* the horizontal step at a fixed profile is the machinery of the fixed
  altitude (tube refinement for ``global``, the SOCP trajectory step with the
  closed-form power for ``asm``), each slot at its own altitude.

``global`` starts from the lattice DP whose point values are the best over
an altitude grid (the climb limit relaxed), and reports the certified upper
bound of :mod:`planner.bounds` with cells bounded over the whole altitude
range (:func:`planner.bnb._range_gain_bound`).  ``asm`` starts from the straight
line.  Under ``free_space`` every gain falls with the altitude, so the
lowest admissible profile is optimal for any ``q``; the altitude step finds it.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from planner import _altitude_refine
from planner.altitude import AltitudeRange, best_profile, lowest_profile
from planner.asm import AsmOutcome, alternate
from planner.bounds import diagnose, upper_bound
from planner.evaluation import Evaluation, evaluate, straight_line
from planner.lattice import lattice_search, plan_lattice, search_box, tube_refine
from planner.model import FloatArray, worst_sq_range
from planner.power import slot_scorer
from planner.problem import Problem

#: Levels of the altitude grid programme (then refined, issue 26).
GRID_LEVELS = 241
#: Rounds of (horizontal step, altitude step).
ROUNDS = 4
TUBE_ROUNDS = 6


def at_profile(problem: Problem, z: FloatArray) -> Problem:
    """The fixed-profile problem: slot n at altitude ``z[n]`` (``z`` has N+1 values)."""
    return replace(problem, slot_altitudes_m=np.asarray(z[1:], dtype=np.float64))


def profile_for(problem: Problem, q: FloatArray) -> FloatArray | None:
    """The best altitude profile for the horizontal path ``q``.

    Free space: the lowest admissible profile.  Otherwise the grid programme
    (:func:`planner.altitude.best_profile`), then refined continuously
    (:func:`planner._altitude_refine.refine_profile`, issue 26) unless that is
    switched off; the refined profile is kept when the true total rate does not fall.
    """
    spec = problem.altitude_range
    assert spec is not None
    if problem.channel_model.free_space:
        # Every gain falls with the altitude: the lowest admissible profile is optimal.
        lowest = lowest_profile(spec, problem.slots, problem.slot_duration_s)
        return lowest if _evaluate(problem, q, lowest).feasible else None
    # The worst horizontal distances do not depend on the altitude: once, then every level.
    d2 = worst_sq_range(q[1:], problem.users_m, 0.0)  # (N, G)
    scorer = slot_scorer(problem.min_rate_bps_hz, problem.max_power_w)

    def per_slot_values(levels: FloatArray) -> FloatArray:
        # levels (N, K): slot n's candidate altitudes in row n - 1.
        z = levels[:, :, None]
        gains = problem.channel_model.gains(problem.gamma0, z, z * z + d2[:, None, :])
        return scorer(np.where(problem.present[:, None, :], gains, 0.0))

    def slot_values(grid: FloatArray) -> FloatArray:
        return per_slot_values(np.broadcast_to(grid, (problem.slots, grid.size)))

    grid_z = best_profile(spec, problem.slots, problem.slot_duration_s, slot_values, GRID_LEVELS)
    if grid_z is None or not _altitude_refine.enabled():
        return grid_z
    # Issue 26: past the grid, to the continuous optimum of the same objective.
    spacing = (spec.max_m - spec.min_m) / (GRID_LEVELS - 1)
    refined = _altitude_refine.refine_profile(
        spec, problem.slots, problem.slot_duration_s, per_slot_values, grid_z, spacing
    )
    # Kept only when the true total rate does not fall (as every step of the ascent).
    before, after = _evaluate(problem, q, grid_z), _evaluate(problem, q, refined)
    if after.feasible and after.total_rate_bps_hz >= before.total_rate_bps_hz:
        return refined
    return grid_z


def _evaluate(problem: Problem, q: FloatArray, z: FloatArray) -> Evaluation:
    return evaluate(at_profile(problem, z), q)


def plan_altitude(
    problem: Problem, notes: list[str]
) -> tuple[AsmOutcome, FloatArray, float | None]:
    """Plan ``problem`` (an altitude range): the outcome, the profile ``z[0..N]``, the bound."""
    spec = problem.altitude_range
    assert spec is not None
    seeds: dict[str, FloatArray | None] = {"straight line": straight_line(problem)}
    if problem.method == "global":
        seeds["lattice dynamic programme (best altitude per point)"] = lattice_search(problem)
    best: tuple[Evaluation, FloatArray] | None = None
    best_name = ""
    for name, q in seeds.items():
        if q is None:
            continue
        z = profile_for(problem, q)
        if z is None:
            continue
        trial = _evaluate(problem, q, z)
        if trial.feasible and (best is None or trial.total_rate_bps_hz > best[0].total_rate_bps_hz):
            best, best_name = (trial, z), name
    if best is None:
        raise diagnose(problem)
    current, z = best
    history = [current.total_rate_bps_hz]
    patch = 4.0 * plan_lattice(problem, search_box(problem)).spacing_m
    converged = False
    for _ in range(ROUNDS):
        fixed = at_profile(problem, z)
        q = current.breaking_points_m
        if problem.method == "global":
            q = tube_refine(fixed, q, patch, rounds=TUBE_ROUNDS)
            patch /= 2.5**2
        moved = alternate(
            fixed,
            q,
            evaluate(fixed, q).power_w,
            "asm",
            max(1, problem.max_iterations // ROUNDS),
        ).evaluation
        z_new = profile_for(problem, moved.breaking_points_m)
        candidate = moved
        if z_new is not None:
            trial = _evaluate(problem, moved.breaking_points_m, z_new)
            if trial.feasible and trial.total_rate_bps_hz >= moved.total_rate_bps_hz:
                candidate, z = trial, z_new
        gain = candidate.total_rate_bps_hz - current.total_rate_bps_hz
        if gain >= 0.0:
            current = candidate
        history.append(current.total_rate_bps_hz)
        if gain <= 1e-9 * abs(current.total_rate_bps_hz):
            converged = True
            break
    notes.append(
        f"altitude {spec.min_m:g}-{spec.max_m:g} m: start {best_name}; rounds of "
        f"{'tube refinement, ' if problem.method == 'global' else ''}asm steps at a fixed "
        "profile and the exact altitude DP (grid)"
        + (
            ", refined continuously"
            if _altitude_refine.enabled() and not problem.channel_model.free_space
            else ""
        )
    )
    if spec.start_m is None:
        # z[0] earns nothing (slot n flies at z[n]): start at z[1], no climb energy.
        z = z.copy()
        z[0] = z[1]
    bound = upper_bound(problem) if problem.method == "global" else None
    return AsmOutcome(evaluation=current, history=history, converged=converged), z, bound


__all__ = ["AltitudeRange", "at_profile", "plan_altitude", "profile_for"]
