"""Issue 21: ``solver.rate_model: path``, rates time-averaged along the flown path.

Each slot's rate is averaged over the slot along the trajectory (trapezoid over
the ``m + 1`` samples of :mod:`planner.kinematics.spline`'s rule): along the cubic
pieces with kinematics, along the straight constant-speed chords without.  The
minimum rates must hold for these averages.

The power of a slot (:func:`path_power`): the closed-form optimum at the breaking
point's gains for raised minimum rates, the raise of each group being what its
path average lacks, repeated until every average meets its minimum (every step
only raises requirements, so the averages increase).  The path (without
kinematics, :func:`path_search`): a pattern search over each breaking point in
turn, within the speed limit (and the airspace), on the two slots' path-averaged
totals, steps halving from S_max / 4.  With kinematics the trajectory is the
breaking-point plan's (its cubic pieces); only the powers follow the path model.
Neither is certified: ``upper_bound_bps_hz`` is null under this model.
"""

from __future__ import annotations

import numpy as np

from planner.airspace.zones import geometry
from planner.errors import Infeasible
from planner.kinematics.spline import samples_per_slot
from planner.model import BoolArray, FloatArray, normalised_gains, rates_bps_hz
from planner.power import optimal_power
from planner.problem import Problem

#: Raises of the requirements per slot at most, and the path-average tolerance.
POWER_ROUNDS = 40
RATE_ATOL = 1e-12
#: Pattern search: sweeps at most, first step (fraction of S_max), smallest step.
SEARCH_SWEEPS = 40
SEARCH_STEP = 0.25
SEARCH_MIN_STEP = 1e-4
_DIRECTIONS = (
    np.array(
        [[1, 0], [-1, 0], [0, 1], [0, -1], [1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=np.float64
    )
    / np.array([1, 1, 1, 1, np.sqrt(2), np.sqrt(2), np.sqrt(2), np.sqrt(2)])[:, None]
)


def chord_samples(q: FloatArray, m: int) -> FloatArray:
    """(N, m + 1, 2): every slot's samples along its straight chord at constant speed."""
    s = np.arange(m + 1, dtype=np.float64) / m
    return np.asarray(q[:-1, None, :] + s[None, :, None] * (q[1:] - q[:-1])[:, None, :])


def _gains(problem: Problem, rows: np.ndarray, points: FloatArray) -> FloatArray:
    """Gains of slots ``rows`` at ``points`` (len(rows), ..., 2) -> (len(rows), ..., G)."""
    users = problem.users_m[rows]
    present = problem.present[rows]
    extra = points.ndim - 2
    for _ in range(extra):
        users, present = users[:, None], present[:, None]
    return normalised_gains(
        points, users, present, problem.altitude_m, problem.gamma0, problem.channel_model
    )


def path_power(
    problem: Problem, rows: np.ndarray, point_gains: FloatArray, sample_gains: FloatArray
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Powers (..., G), path-averaged rates (..., G) and feasibility (...) of slots ``rows``.

    ``point_gains`` (S, ..., G) at the breaking points, ``sample_gains`` (S, ..., K, G)."""
    present = problem.present[rows]
    while present.ndim < point_gains.ndim:
        present = present[:, None]
    required = np.where(present, problem.min_rate_bps_hz, 0.0)
    target = required.copy()
    power = np.zeros_like(point_gains)
    rates = np.zeros_like(point_gains)
    ok = np.zeros(point_gains.shape[:-1], dtype=bool)
    for _ in range(POWER_ROUNDS):
        alloc = optimal_power(point_gains, target, problem.max_power_w)
        power = alloc.power_w
        flat = rates_bps_hz(sample_gains, power[..., None, :])
        k = flat.shape[-2]
        rates = (flat.sum(axis=-2) - 0.5 * (flat[..., 0, :] + flat[..., -1, :])) / (k - 1)
        short = required - rates
        ok = alloc.feasible & np.all(short <= RATE_ATOL, axis=-1)
        if np.all(ok | ~alloc.feasible):
            break
        target = np.where(short > RATE_ATOL, target + short + 1e-9, target)
    return power, rates, ok


def slot_path(
    problem: Problem, q: FloatArray, samples: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Every slot's path power and path-averaged rates along ``samples`` (N, K, 2);
    raises :class:`Infeasible` naming the slots whose averages cannot meet the minimums."""
    rows = np.arange(problem.slots)
    power, rates, ok = path_power(
        problem, rows, _gains(problem, rows, q[1:]), _gains(problem, rows, samples)
    )
    if not ok.all():
        bad = ", ".join(str(int(n) + 1) for n in np.flatnonzero(~ok))
        raise Infeasible(
            slots=[],
            max_common_min_rate_bps_hz=0.0,
            detail=f"the path-averaged minimum rates cannot be met in slots {bad}",
        )
    return power, rates


def path_search(problem: Problem, q: FloatArray) -> FloatArray:
    """Without kinematics: the pattern search of the module docstring from ``q``."""
    m = samples_per_slot(problem.slot_duration_s)
    q = q.copy()
    step_max = problem.max_step_m
    geom = None if problem.airspace is None else geometry(problem.airspace, step_max)
    _, rates = slot_path(problem, q, chord_samples(q, m))
    value = rates.sum(axis=1)
    h = SEARCH_STEP * step_max
    s = np.arange(m + 1, dtype=np.float64) / m
    for _ in range(SEARCH_SWEEPS):
        improved = False
        for n in range(1, problem.slots):
            cands = q[n] + h * _DIRECTIONS  # (C, 2)
            inside = (np.linalg.norm(cands - q[n - 1], axis=1) <= step_max) & (
                np.linalg.norm(q[n + 1] - cands, axis=1) <= step_max
            )
            if geom is not None and inside.any():
                idx = np.flatnonzero(inside)
                allowed = geom.segments_allowed(np.repeat(q[n - 1][None], len(idx), 0), cands[idx])
                allowed &= geom.segments_allowed(cands[idx], np.repeat(q[n + 1][None], len(idx), 0))
                inside[idx] = allowed
            if not inside.any():
                continue
            cands = cands[inside]
            rows = np.array([n - 1, n])
            # slot n: q[n-1] -> cand (point cand); slot n+1: cand -> q[n+1] (point q[n+1])
            first = q[n - 1] + s[None, :, None] * (cands[:, None, :] - q[n - 1])
            second = cands[:, None, :] + s[None, :, None] * (q[n + 1] - cands[:, None, :])
            samples = np.stack([first, second])  # (2, C, K, 2)
            points = np.stack([cands, np.broadcast_to(q[n + 1], cands.shape)])  # (2, C, 2)
            _, r, ok = path_power(
                problem, rows, _gains(problem, rows, points), _gains(problem, rows, samples)
            )
            total = np.where(ok.all(axis=0), r.sum(axis=-1).sum(axis=0), -np.inf)
            best = int(np.argmax(total))
            if total[best] > value[n - 1] + value[n] + 1e-12:
                q[n] = cands[best]
                value[n - 1], value[n] = r[0, best].sum(), r[1, best].sum()
                improved = True
        if not improved:
            h /= 2.0
            if h < SEARCH_MIN_STEP * step_max:
                break
    return q


__all__ = ["chord_samples", "path_power", "path_search", "slot_path"]
