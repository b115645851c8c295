r"""The alternating search method (ASM, Algorithm 1) with two choices of steps.

``paper``
    Algorithm 1 as published: the trajectory by SCA + geometric programming
    (:mod:`planner.paper._gp`, eq. ``gptransform``) with the powers fixed, then
    the powers by SCA + D.C. (:mod:`planner.paper._dc`, eq.
    ``optmiationproblempowermaingp``) with the trajectory fixed, until
    :math:`\lVert Q^t - Q^{t-1} \rVert \le \varepsilon_1` and
    :math:`\lVert p^t - p^{t-1} \rVert \le \varepsilon_2`.
``asm``
    The same alternation with the trajectory step of :mod:`planner.alternation._socp`
    (one SOCP per iteration) and the exact closed-form power of
    :mod:`planner.power`.  The trajectory step sees the closed-form powers
    for minimum rates raised by :data:`STEP_SLACK_BPS_HZ`: the exact powers
    hold every group but the strongest at its minimum, and with them fixed no
    weak group's worst distance may grow, which stalls the alternation.

Both steps freeze the SIC order at the previous iterate, so the paper's
monotonicity argument (Section V-A) holds only while the order does not
change.  Every iterate is therefore evaluated under the true order and a
trajectory step that would lower the true objective, or break a minimum rate
with the current powers, is shortened by halving (the feasible set is convex
in ``Q``, so every shortened step keeps the speed limit).  The true objective
recorded in ``history`` never decreases.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from planner.alternation._energy_cone import EnergyBudget
from planner.alternation._socp import socp_trajectory_step
from planner.errors import PlannerError, SolverFailed
from planner.evaluation import Evaluation, evaluate, trajectory_gains
from planner.model import FloatArray, IntArray, planar_norm
from planner.power import QOS_MARGIN_BPS_HZ, max_common_rate, min_total_power, optimal_power
from planner.problem import Problem

if TYPE_CHECKING:  # scipy.sparse and clarabel load with kinematics only (issue 22)
    from planner.alternation._kinematic_cone import KinematicCone

#: Stopping rules of Algorithm 1 (metres, watts).
EPS_TRAJECTORY_M = 1e-2
EPS_POWER_W = 1e-3
_BACKTRACKS = 8
#: Cap on the SCA-D.C. iterations of one power step.  From the paper's start the
#: D.C. iterate creeps about 4e-3 W per solve and needs 1,000-2,600 solves to
#: meet eps2 (measured); capped, each outer ASM iteration resumes from where it
#: stopped, and a capped run reports status "iteration_limit".
DC_MAX_ITERATIONS = 50
#: Minimum-rate slack (bit/s/Hz) of the powers the ``asm`` trajectory step sees.
#: Measured on the paper's setting (8 seeds, from the straight line): without
#: it ``asm`` ends 0.1-1.3 % lower; 0.01, 0.1 and 0.5 give the same results.
STEP_SLACK_BPS_HZ = 1e-2

#: An alternation given a :class:`Rival` stops once it trails the rival's total by more
#: than this fraction of it, or by more than this many times its last gain.
RIVAL_REL = 1e-4
RIVAL_GAINS = 10.0

TrajectoryStep = Callable[[Problem, FloatArray, FloatArray], FloatArray]
#: Issue 25: a fleet's separation from the other UAVs, for one UAV's trajectory step: the
#: linearised rows at the current path, ``(point, normal, offset)`` with
#: ``normal . q[point] >= offset`` (:func:`planner.alternation._socp.socp_trajectory_step`),
#: and the exact check of a trial path.
SeparationRows = Callable[[FloatArray], tuple[IntArray, FloatArray, FloatArray]]
SeparationCheck = Callable[[FloatArray], bool]
PowerStep = Callable[[Problem, FloatArray, FloatArray], FloatArray]


@dataclass(frozen=True)
class Rival:
    """A plan another start reached: its total, its path, and the radius within which the
    refinement that produced it found nothing more to gain (its trust radius)."""

    total_bps_hz: float
    path_m: FloatArray
    radius_m: float

    def beats(self, value: float, gain: float, q: FloatArray) -> bool:
        """Whether an alternation at ``(q, value)`` that last gained ``gain`` is lost to it.

        It is when it trails by more than :data:`RIVAL_REL` (a lower basin), by more than
        :data:`RIVAL_GAINS` times its last gain (its gains shrink geometrically, so it
        settles below), or when it does not lead and every point of ``q`` is within the
        radius of the rival's path (it is heading for the rival's own optimum).
        """
        deficit = self.total_bps_hz - value
        if deficit > RIVAL_REL * abs(self.total_bps_hz) or deficit > RIVAL_GAINS * gain:
            return True
        near = float(planar_norm(q - self.path_m).max()) <= self.radius_m
        return deficit >= 0.0 and near


@dataclass
class AsmOutcome:
    evaluation: Evaluation
    history: list[float] = field(default_factory=list)  # true total rate, entry 0 = start point
    converged: bool = False


def _exact_power(problem: Problem, q: FloatArray, _previous: FloatArray) -> FloatArray:
    gains = trajectory_gains(problem, q)
    return optimal_power(gains, problem.min_rate_bps_hz, problem.max_power_w).power_w


def _socp_step(
    problem: Problem,
    q: FloatArray,
    power_w: FloatArray,
    trust_m: float | None = None,
    kinematic: bool = False,
    separation: SeparationRows | None = None,
) -> FloatArray:
    rows = None if separation is None else separation(q)
    if rows is not None:  # issue 25: a fleet's separation, as the energy budget below
        try:
            return _socp_call(problem, q, power_w, trust_m, kinematic, rows)
        except SolverFailed:
            return q
    if kinematic:
        # Issue 21: a step the solver cannot take keeps the trajectory (the alternation
        # then stops); the start is kinematically feasible, so there is always one.
        try:
            return _socp_call(problem, q, power_w, trust_m, kinematic)
        except SolverFailed:
            return q
    if problem.energy_budget_j is not None:
        # Issue 12: a budget met with equality leaves the programme almost empty; a step
        # the solver cannot take keeps the trajectory (the alternation then stops).
        try:
            return _socp_call(problem, q, power_w, trust_m)
        except SolverFailed:
            return q
    return _socp_call(problem, q, power_w, trust_m)


def _socp_call(
    problem: Problem,
    q: FloatArray,
    power_w: FloatArray,
    trust_m: float | None,
    kinematic: bool = False,
    point_halfplanes: tuple[IntArray, FloatArray, FloatArray] | None = None,
) -> FloatArray:
    halfplanes = None
    if problem.airspace is not None:
        # Separating lines at the current iterate for every zone piece the step can reach:
        # within the trust radius, or (no trust region) anywhere the path can go.
        reach = trust_m if trust_m is not None else problem.slots * problem.max_step_m
        from planner.airspace.zones import geometry  # lazily (issue 22)

        halfplanes = geometry(problem.airspace, problem.max_step_m).separating_halfplanes(
            q, 2.0 * reach
        )
    return socp_trajectory_step(
        q,
        power_w,
        problem.users_m,
        problem.present,
        altitude_m=problem.altitude_m
        if problem.slot_altitudes_m is None
        else problem.slot_altitudes_m,
        gamma0=problem.gamma0,
        max_step_m=problem.max_step_m,
        min_rate_bps_hz=problem.min_rate_bps_hz,
        trust_radius_m=trust_m,
        halfplanes=halfplanes,
        energy=None
        if problem.energy_budget_j is None
        else EnergyBudget(problem.propulsion, problem.slot_duration_s, problem.energy_budget_j),
        channel=problem.channel_model,
        kinematic=_kinematic_cone(problem) if kinematic else None,
        point_halfplanes=point_halfplanes,
    )


def _kinematic_cone(problem: Problem) -> KinematicCone:
    from planner.alternation._kinematic_cone import KinematicCone  # scipy, clarabel

    kin = problem.kinematics
    assert kin is not None
    return KinematicCone(
        problem.max_speed_mps,
        kin.max_accel_mps2,
        kin.max_jerk_mps3,
        problem.slot_duration_s,
        kin.start_velocity_mps,
        kin.end_velocity_mps,
    )


def _gp_step(problem: Problem, q: FloatArray, power_w: FloatArray) -> FloatArray:
    """Steps 2.1.1-2.1.9.  A GP that cannot improve on ``q`` (every solve rejected) keeps it."""
    from planner.paper._gp import gp_trajectory_step

    try:
        result = gp_trajectory_step(
            q,
            power_w,
            problem.users_m,
            problem.present,
            altitude_m=problem.altitude_m,
            gamma0=problem.gamma0,
            max_step_m=problem.max_step_m,
            min_rate_bps_hz=problem.min_rate_bps_hz,
            tol_m=EPS_TRAJECTORY_M,
        )
    except SolverFailed:
        return q
    return np.asarray(result.breaking_points_m)


def _dc_step(problem: Problem, q: FloatArray, power_w: FloatArray) -> FloatArray:
    """Steps 2.2.1-2.2.6.  A D.C. step that cannot improve on ``power_w`` keeps it."""
    from planner.paper._dc import dc_power_step

    try:
        result = dc_power_step(
            trajectory_gains(problem, q),
            power_w,
            min_rate_bps_hz=problem.min_rate_bps_hz,
            max_power_w=problem.max_power_w,
            tol_w=EPS_POWER_W,
            max_iterations=DC_MAX_ITERATIONS,
        )
    except SolverFailed:
        return power_w
    return np.asarray(result.power_w)


STEPS: dict[str, tuple[TrajectoryStep, PowerStep]] = {
    "asm": (_socp_step, _exact_power),
    "paper": (_gp_step, _dc_step),
}


def paper_initial_power(problem: Problem, q: FloatArray) -> FloatArray:
    """A start with slack for the ``paper`` method: every minimum rate exceeded, power to spare.

    In each slot every present group gets its minimum rate plus half of the
    largest surplus ``d`` that all groups could get at once
    (``min_total_power(a, c + d) = P_max``), with the least power that does so.
    """
    gains = trajectory_gains(problem, q)
    rates = np.where(problem.present, problem.min_rate_bps_hz, 0.0)
    lo, hi = (
        np.zeros(problem.slots),
        np.full(problem.slots, 1.0 + max_common_rate(gains, problem.max_power_w)),
    )
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        ok = (
            min_total_power(gains, np.where(problem.present, rates + mid[:, None], 0.0))
            <= problem.max_power_w
        )
        lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
    target = np.where(problem.present, rates + 0.5 * lo[:, None], 0.0)
    return _min_power_allocation(gains, target)


def _min_power_allocation(gains: FloatArray, target_bps_hz: FloatArray) -> FloatArray:
    """Least-power allocation meeting ``target`` exactly, strongest group first."""
    order = np.argsort(-gains, axis=-1, kind="stable")
    a = np.take_along_axis(gains, order, axis=-1)
    c = np.take_along_axis(target_bps_hz, order, axis=-1)
    inv_a = np.reciprocal(a, out=np.zeros_like(a), where=a > 0.0)
    total = np.zeros(a.shape[:-1])
    sorted_power = np.zeros_like(a)
    for k in range(a.shape[-1]):
        grow = np.exp2(np.where(c[..., k] > 0.0, c[..., k] + QOS_MARGIN_BPS_HZ, 0.0))
        new_total = grow * total + (grow - 1.0) * inv_a[..., k]
        sorted_power[..., k] = new_total - total
        total = new_total
    power = np.empty_like(sorted_power)
    np.put_along_axis(power, order, sorted_power, axis=-1)
    return power


def alternate(
    problem: Problem,
    q: FloatArray,
    power_w: FloatArray,
    method: str,
    max_iterations: int,
    *,
    trust_radius_m: float | None = None,
    min_gain_rel: float = 0.0,
    step_slack_bps_hz: float | None = None,
    rival: Rival | None = None,
    evaluated: Evaluation | None = None,
    kinematic: bool = False,
    separation: tuple[SeparationRows, SeparationCheck] | None = None,
) -> AsmOutcome:
    """Run the ASM from a feasible ``(q, power_w)`` (see module docstring).

    ``trust_radius_m`` (``asm`` only) bounds each trajectory step and
    ``min_gain_rel`` also stops the iterations once one gains less than that
    fraction of the objective; the ``global`` method refines its search
    result this way.  Without them the stopping rules are Algorithm 1's.
    ``step_slack_bps_hz`` (``asm`` only, default :data:`STEP_SLACK_BPS_HZ`)
    hands the trajectory step the closed-form powers for minimum rates raised
    by that much: with the exact powers every weak group sits at its minimum
    and the step may not lengthen its worst distance at all (the alternation
    then stalls near its start); the slack lets it trade, and the exact power
    of the new point, on which the step is judged, takes the slack back.
    ``rival`` (a plan another start reached) also stops the iterations once
    :meth:`Rival.beats` says this alternation is lost to it; the caller keeps
    the rival then.  ``evaluated`` is ``evaluate(problem, q, power_w)`` when the
    caller has it (the same object is then not computed again).  ``kinematic``
    (issue 21, ``asm`` only) adds the kinematic cones to every trajectory step; the
    start must then be a kinematically feasible path.  ``separation`` (issue 25, ``asm``
    only) adds a fleet's linearised separation rows to every trajectory step and its exact
    check to the acceptance of every shortened step.
    """
    if step_slack_bps_hz is None:
        step_slack_bps_hz = STEP_SLACK_BPS_HZ
    trajectory_step, power_step = STEPS[method]
    if (trust_radius_m is not None or kinematic or separation is not None) and method == "asm":
        trajectory_step = functools.partial(
            _socp_step,
            trust_m=trust_radius_m,
            kinematic=kinematic,
            separation=None if separation is None else separation[0],
        )
    given = evaluated is not None and evaluated.breaking_points_m is q
    if evaluated is None or not given or evaluated.power_w is not power_w:
        evaluated = evaluate(problem, q, power_w)
    current = evaluated
    if not current.feasible:
        raise PlannerError("internal: the ASM start point is not feasible")
    outcome = AsmOutcome(evaluation=current, history=[current.total_rate_bps_hz])
    can_move = np.linalg.norm(
        problem.end_m - problem.start_m
    ) < problem.slots * problem.max_step_m * (1 - 1e-9)
    for _ in range(max_iterations):
        q_old, p_old = current.breaking_points_m, current.power_w
        p_step = _slackened(problem, q_old, p_old, step_slack_bps_hz) if method == "asm" else p_old
        q_new = trajectory_step(problem, q_old, p_step) if can_move else q_old
        # The accepted point, evaluated with the power it was judged with: for asm the
        # exact power, i.e. already the power step's result.
        accepted = _accept_trajectory(
            problem,
            q_old,
            q_new,
            p_old,
            method,
            current.total_rate_bps_hz,
            None if separation is None else separation[1],
        )
        judged = current if accepted is None else accepted
        q_new = judged.breaking_points_m
        if method == "paper":
            candidate = evaluate(problem, q_new, power_step(problem, q_new, p_old))
            # A power step may not lose what the trajectory step gained; keep the old powers.
            if (
                candidate.feasible
                and candidate.total_rate_bps_hz >= judged.total_rate_bps_hz - 1e-12
            ):
                judged = candidate
        current = judged
        outcome.history.append(current.total_rate_bps_hz)
        moved = float(np.linalg.norm(q_new - q_old))
        changed = float(np.linalg.norm(current.power_w - p_old))
        gain = outcome.history[-1] - outcome.history[-2]
        if (moved <= EPS_TRAJECTORY_M and changed <= EPS_POWER_W) or gain < min_gain_rel * abs(
            outcome.history[-2]
        ):
            outcome.converged = True
            break
        if rival is not None and rival.beats(outcome.history[-1], gain, q_new):
            break
    outcome.evaluation = current
    return outcome


def _slackened(problem: Problem, q: FloatArray, power_w: FloatArray, slack: float) -> FloatArray:
    """Closed-form powers for minimum rates ``+ slack`` where feasible, else ``power_w``."""
    if slack <= 0.0:
        return power_w
    gains = trajectory_gains(problem, q)
    raised = np.where(problem.min_rate_bps_hz > 0.0, problem.min_rate_bps_hz + slack, 0.0)
    alloc = optimal_power(gains, raised, problem.max_power_w)
    return np.where(alloc.feasible[:, None], alloc.power_w, power_w)


def _accept_trajectory(
    problem: Problem,
    q_old: FloatArray,
    q_new: FloatArray,
    p_old: FloatArray,
    method: str,
    value_old: float,
    separated: SeparationCheck | None = None,
) -> Evaluation | None:
    """Shorten the step until it is feasible and does not lower the true objective.

    The objective is the one the next power step starts from: the exact power
    (``asm``) or the current powers (``paper``).  Returns the accepted point so
    evaluated, or None when no shortened step qualifies.
    """
    for k in range(_BACKTRACKS + 1):
        trial = q_old + (0.5**k) * (q_new - q_old)
        trial[0], trial[-1] = problem.start_m, problem.end_m
        # asm: evaluate's own exact power, i.e. _exact_power's, from gains computed once.
        check = evaluate(problem, trial, p_old if method == "paper" else None)
        if check.feasible and check.total_rate_bps_hz >= value_old - 1e-12:
            if problem.airspace is not None and not _allowed(problem, trial):
                continue  # the separating lines keep it allowed; this is the exact check
            if separated is not None and not separated(trial):
                continue
            return check
    return None


def _allowed(problem: Problem, q: FloatArray) -> bool:
    """Every point and segment of ``q`` in the problem's airspace (the stack loads lazily)."""
    from planner.airspace.zones import geometry

    assert problem.airspace is not None
    return geometry(problem.airspace, problem.max_step_m).path_allowed(q)
