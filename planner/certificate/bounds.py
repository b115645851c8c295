r"""Certified bounds and infeasibility diagnosis, from the per-slot branch and bound.

Upper bound (reported by the ``global`` method)
    :math:`\sum_n \max_{q \in \mathcal{R}_n} R_n(q)` with the reachable lens
    :math:`\mathcal{R}_n = \{q : \lVert q - q[0] \rVert \le n S_{\max},\;
    \lVert q - q[N] \rVert \le (N-n) S_{\max}\}`: every feasible trajectory
    visits :math:`\mathcal{R}_n` at slot n, and the exact power gives
    :math:`R_n`, so no plan can beat the sum.
Diagnosis
    A slot whose lens holds no position where the least power meeting every
    minimum rate is within the budget makes the problem infeasible; the groups
    named are those the budget no longer covers when the minimum powers are
    handed out in SIC order at the most favourable reachable position.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from planner.certificate.bnb import Disks, Trees, maximise
from planner.errors import Infeasible, SlotInfeasibility
from planner.lattice.grid import search_box
from planner.lattice.search import lattice_search
from planner.model import normalised_gains
from planner.power import groups_short_of_power, max_common_rate, min_total_power, slot_scorer
from planner.problem import Problem

if TYPE_CHECKING:  # the airspace stack (shapely, scipy) loads with an airspace only (issue 22)
    from planner.airspace.zones import AirspaceGeometry


def _range(problem: Problem) -> tuple[float, float] | None:
    """Issue 12: the altitude range the bounds must cover (None: the one altitude)."""
    spec = problem.altitude_range
    return None if spec is None else (spec.min_m, spec.max_m)


def _lens_problems(problem: Problem) -> tuple[Trees, Disks]:
    n, step = problem.slots, problem.max_step_m
    slot = np.arange(1, n + 1)
    box = search_box(problem)
    if problem.users_fixed:
        trees = Trees(
            problem.users_m[:1],
            problem.present[:1],
            box[None],
            problem.altitude_m,
            problem.gamma0,
            channel=problem.channel_model,
            altitude_range_m=_range(problem),
        )
        tree = np.zeros(n, dtype=np.intp)
    else:
        trees = Trees(
            problem.users_m,
            problem.present,
            np.repeat(box[None], n, 0),
            problem.altitude_m,
            problem.gamma0,
            channel=problem.channel_model,
            altitude_range_m=_range(problem),
        )
        tree = np.arange(n)
    centres = np.stack(
        [np.broadcast_to(problem.start_m, (n, 2)), np.broadcast_to(problem.end_m, (n, 2))], axis=1
    )
    # A hair of slack so that a lens reduced to a point (start and end N*S_max apart) is not empty.
    radii = np.stack([slot * step, (n - slot) * step], axis=1) * (1 + 1e-12) + 1e-9
    return trees, Disks(tree=tree, centres=centres, radii=radii)


def _allowed(problem: Problem) -> AirspaceGeometry | None:
    """Issue 9: the diagnosis searches only the allowed airspace (the upper bound of
    ``global`` does not: the bound without zones is valid and cheaper)."""
    if problem.airspace is None:
        return None
    from planner.airspace.zones import geometry  # the airspace stack loads lazily (issue 22)

    return geometry(problem.airspace, problem.max_step_m)


def upper_bound(problem: Problem) -> float:
    """Certified upper bound of the optimal total rate (bit/s/Hz), see module docstring."""
    trees, disks = _lens_problems(problem)
    rates, budget = problem.min_rate_bps_hz, problem.max_power_w
    result = maximise(
        trees,
        disks,
        slot_scorer(rates, budget),
        rel_gap=1e-4,
        # Issue 12: with an altitude range the relaxation (each group at its own best
        # altitude) leaves a gap no depth closes; fewer levels cost little in the bound.
        max_depth=30 if problem.altitude_range is None else 12,
        max_cells=2048,
    )
    return float(result.upper.sum())


def diagnose(problem: Problem) -> Infeasible:
    """Explain why no feasible plan exists (returns the exception to raise)."""
    trees, disks = _lens_problems(problem)
    budget = problem.max_power_w
    rates = problem.min_rate_bps_hz
    margin = maximise(
        trees,
        disks,
        lambda a: budget - min_total_power(a, rates),
        rel_gap=1e-6,
        max_depth=30,
        airspace=_allowed(problem),
    )
    slots: list[SlotInfeasibility] = []
    for k in np.flatnonzero(margin.upper < 0.0):
        point = margin.point_m[k]
        if not np.all(np.isfinite(point)):
            point = problem.end_m if k == problem.slots - 1 else disks.centres[k, 0]
        gains = normalised_gains(
            point,
            problem.users_m[k],
            problem.present[k],
            problem.altitude_m,
            problem.gamma0,
            problem.channel_model,
        )
        short = groups_short_of_power(gains, rates, budget)
        names = tuple(name for name, s in zip(problem.group_names, short, strict=True) if s)
        slots.append(
            SlotInfeasibility(
                slot=int(k) + 1, groups=names, required_power_w=float(min_total_power(gains, rates))
            )
        )
    common = largest_common_rate(problem)
    if slots:
        return Infeasible(slots=slots, max_common_min_rate_bps_hz=common)
    return Infeasible(
        slots=[],
        max_common_min_rate_bps_hz=common,
        detail=(
            "every slot can meet the minimum rates somewhere within reach, but no trajectory "
            "found within the speed limit links such positions"
        ),
    )


def largest_common_rate(problem: Problem, bisections: int = 12) -> float:
    """Largest rate that, required of every group in every slot, admits a trajectory.

    Per slot the branch and bound gives the best reachable common rate; their
    minimum is an upper bound, confirmed (or lowered by bisection) with the
    lattice search, so the value returned is one for which a plan was found.
    """
    trees, disks = _lens_problems(problem)
    budget = problem.max_power_w
    best = maximise(
        trees,
        disks,
        lambda a: max_common_rate(a, budget, 40),
        rel_gap=1e-6,
        max_depth=30,
        airspace=_allowed(problem),
    )
    hi = float(np.min(best.value))
    if not np.isfinite(hi) or hi <= 0.0:
        return 0.0

    def feasible(rate: float) -> bool:
        trial = replace(problem, min_rate_bps_hz=np.full(problem.n_groups, rate))
        return lattice_search(trial) is not None

    if feasible(hi):
        return hi
    lo = 0.0
    for _ in range(bisections):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if feasible(mid) else (lo, mid)
    return lo
