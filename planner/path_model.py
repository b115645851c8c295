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

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from planner.airspace.zones import geometry
from planner.errors import Infeasible
from planner.kinematics.clearance import sampled_clearance_m
from planner.kinematics.fit import fit
from planner.kinematics.path import SlotSamples, path_propulsion_power_w
from planner.kinematics.spline import Spline, samples_per_slot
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


#: The search on the curve (with kinematics, :func:`kinematic_path_search`).  Gradient
#: stage: rounds at most, the forward-difference step and the first line-search step
#: (fractions of S_max), halvings of a line search.  Pattern stage: sweeps at most, first
#: and smallest step (fractions of S_max).  Refits at most in all, and the weight that
#: holds every breaking point of a candidate's refit (the velocities are refitted, the
#: points stay where the move put them unless a limit makes the fit move them).
KIN_GRADIENT_ROUNDS = 8
KIN_GRADIENT_EPS = 1e-3
KIN_GRADIENT_STEP = 0.125
KIN_LINE_HALVINGS = 5
KIN_SEARCH_SWEEPS = 16
KIN_SEARCH_STEP = 0.125
KIN_SEARCH_MIN_STEP = 2e-3
KIN_SEARCH_MAX_FITS = 640
KIN_REFIT_WEIGHT = 1e4
#: Relative slack of the energy check (the budget's, :data:`planner.plan.ENERGY_RTOL`).
ENERGY_RTOL = 1e-9


@dataclass(frozen=True)
class KinematicPath:
    """What :func:`kinematic_path_search` found: the trajectory, its slots' path powers and
    path-averaged rates (N, G), the start's path total, and the search's counts."""

    spline: Spline
    power_w: FloatArray
    path_rates_bps_hz: FloatArray
    start_total_bps_hz: float
    fits: int
    accepted: int


class _Candidate(NamedTuple):
    """A refitted trajectory and its slots' sampled positions (N, m + 1, 2)."""

    spline: Spline
    position_m: FloatArray


class _CurveSearch:
    """The state of :func:`kinematic_path_search`: the best trajectory so far, its path
    powers, rates and total, and the checks every candidate passes."""

    def __init__(
        self,
        problem: Problem,
        spline: Spline,
        energy_cap_j: float | None,
        start_power_w: FloatArray | None,
    ) -> None:
        self.problem = problem
        self.m = samples_per_slot(problem.slot_duration_s)
        self.rows = np.arange(problem.slots)
        self.limits, self.boundary = problem.kinematic_limits(), problem.kinematic_boundary()
        self.weights = np.full(problem.slots + 1, KIN_REFIT_WEIGHT)
        pos, vel = spline.slot_samples(self.m)
        start_energy = _energy_j(problem, pos, vel)
        self.cap = None if energy_cap_j is None else max(energy_cap_j, start_energy)
        # raises Infeasible when the start's path averages cannot meet the minimums
        self.power, self.rates = slot_path(problem, spline.q, pos)
        if start_power_w is not None:
            self._keep_better_start_powers(pos, start_power_w)
        self.best, self.value = spline, float(self.rates.sum())
        self.fits = self.accepted = 0

    def _keep_better_start_powers(self, pos: FloatArray, power_w: FloatArray) -> None:
        """Per slot, the start's own powers (the breaking-point plan's) where they meet the
        path-averaged minimums and give a larger path-averaged slot total."""
        problem, rows = self.problem, self.rows
        gains = _gains(problem, rows, pos)  # (N, m + 1, G)
        flat = rates_bps_hz(gains, np.asarray(power_w)[:, None, :])
        k = flat.shape[-2]
        rates = (flat.sum(axis=-2) - 0.5 * (flat[..., 0, :] + flat[..., -1, :])) / (k - 1)
        required = np.where(problem.present, problem.min_rate_bps_hz, 0.0)
        ok = np.all(required - rates <= RATE_ATOL, axis=-1)
        better = ok & (rates.sum(axis=-1) > self.rates.sum(axis=-1))
        self.power = np.where(better[:, None], power_w, self.power)
        self.rates = np.where(better[:, None], rates, self.rates)

    def refit(self, target: FloatArray) -> _Candidate | None:
        """The whole horizon fitted to ``target``, when it passes every check but the rates.

        :func:`planner.kinematics.fit.fit` returns only trajectories whose hull maxima keep
        V, A and J (:func:`planner.kinematics.fit.within_limits`), else None."""
        self.fits += 1
        candidate = fit(target, self.weights, self.limits, self.boundary)
        if candidate is None:
            return None
        problem, m = self.problem, self.m
        pos, vel = candidate.slot_samples(m)
        if self.cap is not None and _energy_j(problem, pos, vel) > self.cap * (1 + ENERGY_RTOL):
            return None
        if problem.airspace is not None:
            assert problem.kinematics is not None
            samples = candidate.sample(m)
            checked = sampled_clearance_m(
                problem.airspace,
                samples.position_m,
                problem.kinematics.max_accel_mps2,
                samples.dt_s,
            )
            if checked is not None and checked[0] < checked[1]:
                return None
        return _Candidate(candidate, pos)

    def totals(self, candidates: list[_Candidate]) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Path totals (C,) (-inf where a path-averaged minimum fails), powers and rates
        (N, C, G) of the candidates, all slots of all of them in one batch."""
        problem, rows = self.problem, self.rows
        points = np.stack([c.spline.q[1:] for c in candidates], axis=1)  # (N, C, 2)
        samples = np.stack([c.position_m for c in candidates], axis=1)  # (N, C, m + 1, 2)
        power, rates, ok = path_power(
            problem, rows, _gains(problem, rows, points), _gains(problem, rows, samples)
        )
        return np.where(ok.all(axis=0), rates.sum(axis=(0, 2)), -np.inf), power, rates

    def take_best(self, candidates: list[_Candidate]) -> bool:
        """Move to the best candidate when its path total is above the current one."""
        if not candidates:
            return False
        totals, power, rates = self.totals(candidates)
        k = int(np.argmax(totals))
        if not totals[k] > self.value + RATE_ATOL:
            return False
        self.best, self.value = candidates[k].spline, float(totals[k])
        self.power, self.rates = power[:, k], rates[:, k]
        self.accepted += 1
        return True

    def gradient_stage(self) -> None:
        """Steps along the forward-difference gradient of the path total in the breaking
        points (each partial one refit), with a halving line search from the last step."""
        problem = self.problem
        eps = KIN_GRADIENT_EPS * problem.max_step_m
        step = KIN_GRADIENT_STEP * problem.max_step_m
        inner = [(n, c) for n in range(1, problem.slots) for c in range(2)]
        for _ in range(KIN_GRADIENT_ROUNDS):
            if self.fits + len(inner) + KIN_LINE_HALVINGS > KIN_SEARCH_MAX_FITS:
                return
            probes: list[tuple[int, int, _Candidate]] = []
            for n, c in inner:
                target = self.best.q.copy()
                target[n, c] += eps
                probe = self.refit(target)
                if probe is not None:
                    probes.append((n, c, probe))
            if not probes:
                return
            totals, _, _ = self.totals([p for _, _, p in probes])
            grad = np.zeros_like(self.best.q)
            for (n, c, _), total in zip(probes, totals, strict=True):
                if np.isfinite(total):
                    grad[n, c] = (total - self.value) / eps
            norm = float(np.linalg.norm(grad))
            if norm == 0.0:
                return
            for _ in range(KIN_LINE_HALVINGS):
                moved = self.refit(self.best.q + step * grad / norm)
                if moved is not None and self.take_best([moved]):
                    step *= 2.0
                    break
                step /= 2.0
            else:
                return

    def pattern_stage(self) -> None:
        """Each breaking point in turn moved by h in eight directions, the best kept; h
        halves after a sweep without a gain."""
        problem = self.problem
        h = KIN_SEARCH_STEP * problem.max_step_m
        for _ in range(KIN_SEARCH_SWEEPS):
            improved = False
            for n in range(1, problem.slots):
                if self.fits + len(_DIRECTIONS) > KIN_SEARCH_MAX_FITS:
                    return
                candidates: list[_Candidate] = []
                for direction in _DIRECTIONS:
                    target = self.best.q.copy()
                    target[n] += h * direction
                    candidate = self.refit(target)
                    if candidate is not None:
                        candidates.append(candidate)
                improved |= self.take_best(candidates)
            if not improved:
                h /= 2.0
                if h < KIN_SEARCH_MIN_STEP * problem.max_step_m:
                    return


def kinematic_path_search(
    problem: Problem,
    spline: Spline,
    energy_cap_j: float | None = None,
    start_power_w: FloatArray | None = None,
) -> KinematicPath:
    r"""With kinematics: the path-averaged total maximised over the breaking points.

    From ``spline`` (the breaking-point plan's trajectory), every candidate is the whole
    horizon refitted (:func:`planner.kinematics.fit.fit`: velocities, and with J the
    acceleration's continuity, over every slot, the breaking points held by
    :data:`KIN_REFIT_WEIGHT`) to moved breaking points, and it is kept only when

    * the fit exists and keeps V, A (and J) at every instant (the hull cones, checked
      again by :func:`planner.kinematics.fit.within_limits`), the start and end states;
    * with an airspace, its samples clear every zone by the margin plus the chord sag
      (every point of p(t), :func:`planner.kinematics.clearance.sampled_clearance_m`);
    * its propulsion energy along the samples keeps ``energy_cap_j`` (or, when the
      start does not, the start's energy);
    * every slot's path-averaged minimum rates hold with the path powers
      (:func:`path_power`), and the path-averaged total is above the best so far.

    Two stages share :data:`KIN_SEARCH_MAX_FITS` refits: steps along the
    forward-difference gradient of the path total in ``q[1..N-1]`` (a halving line
    search each), then a pattern search (each point in turn in eight directions, the
    best of them kept, the step halving after a sweep without a gain).  The start is
    scored the same way, so the result is never below it; with ``start_power_w`` (the
    breaking-point plan's powers) a start slot keeps those where they meet the
    path-averaged minimums and give more, so the result is not below that plan's path
    total either.
    """
    assert problem.kinematics is not None
    search = _CurveSearch(problem, spline, energy_cap_j, start_power_w)
    start_total = search.value
    search.gradient_stage()
    search.pattern_stage()
    return KinematicPath(
        search.best, search.power, search.rates, start_total, search.fits, search.accepted
    )


def _energy_j(problem: Problem, pos: FloatArray, vel: FloatArray) -> float:
    """The propulsion energy along the slots' samples (the result's ``propulsion_energy_j``)."""
    power = path_propulsion_power_w(SlotSamples(pos, vel), problem.propulsion)
    return float(power.sum() * problem.slot_duration_s)


__all__ = [
    "KinematicPath",
    "chord_samples",
    "kinematic_path_search",
    "path_power",
    "path_search",
    "slot_path",
]
