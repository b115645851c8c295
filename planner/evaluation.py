"""Evaluate trajectories of a :class:`~planner.problem.Problem`: gains, exact power, rates."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from planner.altitude import altitude_grid
from planner.energy import flight_energy
from planner.model import FloatArray, IntArray, normalised_gains, rates_bps_hz, segment_lengths
from planner.power import optimal_power, slot_scorer
from planner.problem import DISTANCE_RTOL, Problem


def trajectory_gains(problem: Problem, breaking_points_m: FloatArray) -> FloatArray:
    """Normalised gains ``(N, G)`` of every slot along ``q[0..N]`` (slot n uses q[n])."""
    return normalised_gains(
        breaking_points_m[1:],
        problem.users_m,
        problem.present,
        _slot_altitudes(problem),
        problem.gamma0,
        problem.channel_model,
    )


def values_at(problem: Problem, rows: IntArray, points_m: FloatArray) -> FloatArray:
    """Exact slot values at candidate points.

    Parameters
    ----------
    rows : (S,) slot rows (slot n is row n-1).
    points_m : (S, M, 2) candidates for each of those slots.

    Returns
    -------
    (S, M) optimal sum rates (``-inf`` where the minimum rates cannot be met).
    """
    rows = np.asarray(rows, dtype=np.intp)
    users = problem.users_m[rows][:, None]
    present = problem.present[rows][:, None]
    gains = normalised_gains(
        points_m,
        users,
        present,
        problem.altitude_m
        if problem.slot_altitudes_m is None
        else problem.slot_altitudes_m[rows][:, None, None],
        problem.gamma0,
        problem.channel_model,
    )
    return slot_scorer(problem.min_rate_bps_hz, problem.max_power_w)(gains)


def lattice_values(
    problem: Problem, rows: IntArray, points_m: FloatArray, chunk: int = 1 << 21
) -> FloatArray:
    """Slot values ``(S, M)`` of the same points ``(M, 2)`` for slots ``rows``; memory-bounded.

    Slots with identical users are evaluated once.
    """
    rows = np.asarray(rows, dtype=np.intp)
    if problem.altitude_range is not None and problem.slot_altitudes_m is None:
        return _best_altitude_values(problem, rows, points_m, chunk)
    if problem.users_fixed and problem.slot_altitudes_m is None:
        once = values_at(problem, rows[:1], points_m[None])
        return np.repeat(once, len(rows), axis=0)
    per_row = max(1, chunk // max(1, points_m.shape[0] * problem.users_m[0].size))
    out = np.empty((len(rows), len(points_m)))
    for lo in range(0, len(rows), per_row):
        part = rows[lo : lo + per_row]
        out[lo : lo + len(part)] = values_at(
            problem, part, np.broadcast_to(points_m, (len(part), *points_m.shape))
        )
    return out


def _slot_altitudes(problem: Problem) -> float | FloatArray:
    """Issue 12: the altitude of every slot, ``(N, 1)``, or the one altitude."""
    if problem.slot_altitudes_m is None:
        return problem.altitude_m
    return problem.slot_altitudes_m[:, None]


#: Issue 12: altitudes tried per lattice point when the altitude is a variable.
LATTICE_ALTITUDE_LEVELS = 25


def _best_altitude_values(
    problem: Problem, rows: IntArray, points_m: FloatArray, chunk: int
) -> FloatArray:
    """Issue 12: each point's best value over an altitude grid (the climb limit relaxed)."""
    assert problem.altitude_range is not None
    spec = problem.altitude_range
    levels = (
        np.array([spec.min_m])
        if problem.channel_model.free_space
        else altitude_grid(spec, LATTICE_ALTITUDE_LEVELS)
    )
    best = np.full((len(rows), len(points_m)), -np.inf)
    for z in levels:
        fixed = replace(problem, slot_altitudes_m=np.full(problem.slots, float(z)))
        np.maximum(best, lattice_values(fixed, rows, points_m, chunk), out=best)
    return best


@dataclass(frozen=True)
class Evaluation:
    """A trajectory with its exact power, evaluated under the model's true SIC order."""

    breaking_points_m: FloatArray  # (N+1, 2)
    power_w: FloatArray  # (N, G)
    rates_bps_hz: FloatArray  # (N, G)
    feasible: bool
    total_rate_bps_hz: float


def evaluate(
    problem: Problem, breaking_points_m: FloatArray, power_w: FloatArray | None = None
) -> Evaluation:
    """Evaluate ``q`` with the given power, or with the exact optimal power when omitted.

    ``feasible`` checks every constraint of eq. ``optimizationproblemmain``:
    endpoints, speed, minimum rates (present groups) and the power budget.
    """
    gains = trajectory_gains(problem, breaking_points_m)
    if power_w is None:
        power_w = optimal_power(gains, problem.min_rate_bps_hz, problem.max_power_w).power_w
    rates = rates_bps_hz(gains, power_w)
    return Evaluation(
        breaking_points_m=breaking_points_m,
        power_w=power_w,
        rates_bps_hz=rates,
        feasible=is_feasible(problem, breaking_points_m, power_w, rates),
        total_rate_bps_hz=float(rates.sum()),
    )


#: Tolerances of :func:`is_feasible`: rates (absolute, bit/s/Hz) and the power budget (relative).
RATE_ATOL_BPS_HZ = 1e-12
POWER_RTOL = 1e-12
#: Issue 12: relative tolerance of the energy budget.
ENERGY_RTOL = 1e-9


def propulsion_energy_j(problem: Problem, q: FloatArray) -> float:
    """Issue 12: propulsion energy of the trajectory ``q`` (:mod:`planner.energy`)."""
    return flight_energy(problem.propulsion, q, problem.slot_duration_s).energy_j


def within_energy_budget(problem: Problem, q: FloatArray) -> bool:
    """Issue 12: True without a budget, else whether ``q``'s energy keeps ``energy_budget_j``."""
    if problem.energy_budget_j is None:
        return True
    return propulsion_energy_j(problem, q) <= problem.energy_budget_j * (1.0 + ENERGY_RTOL)


def is_feasible(problem: Problem, q: FloatArray, power_w: FloatArray, rates: FloatArray) -> bool:
    """All constraints of eq. ``optimizationproblemmain`` hold (rates in bit/s/Hz)."""
    # Array methods rather than np.all / np.any / np.array_equal: the same tests, without
    # the wrappers' cost, which on these small arrays is most of the time (every ASM trial).
    if q.shape != (problem.slots + 1, 2) or not np.isfinite(q).all():
        return False
    if not ((q[0] == problem.start_m).all() and (q[-1] == problem.end_m).all()):
        return False
    if (segment_lengths(q) > problem.max_step_m * (1.0 + DISTANCE_RTOL)).any():
        return False
    if not within_energy_budget(problem, q):  # issue 12
        return False
    if (power_w < 0.0).any() or (
        power_w.sum(axis=1) > problem.max_power_w * (1.0 + POWER_RTOL)
    ).any():
        return False
    required = np.where(problem.present, problem.min_rate_bps_hz, 0.0)
    return bool((rates >= required - RATE_ATOL_BPS_HZ).all())


def straight_line(problem: Problem) -> FloatArray:
    """Constant-speed straight flight from start to end, ``(N+1, 2)``."""
    t = np.linspace(0.0, 1.0, problem.slots + 1)[:, None]
    q = problem.start_m + t * (problem.end_m - problem.start_m)
    q[-1] = problem.end_m
    return q
