r"""Issue 25, ``solver.method: asm`` for a fleet: block coordinate ascent.

In the spirit of Wu, Zeng, Zhang (arXiv 1705.02723), each iteration updates one block at
a time with the others fixed, and keeps a block's update only when the fleet's true total
does not fall and every constraint holds:

1. **Association** (``auto``; every iteration with ``reassociate``, else once, at the first
   iteration, for the whole horizon).  Orthogonal bands: with the paths fixed each UAV's
   slot value for a set of groups is the single-UAV closed form
   (:func:`planner.power.slot_value`), so the best association is exact, by enumeration of
   the :math:`K^G` assignments over a table of :math:`K 2^G` subset values.  Shared band:
   the association of the start is kept (its value is not separable by UAV).
2. **Trajectories**, one UAV after the other (Gauss-Seidel), by the single-UAV SOCP step
   (:mod:`planner.alternation._socp`) over the UAV's own groups, with the separation from
   every other UAV's (fixed) path linearised around the current iterate.  For slot n and
   another UAV j let :math:`c` be the point of least distance of the current relative chord
   :math:`r(t) = q_k(t) - q_j(t)` and :math:`\nu = c / \lVert c \rVert`; the rows

   .. math:: \nu \cdot (q_k[s] - q_j[s]) \ge d, \qquad s \in \{n-1, n\},

   hold at the current iterate (the least point of a convex function on a segment is
   where :math:`\nu \cdot r` is least) and, being linear along the chord, give
   :math:`\lVert r(t) \rVert \ge \nu \cdot r(t) \ge d` at every instant of the slot, not
   only at breaking points.  Every shortened step is checked with the exact chord distances
   (:func:`planner.fleet.evaluate.chord_min_distances`).
3. **Power**: orthogonal, each UAV's exact closed form (the single-UAV ASM's own power
   step, :func:`planner.alternation.alternate.alternate` with one iteration); shared, the
   SCA of :mod:`planner.fleet._shared_sca` started from the current powers.

A fleet of one with orthogonal bands runs exactly the single-UAV ``asm`` (the same calls,
no separation rows), iterate for iterate.

Kinematics (on some or every UAV): the ascent plans the velocity-limited chords, then each
kinematic UAV's trajectory is fitted to its breaking points (:func:`_fitted`), the powers
recomputed on the fitted points and the separation checked on the sampled trajectories;
the chords are planned again farther apart while the fits come closer than ``d``.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from planner.alternation.alternate import (
    EPS_TRAJECTORY_M,
    STEP_SLACK_BPS_HZ,
    SeparationCheck,
    SeparationRows,
    _allowed,
    _slackened,
    _socp_step,
    alternate,
)
from planner.energy import flight_energy
from planner.errors import Infeasible, InvalidProblem, KinematicsInfeasible, PlannerError
from planner.evaluation import (
    Evaluation,
    evaluate,
    straight_line,
    trajectory_gains,
    within_energy_budget,
)
from planner.fleet._prioritised import Uav, prioritised
from planner.fleet._shared_sca import shared_power
from planner.fleet.evaluate import (
    chord_min_distances,
    fleet_rates,
    mixed_min_distances,
    user_gains,
)
from planner.fleet.power import fleet_power
from planner.fleet.problem import FleetProblem
from planner.fleet.result import FleetResult, FleetUav
from planner.fleet.separation import repair
from planner.kinematics.spline import samples_per_slot
from planner.model import FloatArray, IntArray, segment_lengths
from planner.power import slot_value
from planner.problem import DISTANCE_RTOL, Problem

if TYPE_CHECKING:
    from planner.kinematic_plan import KinematicPlan

#: The linearised separation rows ask for this much more than ``d`` (relative), so that the
#: solver's tolerances never leave a chord a hair closer than ``d``.
ROW_MARGIN = 1e-6
#: The exact acceptance test: ``d`` less this relative slack (CONTRACTS: ``d - 1e-9 d``).
SEPARATION_RTOL = 1e-9
#: Most assignments (``K ** G``) the association step enumerates; more keep the start's.
MAX_ASSIGNMENTS = 200_000
_BACKTRACKS = 8
#: An orthogonal fleet's iterations stop once one gains less than this fraction of the total.
FLEET_MIN_GAIN_REL = 1e-6
#: SCA steps of the shared band's power step at the end of every iteration.
SCA_STEPS = 4
#: The shared band's iterations stop once one gains less than this fraction of the total.
SHARED_MIN_GAIN_REL = 1e-4


@dataclass(frozen=True)
class FleetState:
    """A fleet plan: paths (K, N+1, 2), association (N, G) and powers (K, N, G).

    ``history`` is the true total after every iteration (entry 0: the start).
    """

    q_m: FloatArray
    assoc: IntArray
    power_w: FloatArray
    history: tuple[float, ...] = ()
    converged: bool = False


def own_problem(problem: Problem, assoc: IntArray, k: int) -> Problem:
    """UAV k's single-UAV problem over the groups it serves (per slot)."""
    return dataclasses.replace(problem, present=problem.present & (assoc == k))


def min_separation_m(q_m: FloatArray) -> float:
    """The least distance between any two UAVs over every slot's chords."""
    return float(chord_min_distances(q_m).min()) if len(q_m) > 1 else float("inf")


def fleet_total(fp: FleetProblem, state: FleetState) -> float:
    return float(fleet_rates(fp, state.q_m, state.assoc, state.power_w).sum())


def asm_fleet(fp: FleetProblem, start: FleetState) -> FleetState:
    """Block coordinate ascent from a feasible ``start`` (module docstring).

    Raises :class:`~planner.errors.PlannerError` when the start is not feasible (closer
    than ``d`` somewhere, or a minimum rate or budget broken) and
    :class:`~planner.errors.InvalidProblem` for kinematics (not planned by the fleet
    ``asm``; ``global`` plans them).
    """
    if any(p.kinematics is not None for p in fp.uavs):
        raise InvalidProblem("solver.method", "the fleet asm plans no kinematics; use global")
    _check_start(fp, start)
    if fp.bands == "shared":
        return _shared(fp, start)
    return _orthogonal(fp, start)


def _check_start(fp: FleetProblem, start: FleetState) -> None:
    d = fp.min_separation_m
    if fp.n_uavs > 1 and min_separation_m(start.q_m) < d * (1.0 - SEPARATION_RTOL):
        raise PlannerError("internal: the fleet asm start is closer than min_separation_m")
    rates = fleet_rates(fp, start.q_m, start.assoc, start.power_w)
    present = fp.uavs[0].present
    if np.any(rates < np.where(present, fp.uavs[0].min_rate_bps_hz, 0.0) - 1e-12):
        raise PlannerError("internal: the fleet asm start breaks a minimum rate")


def _separation(
    fp: FleetProblem, q_m: FloatArray, k: int
) -> tuple[SeparationRows, SeparationCheck] | None:
    """UAV k's linearised separation rows and exact check against the others' paths."""
    if fp.n_uavs < 2:
        return None
    others = np.delete(q_m, k, axis=0)  # (K-1, N+1, 2), fixed during k's step
    d = fp.min_separation_m

    def rows(q: FloatArray) -> tuple[IntArray, FloatArray, FloatArray]:
        r0 = q[None, :-1] - others[:, :-1]  # (K-1, N, 2) relative positions at slot starts
        v = np.diff(q, axis=0)[None] - np.diff(others, axis=1)
        vv = np.einsum("jni,jni->jn", v, v)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(vv > 0.0, np.clip(-np.einsum("jni,jni->jn", r0, v) / vv, 0.0, 1.0), 0.0)
        closest = r0 + t[..., None] * v
        gap = np.linalg.norm(closest, axis=-1)
        normal = closest / np.maximum(gap, 1e-300)[..., None]
        need = np.minimum(d * (1.0 + ROW_MARGIN), gap)  # the current iterate keeps its rows
        n_slots = q.shape[0] - 1
        seg = np.broadcast_to(np.arange(n_slots), gap.shape)
        point = np.concatenate([seg.ravel(), seg.ravel() + 1])
        nu = np.concatenate([normal.reshape(-1, 2)] * 2)
        other_at = np.concatenate([others[:, :-1].reshape(-1, 2), others[:, 1:].reshape(-1, 2)])
        offset = np.concatenate([need.ravel()] * 2) + np.einsum("ki,ki->k", nu, other_at)
        return point.astype(np.intp), nu, offset

    def check(q: FloatArray) -> bool:
        trial = q_m.copy()
        trial[k] = q
        return bool(chord_min_distances(trial)[k].min() >= d * (1.0 - SEPARATION_RTOL))

    return rows, check


# --------------------------------------------------------------------------- orthogonal


def _orthogonal(fp: FleetProblem, start: FleetState) -> FleetState:
    q_m = np.array(start.q_m, dtype=np.float64)
    assoc = np.asarray(start.assoc, dtype=np.intp)
    power = np.array(start.power_w, dtype=np.float64)
    evals = [evaluate(own_problem(p, assoc, k), q_m[k], power[k]) for k, p in enumerate(fp.uavs)]
    history = [sum(e.total_rate_bps_hz for e in evals)]
    converged = False
    for iteration in range(fp.uavs[0].max_iterations):
        changed = False
        if fp.association is None and fp.n_uavs > 1 and (fp.reassociate or iteration == 0):
            new_assoc = _best_association(fp, q_m, assoc)
            if new_assoc is not None and not np.array_equal(new_assoc, assoc):
                trial = [
                    evaluate(own_problem(p, new_assoc, k), q_m[k]) for k, p in enumerate(fp.uavs)
                ]
                value = sum(e.total_rate_bps_hz for e in trial)
                if all(e.feasible for e in trial) and value >= history[-1] - 1e-12:
                    assoc, evals, changed = new_assoc, trial, True
        settled = True
        for k, problem in enumerate(fp.uavs):
            mine = own_problem(problem, assoc, k)
            if not mine.present.any():
                continue  # it serves nobody: its path changes no rate (and keeps the separation)
            outcome = alternate(
                mine,
                evals[k].breaking_points_m,
                evals[k].power_w,
                "asm",
                1,
                evaluated=evals[k],
                separation=_separation(fp, q_m, k),
            )
            settled &= outcome.converged
            evals[k] = outcome.evaluation
            q_m[k] = evals[k].breaking_points_m
        history.append(sum(e.total_rate_bps_hz for e in evals))
        # A fleet also stops once an iteration gains less than FLEET_MIN_GAIN_REL of the
        # total (a fleet of one keeps the single-UAV asm's rules exactly).
        small = fp.n_uavs > 1 and history[-1] - history[-2] < FLEET_MIN_GAIN_REL * abs(history[-1])
        if (settled or small) and not changed:
            converged = True
            break
    power = np.stack([e.power_w for e in evals])
    return FleetState(q_m, assoc, power, tuple(history), converged)


def _subset_values(fp: FleetProblem, q_m: FloatArray) -> FloatArray:
    """``table[k, n, s]``: UAV k's best slot-n value serving the groups of bitmask s."""
    n_groups = fp.n_groups
    bits = (np.arange(2**n_groups)[:, None] >> np.arange(n_groups)) & 1  # (S, G)
    table = []
    for k, problem in enumerate(fp.uavs):
        gains = trajectory_gains(problem, q_m[k])  # (N, G), 0 where absent
        masked = np.where(bits[:, None, :] > 0, gains[None], 0.0)  # (S, N, G)
        table.append(slot_value(masked, problem.min_rate_bps_hz, problem.max_power_w).T)
    return np.stack(table)  # (K, N, S)


def _best_association(fp: FleetProblem, q_m: FloatArray, assoc: IntArray) -> IntArray | None:
    """The best association at the paths ``q_m`` (orthogonal; module docstring), fixed or
    per slot as the fleet asks; None when there are too many assignments to enumerate."""
    n_uavs, n_groups = fp.n_uavs, fp.n_groups
    if n_uavs**n_groups > MAX_ASSIGNMENTS:
        return None
    table = _subset_values(fp, q_m)  # (K, N, S)
    choices = np.array(list(itertools.product(range(n_uavs), repeat=n_groups)), dtype=np.intp)
    weights = 1 << np.arange(n_groups)
    masks = np.stack([((choices == k) * weights).sum(axis=1) for k in range(n_uavs)])  # (K, A)
    values = sum(table[k][:, masks[k]] for k in range(n_uavs))  # (N, A)
    assert isinstance(values, np.ndarray)
    if fp.reassociate:
        best = np.argmax(values, axis=1)
        if not np.all(np.isfinite(values[np.arange(len(best)), best])):
            return None
        return np.asarray(choices[best], dtype=np.intp)
    total = values.sum(axis=0)
    best_one = int(np.argmax(total))
    if not np.isfinite(total[best_one]):
        return None
    return np.broadcast_to(choices[best_one], assoc.shape).copy()


# --------------------------------------------------------------------------- shared


def _shared(fp: FleetProblem, start: FleetState) -> FleetState:
    q_m = np.array(start.q_m, dtype=np.float64)
    assoc = np.asarray(start.assoc, dtype=np.intp)
    power = np.array(start.power_w, dtype=np.float64)
    present = fp.uavs[0].present
    required = np.where(present, fp.uavs[0].min_rate_bps_hz, 0.0)
    budgets = np.array([p.max_power_w for p in fp.uavs])

    def score(q: FloatArray, p: FloatArray) -> float:
        """The true total, or -inf when a minimum rate is broken."""
        rates = fleet_rates(fp, q, assoc, p)
        return float(rates.sum()) if np.all(rates >= required - 1e-12) else -np.inf

    def repowered(q: FloatArray, start_w: FloatArray, sca_steps: int) -> FloatArray | None:
        gains = np.stack([user_gains(p, q[k]) for k, p in enumerate(fp.uavs)])
        new_power, feasible = shared_power(
            gains,
            present,
            assoc,
            fp.uavs[0].min_rate_bps_hz,
            budgets,
            start_w,
            max_iterations=sca_steps,
        )
        return new_power if feasible.all() else None

    def judge(q: FloatArray, state: list[FloatArray]) -> float:
        """The true total at ``q`` with the current powers, else with powers re-optimised
        (no SCA steps: the totals search and the current powers); keeps the best in state."""
        state[1] = state[0]
        fixed = score(q, state[0])
        if fixed > value:
            return fixed
        trial = repowered(q, state[0], 0)
        if trial is None:
            return -np.inf
        best = score(q, trial)
        if best > fixed:
            state[1] = trial
        return max(best, fixed)

    value = score(q_m, power)
    history = [value]
    converged = False
    for _ in range(fp.uavs[0].max_iterations):
        moved = 0.0
        for k, problem in enumerate(fp.uavs):
            mine = own_problem(problem, assoc, k)
            if not mine.present.any():
                continue  # it serves nobody: its path changes no rate (and keeps the separation)
            # The step sees UAV k's closed-form powers with the single-UAV ASM's slack (no
            # other UAV's interference: a first-order model; the true total judges the step).
            slack = _slackened(mine, q_m[k], power[k], STEP_SLACK_BPS_HZ)
            q_new = _socp_step(mine, q_m[k], slack, separation=_step_rows(fp, q_m, k))
            state = [power, power]
            step, new_value = _shorten(
                fp, mine, q_m, k, q_new, functools.partial(judge, state=state), value
            )
            if step > 0.0:
                power, value = state[1], new_value
            moved = max(moved, step)
        new_power = repowered(q_m, power, SCA_STEPS)
        candidate = -np.inf if new_power is None else score(q_m, new_power)
        gain = 0.0
        if new_power is not None and candidate >= value:
            gain = candidate - value
            power, value = new_power, candidate
        history.append(value)
        if (moved <= EPS_TRAJECTORY_M and gain <= 1e-9 * abs(value)) or history[-1] - history[
            -2
        ] < SHARED_MIN_GAIN_REL * abs(value):
            converged = True
            break
    return FleetState(q_m, assoc, power, tuple(history), converged)


def _step_rows(fp: FleetProblem, q_m: FloatArray, k: int) -> SeparationRows | None:
    pair = _separation(fp, q_m, k)
    return None if pair is None else pair[0]


def _shorten(
    fp: FleetProblem,
    mine: Problem,
    q_m: FloatArray,
    k: int,
    q_new: FloatArray,
    score: Callable[[FloatArray], float],
    value: float,
) -> tuple[float, float]:
    """Take the longest halving of UAV k's step that keeps every constraint and does not
    lower the true total (powers fixed); updates ``q_m[k]``, returns (move, new value)."""
    pair = _separation(fp, q_m, k)
    q_old = q_m[k].copy()
    for i in range(_BACKTRACKS + 1):
        trial = q_old + 0.5**i * (q_new - q_old)
        trial[0], trial[-1] = mine.start_m, mine.end_m
        if not _path_ok(mine, trial) or (pair is not None and not pair[1](trial)):
            continue
        fleet_q = q_m.copy()
        fleet_q[k] = trial
        candidate = score(fleet_q)
        if candidate >= value:
            q_m[k] = trial
            return float(np.linalg.norm(trial - q_old)), candidate
    return 0.0, value


def _path_ok(problem: Problem, q: FloatArray) -> bool:
    """Speed, energy and airspace of one UAV's path (its rates are judged fleet-wide)."""
    if np.any(segment_lengths(q) > problem.max_step_m * (1.0 + DISTANCE_RTOL)):
        return False
    if not within_energy_budget(problem, q):
        return False
    return problem.airspace is None or _allowed(problem, q)


def evaluations(fp: FleetProblem, state: FleetState) -> list[Evaluation]:
    """Each UAV's single-UAV evaluation over its own groups (orthogonal figures)."""
    return [
        evaluate(own_problem(p, state.assoc, k), state.q_m[k], state.power_w[k])
        for k, p in enumerate(fp.uavs)
    ]


def simple_start(fp: FleetProblem) -> FleetState:
    """A feasible start without the global method: straight lines (pushed apart by the
    separation repair of :mod:`planner.fleet.separation` where they cross), the best
    association on them (orthogonal; shared: see :func:`_shared_start`), exact powers.

    Raises :class:`NoSimpleStart` naming why when the lines cannot be kept ``d`` apart,
    leave the airspace or the energy budget, or cannot meet the minimum rates.
    """
    q_m = np.stack([straight_line(p) for p in fp.uavs])
    if fp.n_uavs > 1 and min_separation_m(q_m) < fp.min_separation_m * (1 - SEPARATION_RTOL):
        # Straight lines that cross: the global method's separation repair pushes them apart.
        steps = np.array([p.max_step_m for p in fp.uavs])
        repaired = repair(q_m, steps, fp.min_separation_m)
        if repaired is None or not all(_path_ok(p, repaired[k]) for k, p in enumerate(fp.uavs)):
            # the complete fallback: each UAV in turn round the lines fixed before it
            lines = [Uav(p, None, q_m[k]) for k, p in enumerate(fp.uavs)]
            repaired = prioritised(
                lines,
                fp.min_separation_m,
                lambda q: all(_path_ok(p, q[k]) for k, p in enumerate(fp.uavs)),
            )
        if repaired is None or min_separation_m(repaired) < fp.min_separation_m * (
            1 - SEPARATION_RTOL
        ):
            raise NoSimpleStart(
                "fleet asm start: the straight lines come closer than min_separation_m and "
                "neither the separation repair nor prioritised re-planning found a way round "
                "(try solver.method global)"
            )
        q_m = repaired
    if not all(_path_ok(p, q_m[k]) for k, p in enumerate(fp.uavs)):
        raise NoSimpleStart(
            "fleet asm start: a straight line leaves the airspace or the energy budget "
            "(try solver.method global)"
        )
    shape = fp.uavs[0].present.shape
    if fp.association is not None:
        assoc = np.broadcast_to(np.asarray(fp.association, dtype=np.intp), shape).copy()
    else:
        found = _best_association(fp, q_m, np.zeros(shape, dtype=np.intp))
        if found is None and fp.bands != "shared":
            raise NoSimpleStart(
                "fleet asm start: no association meets the minimum rates on straight lines "
                "(try solver.method global)"
            )
        assoc = np.zeros(shape, dtype=np.intp) if found is None else found
    if fp.bands == "shared":
        return _shared_start(fp, q_m, assoc)
    evals = [evaluate(own_problem(p, assoc, k), q_m[k]) for k, p in enumerate(fp.uavs)]
    if not all(e.feasible for e in evals):
        raise NoSimpleStart(
            "fleet asm start: the minimum rates cannot be met on straight lines "
            "(try solver.method global)"
        )
    return FleetState(q_m, assoc, np.stack([e.power_w for e in evals]))


def _shared_start(fp: FleetProblem, q_m: FloatArray, assoc: IntArray) -> FleetState:
    """The best shared-band start on the straight lines among the given association (auto:
    the orthogonal bands' best), each group to the UAV of largest summed gain, and (auto)
    one UAV serving every group (no interference between UAVs)."""
    shape = assoc.shape
    candidates = [assoc]
    if fp.association is None:
        score = np.stack([trajectory_gains(p, q_m[k]).sum(axis=0) for k, p in enumerate(fp.uavs)])
        candidates.append(np.broadcast_to(np.argmax(score, axis=0), shape).copy())
        candidates += [np.full(shape, k, dtype=np.intp) for k in range(fp.n_uavs)]
    gains = np.stack([user_gains(p, q_m[k]) for k, p in enumerate(fp.uavs)])
    budgets = np.array([p.max_power_w for p in fp.uavs])
    best: FleetState | None = None
    best_value = -np.inf
    for candidate in candidates:
        power, feasible = shared_power(
            gains,
            fp.uavs[0].present,
            candidate,
            fp.uavs[0].min_rate_bps_hz,
            budgets,
            max_iterations=0,  # the asm's own power steps run the SCA
        )
        if not feasible.all():
            continue
        value = float(fleet_rates(fp, q_m, candidate, power).sum())
        if value > best_value:
            best, best_value = FleetState(q_m, candidate, power), value
    if best is None:
        raise NoSimpleStart(
            "fleet asm start: the minimum rates cannot be met on straight lines (shared "
            "band; try solver.method global)"
        )
    return best


#: Re-plans of the chords with a wider separation when the fitted trajectories of a
#: kinematic fleet come closer than d: each widens the chords' d by this factor times the
#: shortfall of the trajectories.
KINEMATIC_SEPARATION_ROUNDS = 5
WIDEN_FACTOR = 1.5


def _chord_problem(fp: FleetProblem, d: float) -> FleetProblem:
    """The velocity-limited fleet (no kinematics) at least ``d`` apart: what the asm plans
    before each kinematic UAV's trajectory is fitted to its breaking points."""
    uavs = tuple(dataclasses.replace(p, kinematics=None) for p in fp.uavs)
    return dataclasses.replace(fp, uavs=uavs, min_separation_m=d)


def _fleet_distances(
    fp: FleetProblem, q_m: FloatArray, fits: list[KinematicPlan | None]
) -> FloatArray:
    """Every pair's least distance: chords in closed form between UAVs without kinematics,
    else the sampled trajectories (a UAV without kinematics sampled along its chords)."""
    samples = [None if f is None else f.result.trajectory.position_m for f in fits]
    return mixed_min_distances(q_m, samples, samples_per_slot(fp.uavs[0].slot_duration_s))


def _fit(fp: FleetProblem, state: FleetState, notes: list[str]) -> list[KinematicPlan | None]:
    """Each kinematic UAV's trajectory nearest to its breaking points on its own groups
    (:func:`planner.kinematic_plan.kinematic_plan`, as for one UAV)."""
    from planner.kinematic_plan import kinematic_plan  # kinematics only (scipy, clarabel)

    fits: list[KinematicPlan | None] = []
    for k, problem in enumerate(fp.uavs):
        if problem.kinematics is None:
            fits.append(None)
            continue
        mine = own_problem(problem, state.assoc, k)
        own: list[str] = []
        try:
            fits.append(kinematic_plan(mine, evaluate(mine, state.q_m[k]), own))
        except KinematicsInfeasible as exc:
            field = exc.field_name.removeprefix("uav.")
            raise KinematicsInfeasible(
                f"uavs[{k}].{field}" if exc.field_name.startswith("uav.") else field,
                f"UAV {fp.names[k]!r}: {exc.reason}",
            ) from exc
        notes += [f"UAV {fp.names[k]!r}: {note}" for note in own]
    return fits


def _fitted(
    fp: FleetProblem, state: FleetState, notes: list[str]
) -> tuple[FleetState, list[KinematicPlan | None]]:
    """Kinematics: the fitted trajectories' breaking points, the fleet's powers on them and
    the fits, separated on the samples (``d`` along the sampled trajectories).  When the
    fits come closer than d, the chords are planned again with their d widened by
    :data:`WIDEN_FACTOR` times the shortfall (at most :data:`KINEMATIC_SEPARATION_ROUNDS`)."""
    d = planned_d = fp.min_separation_m
    for _ in range(KINEMATIC_SEPARATION_ROUNDS + 1):
        fits = _fit(fp, state, notes)
        q = np.stack(
            [
                state.q_m[k] if f is None else f.evaluation.breaking_points_m
                for k, f in enumerate(fits)
            ]
        )
        power, feasible = fleet_power(fp, q, state.assoc)
        if not feasible.all():
            slots = ", ".join(str(int(n) + 1) for n in np.flatnonzero(~feasible))
            raise Infeasible(
                [],
                0.0,
                f"slots {slots}: the minimum rates cannot all hold along the fitted kinematic "
                "trajectories (the fleet's powers on their breaking points); try solver.method "
                "global",
            )
        dist = _fleet_distances(fp, q, fits)
        if float(dist.min()) >= d * (1.0 - SEPARATION_RTOL):
            converged = state.converged
            total = float(fleet_rates(fp, q, state.assoc, power).sum())
            notes.append(
                f"kinematics: trajectories fitted to the asm's breaking points, total "
                f"{state.history[-1]:.6g} -> {total:.6g} bit/s/Hz, separation on the samples"
            )
            fitted = FleetState(q, state.assoc, power, (*state.history, total), converged)
            return fitted, fits
        i, j = np.unravel_index(int(np.argmin(dist)), dist.shape)
        planned_d = planned_d + WIDEN_FACTOR * (d - float(dist[i, j])) + 1e-3 * d
        notes.append(
            f"kinematics: UAVs {fp.names[min(i, j)]!r} and {fp.names[max(i, j)]!r} came "
            f"{float(dist[i, j]):.6g} m close on the fitted trajectories; the chords planned "
            f"again {planned_d:.6g} m apart"
        )
        try:
            chords = _chord_problem(fp, planned_d)
            state = asm_fleet(chords, simple_start(chords))
        except NoSimpleStart:
            break
    i, j = np.unravel_index(int(np.argmin(dist)), dist.shape)
    raise Infeasible(
        [],
        0.0,
        f"UAVs {fp.names[min(i, j)]!r} and {fp.names[max(i, j)]!r} come {float(dist[i, j]):.6g} m "
        f"close on their fitted kinematic trajectories (min_separation_m {d:g}), also with the "
        "chords planned farther apart; try solver.method global",
    )


class NoSimpleStart(PlannerError):
    """:func:`simple_start` found no feasible start (the caller may start from ``global``)."""


def state_from_result(result: FleetResult) -> FleetState:
    """A fleet plan (e.g. ``global``'s) as a start for :func:`asm_fleet`."""
    q_m = np.stack([u.breaking_points_m for u in result.uavs])
    power = np.stack([u.power_w for u in result.uavs])
    return FleetState(q_m, np.asarray(result.association, dtype=np.intp), power)


def plan_asm(fp: FleetProblem, start: FleetState | None = None) -> FleetResult:
    """``solver.method: asm`` for a fleet: :func:`asm_fleet` from ``start`` (None: the
    :func:`simple_start`, which raises :class:`NoSimpleStart` when it finds none), as a
    :class:`~planner.fleet.result.FleetResult` (no bound: ``upper_bound_bps_hz`` null)."""
    for k, p in enumerate(fp.uavs):
        if p.kinematics is not None and p.energy_budget_j is not None:
            raise InvalidProblem(
                f"uavs[{k}].energy_budget_j",
                "with kinematics is planned by the fleet global only (use solver.method global)",
            )
    started = time.perf_counter()
    notes = []
    kinematic = any(p.kinematics is not None for p in fp.uavs)
    chords = _chord_problem(fp, fp.min_separation_m) if kinematic else fp
    if start is None:
        start = simple_start(chords)
        notes.append("asm start: straight lines, the best association on them, exact powers")
    else:
        notes.append("asm start: the given plan")
    if fp.bands == "shared" and fp.association is None:
        notes.append("asm, shared band: the association of the start is kept")
    elif fp.association is None and fp.n_uavs**fp.n_groups > MAX_ASSIGNMENTS:
        notes.append(f"asm: {fp.n_uavs}^{fp.n_groups} associations: the start's is kept")
    elif fp.association is None and not fp.reassociate:
        notes.append("asm: one association for every slot, the best on the first iterate")
    state = asm_fleet(chords, start)
    fits: list[KinematicPlan | None] = [None] * fp.n_uavs
    if kinematic:
        state, fits = _fitted(fp, state, notes)
    rates = fleet_rates(fp, state.q_m, state.assoc, state.power_w)
    uavs = []
    for k, (name, problem) in enumerate(zip(fp.names, fp.uavs, strict=True)):
        served = state.assoc == k
        flight = flight_energy(problem.propulsion, state.q_m[k], problem.slot_duration_s)
        kin = fits[k]
        uavs.append(
            FleetUav(
                name=name,
                breaking_points_m=state.q_m[k],
                power_w=np.where(served, state.power_w[k], 0.0),
                rates_bps_hz=np.where(served, rates, 0.0),
                altitude_m=problem.altitude_m,
                propulsion_energy_j=flight.energy_j
                if kin is None
                else float(kin.propulsion_power_w.sum() * problem.slot_duration_s),
                propulsion_power_w=flight.power_w if kin is None else kin.propulsion_power_w,
                velocities_mps=None if kin is None else kin.result.velocities_mps,
                trajectory=None if kin is None else kin.result.trajectory,
            )
        )
    separation = min_separation_m(state.q_m)
    if kinematic:
        separation = float(_fleet_distances(fp, state.q_m, fits).min())
    if separation < fp.min_separation_m * (1.0 - SEPARATION_RTOL):
        raise PlannerError("internal: a fleet asm plan closer than min_separation_m")
    return FleetResult(
        method="asm",
        status="converged" if state.converged else "iteration_limit",
        group_names=fp.group_names,
        slot_duration_s=fp.uavs[0].slot_duration_s,
        uavs=tuple(uavs),
        association=state.assoc,
        rates_bps_hz=rates,
        min_separation_m=separation,
        upper_bound_bps_hz=None,
        fleet=fp.options_dict(),
        iterations=list(state.history),
        solve_time_s=time.perf_counter() - started,
        notes=notes,
    )


__all__ = [
    "FleetState",
    "NoSimpleStart",
    "asm_fleet",
    "evaluations",
    "min_separation_m",
    "own_problem",
    "plan_asm",
    "simple_start",
    "state_from_result",
]
