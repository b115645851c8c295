r"""Issue 25: which UAV serves which group: bounds per UAV and group subset, and the search.

A subset :math:`S` of the G groups is a bit mask (group g is bit g).  For UAV k and subset
S, :func:`subset_bounds` gives a closed-form upper bound of the best total UAV k can give
S alone, in every slot:

.. math:: \bar V_{k,S}[n] = V_S(\bar a_{k}[n]),\qquad
          \bar a_{k,g}[n] = \frac{\gamma_0}{H_k^2 + D_{k,g}[n]^2},

with :math:`V_S` the exact slot value of :mod:`planner.power` (non-decreasing in every
gain) and :math:`D_{k,g}[n]` a lower bound of group g's worst-user distance from *any*
point UAV k can be at in slot n: the larger of half the group's diameter (no point is
nearer than that to both of its farthest users) and the distance of each user from the
lens :math:`\{q: \lVert q - q_0\rVert \le n S_{\max}, \lVert q - q_N\rVert \le (N-n)
S_{\max}\}` of reachable points.  Airspace, energy and kinematics only shrink what is
reachable, so the bound stays valid with them.  With orthogonal bands the fleet's total
is the sum of the UAVs' totals over their own subsets, so for every association the sum
of these bounds (or of the single-UAV planner's certified bounds, where it ran) bounds
it; with a shared band every rate is at most its orthogonal value (interference only
lowers a SINR), so the same bound holds.

The search (:func:`search`) enumerates every association (K^G of them, up to
:data:`ENUMERATION_LIMIT`) in the order of their bound sums and scores each by the
lattice dynamic programme's value of every UAV over its subset (cached per UAV and
subset), stopping when the next bound sum is below the best score: exact with respect to
those scores.  Past the limit, a greedy association (each group to the UAV with the best
single-group bound) is the only candidate: not exact.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from planner.model import BoolArray, FloatArray, IntArray
from planner.power import optimal_power

if TYPE_CHECKING:
    from planner.fleet.problem import FleetProblem
    from planner.problem import Problem

#: Most associations (K^G) enumerated exactly.
ENUMERATION_LIMIT = 200_000
#: Most (UAV, subset) scores the search computes before it stops (then not exact).
MAX_SCORES = 4_096


def _lens_distance(
    points: FloatArray, c0: FloatArray, r0: FloatArray, c1: FloatArray, r1: FloatArray
) -> FloatArray:
    """Distance of ``points`` (N, ..., 2) from the intersection of the disks (c0, r0[n]) and
    (c1, r1[n]) (0 inside it); the disks always intersect (the end is reachable)."""
    shape = (len(r0),) + (1,) * (points.ndim - 2)
    r0 = r0.reshape(shape)
    r1 = r1.reshape(shape)

    def in_disk(p: FloatArray, c: FloatArray, r: FloatArray) -> BoolArray:
        return np.asarray(np.linalg.norm(p - c, axis=-1) <= r * (1.0 + 1e-12) + 1e-9)

    def project(p: FloatArray, c: FloatArray, r: FloatArray) -> FloatArray:
        v = p - c
        norm = np.linalg.norm(v, axis=-1, keepdims=True)
        unit = np.where(norm > 0.0, v / np.where(norm > 0.0, norm, 1.0), 0.0)
        return np.asarray(c + unit * r[..., None])

    inside = in_disk(points, c0, r0) & in_disk(points, c1, r1)
    best = np.full(points.shape[:-1], np.inf)
    for c, r, oc, orr in ((c0, r0, c1, r1), (c1, r1, c0, r0)):
        proj = project(points, c, r)
        ok = in_disk(proj, oc, orr)
        best = np.where(ok, np.minimum(best, np.linalg.norm(points - proj, axis=-1)), best)
    # the corners of the lens: the circles' intersection points
    base = c1 - c0
    dist = float(np.linalg.norm(base))
    if dist > 0.0:
        along = (dist**2 + r0**2 - r1**2) / (2.0 * dist)
        half = np.sqrt(np.maximum(r0**2 - along**2, 0.0))
        unit = base / dist
        normal = np.array([-unit[1], unit[0]])
        for sign in (1.0, -1.0):
            corner = c0 + along[..., None] * unit + sign * half[..., None] * normal
            best = np.minimum(best, np.linalg.norm(points - corner, axis=-1))
    return np.where(inside, 0.0, best)


def gain_caps(problem: Problem) -> FloatArray:
    """``(N, G)``: upper bounds of every group's gain from any reachable point (docstring)."""
    n = np.arange(1, problem.slots + 1, dtype=np.float64)
    users = problem.users_m  # (N, G, U, 2)
    reach = _lens_distance(
        users,
        problem.start_m,
        n * problem.max_step_m,
        problem.end_m,
        (problem.slots - n) * problem.max_step_m,
    )  # (N, G, U)
    diff = users[:, :, :, None, :] - users[:, :, None, :, :]
    diameter = np.sqrt(np.einsum("...i,...i->...", diff, diff)).max(axis=(-1, -2))
    least = np.maximum(reach.max(axis=-1), 0.5 * diameter)
    gains = problem.channel_model.gains(
        problem.gamma0, problem.altitude_m, problem.altitude_m**2 + least**2
    )
    return np.where(problem.present, gains, 0.0)


def subset_masks(n_groups: int) -> IntArray:
    """``(2^G, G)`` booleans: row S has group g iff bit g of S is set."""
    s = np.arange(1 << n_groups)[:, None]
    return np.asarray((s >> np.arange(n_groups)[None, :]) & 1, dtype=bool)


def subset_bounds(fp: FleetProblem) -> FloatArray:
    """``(K, 2^G, N)``: :math:`\\bar V_{k,S}[n]` (``-inf``: S cannot be served by k there)."""
    masks = subset_masks(fp.n_groups)
    out = np.empty((fp.n_uavs, len(masks), fp.slots))
    for k, problem in enumerate(fp.uavs):
        caps = gain_caps(problem)  # (N, G)
        gains = np.where(masks[:, None, :], caps[None], 0.0)  # (2^G, N, G)
        out[k] = optimal_power(gains, problem.min_rate_bps_hz, problem.max_power_w).value_bps_hz
    return out


def all_associations(n_uavs: int, n_groups: int) -> IntArray:
    """``(K^G, G)``: every association, group g's UAV index in column g."""
    return np.array(list(itertools.product(range(n_uavs), repeat=n_groups)), dtype=np.intp)


def association_masks(assoc: IntArray, n_uavs: int) -> IntArray:
    """``(M, K)``: the subset bit mask of every UAV under each association ``(M, G)``."""
    bits = 1 << np.arange(assoc.shape[1])
    return np.stack([((assoc == k) * bits).sum(axis=-1) for k in range(n_uavs)], axis=-1)


def best_sum(table: FloatArray, n_uavs: int, n_groups: int) -> float:
    """:math:`\\max_a \\sum_k \\mathrm{table}[k, S_k(a)]` over every association (the
    enumeration when it fits, else the looser :math:`\\sum_k \\max_S`)."""
    if n_uavs**n_groups > ENUMERATION_LIMIT:
        return float(table.max(axis=1).sum())
    masks = association_masks(all_associations(n_uavs, n_groups), n_uavs)
    return float(table[np.arange(n_uavs)[None, :], masks].sum(axis=-1).max())


@dataclass(frozen=True)
class Candidate:
    """An association (G,) with its score (the sum of the UAVs' scores) and bound sum."""

    association: tuple[int, ...]
    score: float
    bound: float


def search(
    fp: FleetProblem,
    bounds: FloatArray,
    score: Callable[[int, int], float],
    keep: int,
) -> tuple[list[Candidate], bool]:
    """The ``keep`` best-scored associations and whether the search was exact.

    ``bounds`` is ``(K, 2^G)`` (totals over the slots), ``score(k, mask)`` UAV k's score
    for a subset (``-inf``: infeasible; the caller caches it).  Associations come in the
    order of their bound sums; the search stops when the next bound sum is not above the
    ``keep``-th best score.
    """
    k_uavs, groups = fp.n_uavs, fp.n_groups
    if fp.association is not None:
        fixed = np.array([fp.association], dtype=np.intp)
        candidates, exact = fixed, True
    elif k_uavs**groups > ENUMERATION_LIMIT:
        single = bounds[:, 1 << np.arange(groups)]  # (K, G): each group alone
        candidates, exact = np.array([single.argmax(axis=0)], dtype=np.intp), False
    else:
        candidates, exact = all_associations(k_uavs, groups), True
    masks = association_masks(candidates, k_uavs)
    bound_sums = bounds[np.arange(k_uavs)[None, :], masks].sum(axis=-1)
    order = np.argsort(-bound_sums, kind="stable")
    found: list[Candidate] = []
    scored = 0
    for i in order:
        if not np.isfinite(bound_sums[i]):
            break
        if len(found) >= keep and bound_sums[i] <= found[-1].score:
            break
        if scored >= MAX_SCORES:
            exact = False
            break
        total = 0.0
        for k in range(k_uavs):
            total += score(k, int(masks[i, k]))
            if not np.isfinite(total):
                break
        scored += 1
        if not np.isfinite(total):
            continue
        found.append(Candidate(tuple(int(x) for x in candidates[i]), total, float(bound_sums[i])))
        found.sort(key=lambda c: -c.score)
        del found[keep:]
    return found, exact


__all__ = [
    "ENUMERATION_LIMIT",
    "Candidate",
    "all_associations",
    "association_masks",
    "best_sum",
    "gain_caps",
    "search",
    "subset_bounds",
    "subset_masks",
]
