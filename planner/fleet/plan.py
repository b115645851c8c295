r"""Issue 25: planning a fleet, :func:`plan_fleet`, and the request dispatch, :func:`plan_request`.

``global`` composes the single-UAV planner:

1. bounds per UAV and group subset (:func:`planner.fleet.association.subset_bounds`,
   closed form) and the association search over them, every UAV scored on its subset by
   the lattice dynamic programme (:func:`planner.lattice.search.lattice_search`), cached
   per UAV and subset;
2. every UAV's path and power from the single-UAV ``global`` planner
   (:func:`planner.plan.plan`) on the sub-problem of its groups (the airspace, energy
   budget and channel of the request apply to each), for the :data:`KEEP` best-scored
   associations; the best total (orthogonal: the sum of the UAVs' totals; shared: the
   fleet's rates with the shared-band power of :mod:`planner.fleet.power`) is kept;
3. the separation repair (:mod:`planner.fleet.separation`), the powers recomputed for the
   repaired paths; a plan closer than ``d`` is never returned: when no kept association can
   be repaired, :class:`~planner.errors.Infeasible` names the pair and the slot.

The bound (``upper_bound_bps_hz``) is :math:`\max_a \sum_k b_k(S_k(a))` over every
association a, with :math:`b_k(S)` the smaller of the closed-form subset bound and the
single-UAV planner's certified bound where it ran on (k, S): with orthogonal bands the
fleet's total for any association is the sum of the UAVs' totals on their subsets, each
at most :math:`b_k`; separation only constrains further; a shared band only lowers the
rates.  With ``reassociate`` the per-slot subset bounds are maximised slot by slot instead
(the plan itself keeps one association for every slot).
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from planner.energy import flight_energy
from planner.errors import Infeasible, InvalidProblem, PlannerError
from planner.evaluation import evaluate, straight_line, trajectory_gains
from planner.fleet._prioritised import Uav, forced_conflict, prioritised
from planner.fleet.association import (
    ENUMERATION_LIMIT,
    Candidate,
    best_sum,
    search,
    subset_bounds,
)
from planner.fleet.evaluate import (
    chord_min_distances,
    chord_samples,
    fleet_rates,
    mixed_min_distances,
)
from planner.fleet.power import fleet_power, full_power_shared
from planner.fleet.problem import FleetProblem, fleet_from_request
from planner.fleet.result import FleetResult, FleetUav
from planner.fleet.separation import Violation, closest_violation, repair, retimed
from planner.lattice.search import lattice_search
from planner.model import FloatArray, IntArray
from planner.plan import PlanResult, plan
from planner.plan import plan_request as plan_single_request
from planner.problem import Problem

#: How many of the best-scored associations get the full single-UAV plans.
KEEP = 3
#: The time shifts the separation repair tries (fractions of the horizon; > 0 waits at the
#: start, < 0 at the end), after the pushes alone fail.
RETIME_DELAYS_SLOTS = (0.1, -0.1, 0.2, -0.2)


def sub_problem(problem: Problem, mask: int) -> Problem:
    """UAV ``problem`` restricted to the groups of bit mask ``mask`` (group g is bit g)."""
    idx = [g for g in range(problem.n_groups) if mask >> g & 1]
    return replace(
        problem,
        users_m=problem.users_m[:, idx],
        present=problem.present[:, idx],
        group_names=tuple(problem.group_names[g] for g in idx),
        min_rate_bps_hz=problem.min_rate_bps_hz[idx],
        user_names=tuple(problem.user_names[g] for g in idx) if problem.user_names else (),
    )


class _Subplans:
    """Scores and plans per UAV and group subset, each computed once."""

    def __init__(self, fp: FleetProblem) -> None:
        self.fp = fp
        self.scores: dict[tuple[int, int], float] = {}
        self.plans: dict[tuple[int, int], PlanResult | None] = {}
        self.idle: dict[int, FloatArray] = {}
        self.lattice: dict[tuple[int, int], FloatArray | None] = {}
        self.shared_values: dict[tuple[int, ...], float] = {}

    def score(self, k: int, mask: int) -> float:
        key = (k, mask)
        if key not in self.scores:
            self.scores[key] = self._score(k, mask)
        return self.scores[key]

    def _score(self, k: int, mask: int) -> float:
        if mask == 0:
            if self.fp.uavs[k].kinematics is not None:
                # an idle UAV's kinematic trajectory is not built yet: every UAV serves
                self.lattice[(k, mask)] = None
                return -np.inf
            self.lattice[(k, mask)] = self.idle_path(k)
            return 0.0
        sub = sub_problem(self.fp.uavs[k], mask)
        path = lattice_search(sub)
        found = None if path is None else evaluate(sub, path)
        if found is None or not found.feasible:
            self.lattice[(k, mask)] = None
            return -np.inf
        self.lattice[(k, mask)] = path
        return found.total_rate_bps_hz

    def lattice_path(self, k: int, mask: int) -> FloatArray | None:
        """The lattice path :meth:`score` found for (k, mask) (None: none feasible)."""
        self.score(k, mask)
        return self.lattice[(k, mask)]

    def plan(self, k: int, mask: int) -> PlanResult | None:
        key = (k, mask)
        if key not in self.plans:
            try:
                self.plans[key] = None if mask == 0 else plan(sub_problem(self.fp.uavs[k], mask))
            except Infeasible:
                self.plans[key] = None
        return self.plans[key]

    def idle_path(self, k: int) -> FloatArray:
        """A UAV with no group flies the straight line (with an airspace: the fewest-slot
        allowed path of the single-UAV planner)."""
        if k not in self.idle:
            problem = self.fp.uavs[k]
            q = straight_line(problem)
            if problem.airspace is not None and not _allowed(problem, q):
                from planner.plan import _airspace_path

                path = _airspace_path(problem)
                if path is None:
                    raise Infeasible(
                        [], 0.0, f"UAV {self.fp.names[k]!r} serves no group and finds no path"
                    )
                q = path
            self.idle[k] = q
        return self.idle[k]


def _allowed(problem: Problem, q: FloatArray) -> bool:
    if problem.airspace is None:
        return True
    from planner.airspace.zones import geometry

    return bool(geometry(problem.airspace, problem.max_step_m).path_allowed(q))


def _masks(assoc: tuple[int, ...], n_uavs: int) -> list[int]:
    return [sum(1 << g for g, k in enumerate(assoc) if k == u) for u in range(n_uavs)]


def _refuse(fp: FleetProblem) -> None:
    for p in fp.uavs:
        if p.rate_model != "breaking_points":
            raise InvalidProblem(
                "solver.rate_model", "path is not built yet for fleets (breaking_points only)"
            )


def _bound(
    fp: FleetProblem, slot_bounds: FloatArray, subplans: _Subplans, exact: bool
) -> float | None:
    """The fleet's upper bound (module docstring); None when it is not valid."""
    if fp.reassociate:
        return float(
            sum(best_sum(slot_bounds[:, :, n], fp.n_uavs, fp.n_groups) for n in range(fp.slots))
        )
    table = slot_bounds.sum(axis=-1)
    for (k, mask), result in subplans.plans.items():
        if result is not None and result.upper_bound_bps_hz is not None:
            table[k, mask] = min(table[k, mask], result.upper_bound_bps_hz)
    if fp.association is not None:
        masks = _masks(fp.association, fp.n_uavs)
        return float(sum(table[k, m] for k, m in enumerate(masks)))
    del exact  # best_sum is valid either way (looser past the enumeration limit)
    return best_sum(table, fp.n_uavs, fp.n_groups)


def _paths(
    fp: FleetProblem, subplans: _Subplans, cand: Candidate
) -> tuple[FloatArray, list[PlanResult | None]] | None:
    """Every UAV's planned path for an association (None: one of the subsets is infeasible)."""
    masks = _masks(cand.association, fp.n_uavs)
    results = [subplans.plan(k, m) for k, m in enumerate(masks)]
    paths = []
    for k, (mask, result) in enumerate(zip(masks, results, strict=True)):
        if mask and result is None:
            return None
        paths.append(subplans.idle_path(k) if result is None else result.breaking_points_m)
    return np.stack(paths), results


def _evaluate(
    fp: FleetProblem, q: FloatArray, assoc: IntArray, *, quick: bool = False
) -> tuple[FloatArray, FloatArray] | None:
    """``(power, rates)`` for paths and association, None when a minimum rate fails.

    ``quick`` (ranking candidates): a shared band's powers by the full-power allocation
    alone, not the SCA (which runs on the plan that is returned)."""
    if quick and fp.bands == "shared":
        power, feasible = full_power_shared(fp, q, np.asarray(assoc, dtype=np.intp))
    else:
        power, feasible = fleet_power(fp, q, assoc)
    if not feasible.all():
        return None
    return power, fleet_rates(fp, q, assoc, power)


def _global(fp: FleetProblem, notes: list[str]) -> FleetResult:
    """``global`` (module docstring); the result without its solve time."""
    _refuse_forced(fp)
    slot_bounds = subset_bounds(fp)
    subplans = _Subplans(fp)
    candidates, exact = search(fp, slot_bounds.sum(axis=-1), subplans.score, KEEP)
    if fp.association is not None:
        notes.append("association fixed by the request")
    elif exact:
        notes.append(
            f"association: all {fp.n_uavs**fp.n_groups} associations searched in the order of "
            "their bound sums, scored by every UAV's lattice dynamic programme on its groups "
            "(exact for those scores)"
        )
    else:
        notes.append(
            f"association: {fp.n_uavs}^{fp.n_groups} > {ENUMERATION_LIMIT} associations: one "
            "greedy association (each group to the UAV of best single-group bound): not exact"
        )
    if fp.reassociate:
        notes.append("reassociate: the plan keeps one association in every slot (global)")
    if fp.bands == "shared" and fp.association is None:
        # A shared band can be better served by fewer UAVs (no interference): each UAV
        # serving every group is a candidate too.
        candidates += _single_servers(fp, subplans, candidates)
    ranked = sorted(candidates, key=lambda c: -_pre_value(fp, subplans, c))
    d = fp.min_separation_m
    worst: Violation | None = None
    steps = np.array([p.max_step_m for p in fp.uavs])
    bound = None
    # Every candidate with the local repair first (today's plans), then, only when none
    # is repaired, every candidate again with the complete fallback.
    tries = [(False, cand) for cand in ranked]
    if not _kinematic(fp):
        # The fallback's candidates also include one UAV serving every group: the others
        # serve nobody and may wait or detour freely.
        extra = [] if fp.association is not None else _single_servers(fp, subplans, ranked)
        tries += [(True, cand) for cand in ranked]
        tries += [(False, cand) for cand in extra] + [(True, cand) for cand in extra]
    for complete, cand in tries:
        found = _paths(fp, subplans, cand)
        if found is None:
            continue
        q, results = found
        assoc = _assoc(fp, cand)
        evaluated = _evaluate(fp, q, assoc, quick=True)
        total = -np.inf if evaluated is None else float(evaluated[1].sum())
        if _kinematic(fp):
            violation = _sampled_violation(fp, q, results)
            if violation is not None:
                worst = worst or violation
                continue
            evaluated = _evaluate(fp, q, assoc)
            fixed = None if evaluated is None else (q, *evaluated)
        else:
            masks = _masks(cand.association, fp.n_uavs)
            fixed = (
                _prioritised_repair(fp, q, assoc, masks)
                if complete
                else _repaired(fp, q, assoc, steps, masks)
            )
        if fixed is None:
            worst = worst or closest_violation(q, d)
            continue
        repaired, power, rates = fixed
        moved = not np.array_equal(repaired, q)
        if complete:
            notes.append(
                "separation: the local repair kept no candidate apart; prioritised "
                "re-planning did (each UAV in turn around the paths fixed before it)"
            )
        if moved:
            notes.append(
                f"separation repair moved the paths: total {total:.6g} -> "
                f"{float(rates.sum()):.6g} bit/s/Hz"
            )
        converged = all(r is None or r.status == "converged" for r in results)
        history = [_pre_value(fp, subplans, cand), total] + ([float(rates.sum())] if moved else [])
        bound = _checked_bound(
            fp, repaired, assoc, float(rates.sum()), _bound(fp, slot_bounds, subplans, exact), notes
        )
        result = _result(fp, repaired, assoc, power, rates, bound, notes, results)
        return replace(
            result, status="converged" if converged else "iteration_limit", iterations=history
        )
    if worst is None:
        raise Infeasible(
            [],
            0.0,
            "no association of the groups to the UAVs lets every UAV meet the minimum rates "
            "of its groups (each UAV planned alone on its groups)",
        )
    raise Infeasible(
        [],
        0.0,
        f"UAVs {fp.names[worst.first]!r} and {fp.names[worst.second]!r} come "
        f"{worst.distance_m:.6g} m close in slot {worst.slot} (min_separation_m {d:g}); "
        + (
            "no repair is built for kinematic trajectories (every association planned "
            "came closer)"
            if _kinematic(fp)
            else "neither the local separation repair (pushes, time shifts) nor prioritised "
            "re-planning (each UAV in turn around the paths fixed before it, on a lattice of "
            "its reachable set, every priority order tried) found paths that keep it, the "
            "airspace and every minimum rate; " + _why_apart(fp, worst)
        ),
    )


def _why_apart(fp: FleetProblem, worst: Violation) -> str:
    """Why the pair stays close: whether separated paths exist at all when the minimum
    rates are ignored (prioritised planning from the straight lines), and the pair's spare
    path (``N S_max`` less the start-to-end distance)."""
    lines = [Uav(p, None, straight_line(p)) for p in fp.uavs]

    def clear(q: FloatArray) -> bool:
        return all(_allowed(p, q[k]) for k, p in enumerate(fp.uavs))

    allowed = prioritised(lines, fp.min_separation_m, clear)
    if allowed is None:  # the local repair of the straight lines, every UAV giving way in turn
        q = np.stack([u.path_m for u in lines])
        steps = np.array([p.max_step_m for p in fp.uavs])
        for weights in [np.ones(fp.n_uavs), *np.eye(fp.n_uavs)]:
            allowed = repair(q, steps, fp.min_separation_m, weights)
            if allowed is not None and clear(allowed):
                break
            allowed = None
    spare = []
    for k in (worst.first, worst.second):
        p = fp.uavs[k]
        length = p.slots * p.max_step_m - float(np.linalg.norm(p.end_m - p.start_m))
        spare.append(f"{fp.names[k]!r} {length:.3g} m")
    if allowed is not None:
        return (
            "separated paths exist when the minimum rates are ignored, so the minimum rates "
            "(with the UAVs' own paths kept near their groups) are what cannot hold together"
        )
    return (
        "no separated paths were found even ignoring the minimum rates: each UAV may fly "
        f"only so much beyond its straight line (spare path: {', '.join(spare)}) to wait or "
        "detour"
    )


def _single_servers(
    fp: FleetProblem, subplans: _Subplans, candidates: list[Candidate]
) -> list[Candidate]:
    """Each UAV serving every group alone, where it can and where ``candidates`` lack it."""
    out = []
    for k in range(fp.n_uavs):
        one = tuple([k] * fp.n_groups)
        if all(c.association != one for c in candidates):
            score = subplans.score(k, (1 << fp.n_groups) - 1)
            if np.isfinite(score):
                out.append(Candidate(one, score, float("inf")))
    return out


def _refuse_forced(fp: FleetProblem) -> None:
    """Infeasible when the ends force a conflict (:func:`forced_conflict`): a pair that no
    speed-limited flight between its starts and ends can keep ``d`` apart."""
    forced = forced_conflict(fp.uavs, fp.min_separation_m)
    if forced is not None:
        i, j, t = forced
        raise Infeasible(
            [],
            0.0,
            f"UAVs {fp.names[i]!r} and {fp.names[j]!r} cannot keep min_separation_m "
            f"{fp.min_separation_m:g}: their starts, ends and speeds force it; at t = {t:.6g} s "
            "every point either can reach (from its start, still reaching its end in time) "
            "is closer than that to every point the other can reach",
        )


def _repaired(
    fp: FleetProblem, q: FloatArray, assoc: IntArray, steps: FloatArray, masks: list[int]
) -> tuple[FloatArray, FloatArray, FloatArray] | None:
    """The separation repair, giving way in turn: the UAVs that serve nobody first, then
    all alike, then each UAV alone; the first repair that keeps the airspace and every
    minimum rate, with its powers and rates (None: none does)."""
    if closest_violation(q, fp.min_separation_m) is None:
        evaluated = _evaluate(fp, q, assoc)
        return None if evaluated is None else (q, *evaluated)
    idle = np.array([m == 0 for m in masks], dtype=np.float64)
    tries = ([idle] if idle.any() else []) + [np.ones(fp.n_uavs)]
    tries += [np.eye(fp.n_uavs)[k] for k in range(fp.n_uavs) if masks[k]]
    starts = [(q, weights) for weights in tries]
    # Then time shifts: a UAV waits at its start (or at its end) and flies its path faster,
    # so that it passes the crossing before or after the other; the pushes finish the job.
    for k in sorted(range(fp.n_uavs), key=lambda k: masks[k] != 0):
        for delay in RETIME_DELAYS_SLOTS:
            shifted = retimed(q[k], float(steps[k]), delay * fp.slots)
            if shifted is not None:
                moved = q.copy()
                moved[k] = shifted
                starts.append((moved, np.eye(fp.n_uavs)[k]))
    for start, weights in starts:
        repaired = repair(start, steps, fp.min_separation_m, weights)
        if repaired is None or not all(_allowed(p, repaired[k]) for k, p in enumerate(fp.uavs)):
            continue
        evaluated = _evaluate(fp, repaired, assoc)
        if evaluated is not None:
            return (repaired, *evaluated)
    return None


def _prioritised_repair(
    fp: FleetProblem, q: FloatArray, assoc: IntArray, masks: list[int]
) -> tuple[FloatArray, FloatArray, FloatArray] | None:
    """The complete fallback of the repair: prioritised planning on each UAV's reachable
    lattice (:mod:`planner.fleet._prioritised`), the first order whose paths keep the
    airspace and every minimum rate."""
    if closest_violation(q, fp.min_separation_m) is None:
        return None  # apart already: the local pass judged these paths
    found: list[tuple[FloatArray, FloatArray]] = []
    judged: set[bytes] = set()

    def accept(paths: FloatArray) -> bool:
        key = paths.tobytes()
        if key in judged:
            return False
        judged.add(key)
        if not all(_allowed(p, paths[k]) for k, p in enumerate(fp.uavs)):
            return False
        evaluated = _evaluate(fp, paths, assoc)
        if evaluated is not None:
            found.append(evaluated)
        return evaluated is not None

    uavs = [
        Uav(p, sub_problem(p, m) if m else None, q[k])
        for k, (p, m) in enumerate(zip(fp.uavs, masks, strict=True))
    ]
    paths = prioritised(uavs, fp.min_separation_m, accept)
    return None if paths is None else (paths, *found[-1])


def _checked_bound(
    fp: FleetProblem,
    q: FloatArray,
    assoc: IntArray,
    total: float,
    bound: float | None,
    notes: list[str],
) -> float | None:
    """The bound, or None (with a note) where it does not cover the plan: the model's SIC
    order is strict, so two groups of one UAV with exactly equal gains do not interfere,
    and their rates exceed the closed form's (which both bounds build on)."""
    for k, problem in enumerate(fp.uavs):
        gains = np.where(assoc == k, trajectory_gains(problem, q[k]), 0.0)
        for row in gains:
            served = row[row > 0.0]
            if len(np.unique(served)) < len(served):
                notes.append(
                    f"no bound: UAV {fp.names[k]!r} serves groups of exactly equal gain in a "
                    "slot (no SIC between them in the model), which the closed-form bounds "
                    "do not cover"
                )
                return None
    if bound is not None and bound < total:
        notes.append(
            f"no bound: the bound {bound:.9g} is below the plan's total {total:.9g} (the "
            "single-UAV certificate's rounding)"
        )
        return None
    return bound


def _kinematic(fp: FleetProblem) -> bool:
    """Some UAV has kinematics (issue 21): separation on the sampled trajectories."""
    return any(p.kinematics is not None for p in fp.uavs)


def _min_distances(fp: FleetProblem, q: FloatArray, samples: list[FloatArray | None]) -> FloatArray:
    """Every pair's least distance: on the chords when neither has kinematics, else on the
    sampled trajectories (a UAV without kinematics sampled along its chords)."""
    from planner.kinematics.spline import samples_per_slot

    return mixed_min_distances(q, samples, samples_per_slot(fp.uavs[0].slot_duration_s))


def _sampled_violation(
    fp: FleetProblem, q: FloatArray, plans: list[PlanResult | None]
) -> Violation | None:
    """Kinematics: the closest pair (sampled trajectories, chords between UAVs without
    kinematics) when closer than d (no repair: moving a point would undo the kinematic
    fit), else None."""
    samples: list[FloatArray | None] = []
    for problem, result in zip(fp.uavs, plans, strict=True):
        if problem.kinematics is None:
            samples.append(None)
        elif result is None or result.kinematic is None:
            return Violation(0, 1, 0, 0.0)  # an idle kinematic UAV has no trajectory yet
        else:
            samples.append(result.kinematic.trajectory.position_m)
    dist = _min_distances(fp, q, samples)
    k, j = np.unravel_index(int(np.argmin(dist)), dist.shape)
    if dist[k, j] >= fp.min_separation_m * (1.0 - 1e-9):
        return None
    if samples[k] is None and samples[j] is None:
        violation = closest_violation(q[[k, j]], fp.min_separation_m)
        slot = fp.slots if violation is None else violation.slot
    else:
        from planner.kinematics.spline import samples_per_slot

        per_slot = samples_per_slot(fp.uavs[0].slot_duration_s)
        pk, pj = (_samples_of(q[i], samples[i], per_slot) for i in (k, j))
        slot = 1 + int(np.argmin(np.linalg.norm(pk - pj, axis=-1))) // per_slot
    return Violation(int(min(k, j)), int(max(k, j)), min(slot, fp.slots), float(dist[k, j]))


def _samples_of(q: FloatArray, samples: FloatArray | None, per_slot: int) -> FloatArray:
    return chord_samples(q, per_slot) if samples is None else samples


def _assoc(fp: FleetProblem, cand: Candidate) -> IntArray:
    return np.array(
        np.broadcast_to(np.array(cand.association, dtype=np.intp), (fp.slots, fp.n_groups))
    )


def _pre_value(fp: FleetProblem, subplans: _Subplans, cand: Candidate) -> float:
    """A candidate's value before the full plans: orthogonal, its score (the sum of the
    lattice values); shared, the fleet's shared-band total on the lattice paths."""
    if fp.bands != "shared":
        return cand.score
    key = cand.association
    if key not in subplans.shared_values:
        masks = _masks(cand.association, fp.n_uavs)
        paths = [subplans.lattice_path(k, m) for k, m in enumerate(masks)]
        value = -np.inf
        if all(p is not None for p in paths):
            q = np.stack([p for p in paths if p is not None])
            evaluated = _evaluate(fp, q, _assoc(fp, cand), quick=True)
            value = -np.inf if evaluated is None else float(evaluated[1].sum())
        subplans.shared_values[key] = value
    return subplans.shared_values[key]


def _result(
    fp: FleetProblem,
    q: FloatArray,
    assoc: IntArray,
    power: FloatArray,
    rates: FloatArray,
    bound: float | None,
    notes: list[str],
    plans: list[PlanResult | None],
) -> FleetResult:
    uavs = []
    for k, (name, problem) in enumerate(zip(fp.names, fp.uavs, strict=True)):
        served = assoc == k
        flight = flight_energy(problem.propulsion, q[k], problem.slot_duration_s)
        kin = None if plans[k] is None else plans[k].kinematic  # type: ignore[union-attr]
        uavs.append(
            FleetUav(
                name=name,
                breaking_points_m=q[k],
                power_w=np.where(served, power[k], 0.0),
                rates_bps_hz=np.where(served, rates, 0.0),
                altitude_m=problem.altitude_m,
                propulsion_energy_j=flight.energy_j
                if kin is None
                else float(plans[k].propulsion_energy_j),  # type: ignore[union-attr]
                propulsion_power_w=flight.power_w
                if kin is None
                else plans[k].propulsion_power_w,  # type: ignore[union-attr]
                velocities_mps=None if kin is None else kin.velocities_mps,
                trajectory=None if kin is None else kin.trajectory,
            )
        )
    if _kinematic(fp):  # issue 21's trajectories: separation on their samples
        samples = [None if u.trajectory is None else u.trajectory.position_m for u in uavs]
        separation = float(_min_distances(fp, q, samples).min())
    else:
        separation = float(chord_min_distances(q).min())
    if separation < fp.min_separation_m * (1.0 - 1e-9):
        raise PlannerError("internal: a fleet plan closer than min_separation_m")
    return FleetResult(
        method=fp.method,
        status="converged",
        group_names=fp.group_names,
        slot_duration_s=fp.uavs[0].slot_duration_s,
        uavs=tuple(uavs),
        association=np.array(assoc, dtype=np.intp),
        rates_bps_hz=rates,
        min_separation_m=separation,
        upper_bound_bps_hz=bound,
        fleet=fp.options_dict(),
        iterations=[],
        solve_time_s=0.0,
        notes=notes,
    )


def plan_fleet(fp: FleetProblem) -> FleetResult:
    """Plan a fleet with ``fp.method`` (``global``; ``asm`` is fleet-asm's).

    Raises
    ------
    InvalidProblem
        for what fleets do not support yet (``rate_model: path``, altitude ranges; with
        ``asm`` an energy budget on a kinematic UAV).
    Infeasible
        when no association meets every minimum rate, when the ends force a conflict, or
        when no repair keeps ``d``.
    """
    _refuse(fp)
    started = time.perf_counter()
    notes: list[str] = []
    if fp.method == "asm":
        _refuse_forced(fp)
        try:
            entry = getattr(importlib.import_module("planner.fleet.asm"), "plan_asm", None)
        except ModuleNotFoundError:
            entry = None
        if entry is None:
            raise InvalidProblem("solver.method", "asm is not built yet for fleets (use global)")
        asm_result: FleetResult = entry(fp)
        return asm_result
    result = _global(fp, notes)
    return replace(result, solve_time_s=time.perf_counter() - started)


def plan_request(request: Mapping[str, Any]) -> dict[str, Any]:
    """Validate a request, plan it, and return the result dictionary: a fleet of two or
    more UAVs by :func:`plan_fleet`, anything else by :func:`planner.plan.plan_request`."""
    fp = fleet_from_request(request)
    if fp is None:
        return plan_single_request(request)
    return plan_fleet(fp).to_dict()


__all__ = ["plan_fleet", "plan_request", "sub_problem"]
