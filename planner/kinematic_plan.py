"""Issue 21: a plan's breaking points made kinematically feasible, with its path figures.

``global`` and ``asm`` plan the paper's velocity-limited point mass first (their
lattice, refinement and cone steps, and the certified bound, unchanged); this
module then finds the trajectory of :mod:`planner.kinematics.spline` nearest to
those breaking points under V, A and J (:func:`planner.kinematics.fit.fit`) and
evaluates it with the exact optimal power.  The velocity-only problem's upper
bound stays an upper bound (the kinematics only restrict), so the reported gap
is honest, only wider.  When the nearest trajectory misses a minimum rate, the
slots that miss get more weight (they are pulled back towards their breaking
points) and the fit is solved again, a few times.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.alternation._kinematic_cone import STEP_VELOCITIES
from planner.alternation.alternate import alternate
from planner.errors import InvalidProblem, KinematicsInfeasible
from planner.evaluation import Evaluation, evaluate
from planner.kinematics.clearance import (
    chord_sag_m,
    sampled_clearance_m,
    separating_halfplanes,
)
from planner.kinematics.fit import fit, within_limits
from planner.kinematics.path import SlotSamples, path_propulsion_power_w, path_rates_bps_hz
from planner.kinematics.result import KinematicResult
from planner.kinematics.spline import Spline, samples_per_slot
from planner.model import FloatArray
from planner.problem import Problem

#: Refits with more weight on the slots that miss a minimum rate, and the weight factor.
REWEIGHT_ROUNDS = 6
REWEIGHT_FACTOR = 10.0


@dataclass(frozen=True)
class KinematicPlan:
    evaluation: Evaluation
    spline: Spline
    result: KinematicResult
    propulsion_power_w: FloatArray
    airspace_clearance_m: float | None


def kinematic_plan(problem: Problem, plan: Evaluation, notes: list[str]) -> KinematicPlan:
    """The kinematically feasible trajectory nearest to ``plan``'s breaking points."""
    target = plan.breaking_points_m
    weights = np.ones(problem.slots + 1)
    limits, boundary = problem.kinematic_limits(), problem.kinematic_boundary()
    best: tuple[Evaluation, Spline] | None = None
    halfplanes = _halfplanes(problem, target)
    for _ in range(REWEIGHT_ROUNDS):
        spline = fit(target, weights, limits, boundary, halfplanes=halfplanes)
        if spline is None and halfplanes is not None:
            # The separating lines of the plan's segments leave no room for the curve
            # (a plan that hugs a zone): fit without them; the clearance check decides.
            halfplanes = None
            spline = fit(target, weights, limits, boundary)
        if spline is None:
            raise KinematicsInfeasible(
                "uav.end_m", "cannot be reached under the kinematic limits (fit infeasible)"
            )
        evaluation = evaluate(problem, spline.q)
        if evaluation.feasible:
            best = (evaluation, spline)
            break
        required = np.where(problem.present, problem.min_rate_bps_hz, 0.0)
        missing = np.flatnonzero((evaluation.rates_bps_hz < required - 1e-12).any(axis=1))
        weights[missing + 1] *= REWEIGHT_FACTOR
    if best is None:
        raise KinematicsInfeasible(
            "groups",
            "cannot keep every minimum rate along a kinematically feasible trajectory near the "
            f"velocity-limited plan (slots {', '.join(str(int(n) + 1) for n in missing)} miss)",
        )
    evaluation, spline = best
    moved = float(np.linalg.norm(spline.q - target, axis=1).max())
    fitted_rate = evaluation.total_rate_bps_hz
    m = samples_per_slot(problem.slot_duration_s)
    refined, refined_spline = _refine(problem, evaluation, spline)
    if refined_spline is not spline and _clear(problem, refined_spline, m):
        evaluation, spline = refined, refined_spline
    notes.append(
        f"kinematic fit (cubic Hermite pieces, limits certified at every instant): breaking "
        f"points moved by at most {moved:.4g} m; total rate {plan.total_rate_bps_hz:.6g} -> "
        f"{fitted_rate:.6g} bit/s/Hz; then asm iterations with the kinematic cones: "
        f"{evaluation.total_rate_bps_hz:.6g} bit/s/Hz"
    )
    return describe(problem, evaluation, spline)


def describe(problem: Problem, evaluation: Evaluation, spline: Spline) -> KinematicPlan:
    """The result's kinematic figures of ``spline`` flown with ``evaluation``'s powers
    (its samples, path-averaged rates, propulsion along the samples, clearance)."""
    m = samples_per_slot(problem.slot_duration_s)
    pos, vel = spline.slot_samples(m)
    slots = SlotSamples(pos, vel)
    clearance = _clearance(problem, spline, m)
    result = KinematicResult(
        velocities_mps=spline.v,
        trajectory=spline.sample(m),
        path_rates_bps_hz=path_rates_bps_hz(
            slots,
            problem.users_m,
            problem.present,
            problem.altitude_m,
            problem.gamma0,
            problem.channel_model,
            evaluation.power_w,
        ),
    )
    return KinematicPlan(
        evaluation=evaluation,
        spline=spline,
        result=result,
        propulsion_power_w=path_propulsion_power_w(slots, problem.propulsion),
        airspace_clearance_m=clearance,
    )


#: The asm iterations with the kinematic cones: at most this many, stopping once one gains
#: less than this fraction (bench/bench_planner.py --only kinematics: the time ratio).  From
#: the fit they converge fast: on the bench's cases the first gains 0.07-0.6 % and the
#: second at most 1e-6 of the rate, so an iteration gaining under 1 % ends them (each is
#: one SOCP solve and the model's evaluation, about a quarter of the kinematic cost).
KINEMATIC_ITERATIONS = 4
KINEMATIC_MIN_GAIN_REL = 1e-2
#: Weight of the breaking points when the velocities of a refined path are recomputed.
REFIT_WEIGHT = 1e4


def _refine(problem: Problem, start: Evaluation, spline: Spline) -> tuple[Evaluation, Spline]:
    """``asm`` iterations whose trajectory steps carry the kinematic cones, from the fit;
    the velocities of the path reached are recomputed by a fit that holds its breaking
    points (nearly) fixed.  The better feasible of the two is kept."""
    steps: list[tuple[FloatArray, FloatArray]] = []
    token = STEP_VELOCITIES.set(steps)
    try:
        outcome = alternate(
            problem,
            start.breaking_points_m,
            start.power_w,
            "asm",
            min(problem.max_iterations, KINEMATIC_ITERATIONS),
            min_gain_rel=KINEMATIC_MIN_GAIN_REL,
            evaluated=start,
            kinematic=True,
        )
    finally:
        STEP_VELOCITIES.reset(token)
    if outcome.evaluation.total_rate_bps_hz <= start.total_rate_bps_hz:
        return start, spline
    q = outcome.evaluation.breaking_points_m
    stepped = _step_spline(problem, q, steps)
    if stepped is not None:  # the step's own velocities fly the path reached: no refit
        return outcome.evaluation, stepped
    refit = fit(
        q,
        np.full(problem.slots + 1, REFIT_WEIGHT),
        problem.kinematic_limits(),
        problem.kinematic_boundary(),
    )
    if refit is None:
        return start, spline
    evaluation = evaluate(problem, refit.q)
    if not evaluation.feasible or evaluation.total_rate_bps_hz <= start.total_rate_bps_hz:
        return start, spline
    return evaluation, refit


#: Tolerance of the acceleration's continuity (with J) of a step's own velocities, relative
#: to A: the trajectory step's solver tolerance is far inside it.
STEP_CONTINUITY_RTOL = 1e-7


def _step_spline(
    problem: Problem, q: FloatArray, steps: list[tuple[FloatArray, FloatArray]]
) -> Spline | None:
    """The trajectory of the kinematic step that reached ``q`` (a whole step accepted), with
    that step's velocities, when they keep every limit (the hull maxima) and, with J, the
    acceleration's continuity; None otherwise (the caller refits the velocities)."""
    kin = problem.kinematics
    assert kin is not None
    found = [v for q_step, v in steps if q_step.shape == q.shape and np.array_equal(q_step, q)]
    if not found:
        return None
    v = np.array(found[-1], dtype=np.float64)
    v[0] = kin.start_velocity_mps
    if kin.end_velocity_mps is not None:
        v[-1] = kin.end_velocity_mps
    spline = Spline(np.array(q, dtype=np.float64), v, problem.slot_duration_s)
    if not within_limits(spline, problem.kinematic_limits()):
        return None
    if kin.max_jerk_mps3 is not None:
        a0, a1 = spline.end_accelerations()
        ends = [a1[:-1] - a0[1:], a0[:1]]
        if kin.end_velocity_mps is not None:
            ends.append(a1[-1:])
        gap = float(np.abs(np.concatenate(ends)).max())
        if gap > STEP_CONTINUITY_RTOL * kin.max_accel_mps2:
            return None
    return spline


def _halfplanes(
    problem: Problem, q: FloatArray
) -> tuple[np.ndarray, FloatArray, FloatArray] | None:
    r"""With an airspace: the separating lines of ``q``'s segments from the zones' pieces
    (:func:`planner.kinematics.clearance.separating_halfplanes`), each moved
    :math:`2 A d^2 / 8` further out so that the sampled chords keep the check of
    :func:`_clearance` (a chord is at most :math:`A d^2/8` inside the curve)."""
    if problem.airspace is None:
        return None
    assert problem.kinematics is not None
    d = problem.slot_duration_s / samples_per_slot(problem.slot_duration_s)
    return separating_halfplanes(
        problem.airspace, problem.max_step_m, problem.kinematics.max_accel_mps2, d, q
    )


def _clear(problem: Problem, spline: Spline, m: int) -> bool:
    """Whether every point of the trajectory keeps the airspace (True without one)."""
    try:
        _clearance(problem, spline, m)
    except InvalidProblem:
        return False
    return True


def _clearance(problem: Problem, spline: Spline, m: int) -> float | None:
    r"""With an airspace: the sampled path's clearance, every point of p(t) checked.

    Between two samples ``d`` apart the curve leaves their chord by at most
    :math:`A d^2 / 8`, so a sampled polyline that clears the zones (grown by the
    margin) by that much keeps every point of the trajectory out of them.
    """
    if problem.airspace is None:
        return None
    assert problem.kinematics is not None
    samples = spline.sample(m)
    checked = sampled_clearance_m(
        problem.airspace, samples.position_m, problem.kinematics.max_accel_mps2, samples.dt_s
    )
    if checked is None:
        return None
    clearance, needed = checked
    sag = chord_sag_m(problem.kinematics.max_accel_mps2, samples.dt_s)
    if clearance < needed:
        raise InvalidProblem(
            "airspace",
            f"the kinematic trajectory near the plan passes {clearance:.4g} m from a zone or "
            f"the boundary (it needs {needed:.4g} m); airspace with "
            "uav.max_accel_mps2 is supported only when the fitted curve keeps clear (yet)",
        )
    return clearance - sag
