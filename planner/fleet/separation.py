r"""Issue 25: the separation repair: push the UAVs of a fleet apart until every pair is at
least ``d`` apart along every slot's chords, keeping each UAV's speed limit and end points.

Each round finds every pair and slot closer than the target (:func:`chord_min_distances`,
closed form), moves the free end points of both chords apart along the line through the
closest points (each by half the shortfall, so that the closest points move by the
shortfall), then projects every UAV that now breaks its speed limit back onto it
(:func:`planner.alternation._socp.project_to_speed_limit`, the start and end fixed).  The
projection may undo part of a push, so the rounds repeat; the result is checked in closed
form and returned only when every pair keeps ``d`` (the caller then checks the airspace and
the minimum rates).  None when it cannot: the caller tries another association or reports
the pair.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.alternation._socp import project_to_speed_limit
from planner.fleet.evaluate import chord_min_distances
from planner.model import FloatArray, segment_lengths
from planner.problem import DISTANCE_RTOL

#: Rounds of pushes and projections before the repair gives up; it also stops when the
#: least distance has not grown for STALL_ROUNDS rounds.
MAX_ROUNDS = 40
STALL_ROUNDS = 6
#: The pushes aim this much beyond ``d`` (relative), so that rounding keeps ``d``.
PUSH_MARGIN = 1e-3
#: The least weight of a chord's free end points at the closest time (pushes near a fixed
#: end point are capped at 1 / this times the shortfall).
MIN_WEIGHT = 0.25


@dataclass(frozen=True)
class Violation:
    """The closest pair of UAVs (indices), the slot (1-based) and their least distance."""

    first: int
    second: int
    slot: int
    distance_m: float


def closest_violation(q_m: FloatArray, d: float) -> Violation | None:
    """The pair and slot of least distance when it is below ``d`` (the contract's tolerance
    ``d - 1e-9 d``), else None."""
    dist = chord_min_distances(q_m)
    k, j, n = np.unravel_index(int(np.argmin(dist)), dist.shape)
    least = float(dist[k, j, n])
    if least >= d * (1.0 - DISTANCE_RTOL):
        return None
    return Violation(int(min(k, j)), int(max(k, j)), int(n) + 1, least)


def _direction(pk: FloatArray, pj: FloatArray, vk: FloatArray, vj: FloatArray) -> FloatArray:
    """Unit vector from UAV j's closest point to k's (a normal of the relative motion when
    they meet, else east)."""
    u = pk - pj
    norm = float(np.linalg.norm(u))
    if norm > 1e-9:
        return np.asarray(u / norm)
    rel = vk - vj
    rn = float(np.linalg.norm(rel))
    if rn > 1e-9:
        return np.array([-rel[1], rel[0]], dtype=np.float64) / rn
    return np.array([1.0, 0.0])


def _push(q: FloatArray, d: float, weights_k: FloatArray) -> bool:
    """One round of pushes in place; False when nothing is closer than the target.

    ``weights_k`` share each shortfall between the two UAVs of a pair (UAV k moves by the
    fraction ``w_k / (w_k + w_j)`` of it; half each when both are 0)."""
    target = d * (1.0 + PUSH_MARGIN)
    dist = chord_min_distances(q)
    n_slots = q.shape[1] - 1
    shifts = np.zeros_like(q)
    pushed = False
    for k, j, n in zip(*np.nonzero(dist < target), strict=True):
        if k >= j:
            continue
        pushed = True
        a0, a1, b0, b1 = q[k, n], q[k, n + 1], q[j, n], q[j, n + 1]
        r0, v = a0 - b0, (a1 - a0) - (b1 - b0)
        vv = float(v @ v)
        t = 0.0 if vv == 0.0 else min(1.0, max(0.0, -float(r0 @ v) / vv))
        u = _direction(a0 + t * (a1 - a0), b0 + t * (b1 - b0), a1 - a0, b1 - b0)
        shortfall = target - float(dist[k, j, n])
        pair = float(weights_k[k] + weights_k[j])
        share_k = 0.5 if pair <= 0.0 else float(weights_k[k]) / pair
        weights = {n: 1.0 - t, n + 1: t}
        free = [i for i in weights if 0 < i < n_slots]
        total = max(MIN_WEIGHT, sum(weights[i] for i in free))
        for who, part in ((k, share_k), (j, share_k - 1.0)):
            for i in free:
                shifts[who, i] += part * shortfall / total * u
    q += shifts
    return pushed


def repair(
    q_m: FloatArray, max_step_m: FloatArray, d: float, weights_k: FloatArray | None = None
) -> FloatArray | None:
    r"""Paths ``(K, N+1, 2)`` at least ``d`` apart along every chord, or None.

    ``max_step_m[k]`` is UAV k's :math:`S_{\max}`; the start and end of every UAV stay.
    ``weights_k`` (default: all 1) say which UAVs give way (see :func:`_push`).  The input
    is returned unchanged (a copy) when it already keeps ``d``.
    """
    q = np.array(q_m, dtype=np.float64)
    if closest_violation(q, d) is None:
        return q
    weights = np.ones(len(q)) if weights_k is None else np.asarray(weights_k, dtype=np.float64)
    best, stalled = -np.inf, 0
    for _ in range(MAX_ROUNDS):
        if not _push(q, d, weights):
            break
        for k in range(len(q)):
            if np.any(segment_lengths(q[k]) > max_step_m[k] * (1.0 + DISTANCE_RTOL)):
                q[k] = project_to_speed_limit(q[k], float(max_step_m[k]))
                _clip_steps(q[k], float(max_step_m[k]))
        least = float(chord_min_distances(q).min())
        if least >= d * (1.0 - DISTANCE_RTOL):
            break
        stalled = 0 if least > best + 1e-6 * d else stalled + 1
        best = max(best, least)
        if stalled >= STALL_ROUNDS:
            break
    if closest_violation(q, d) is not None:
        return None
    if any(
        np.any(segment_lengths(q[k]) > max_step_m[k] * (1.0 + DISTANCE_RTOL)) for k in range(len(q))
    ):
        return None
    return q


def _clip_steps(q: FloatArray, step_m: float) -> None:
    """Pull the interior points in (in place) where the projection's solver left a step a
    rounding error above the limit: each such point moves toward its predecessor."""
    for n in range(1, len(q) - 1):
        gap = q[n] - q[n - 1]
        length = float(np.linalg.norm(gap))
        if length > step_m:
            q[n] = q[n - 1] + gap * (step_m / length) * (1.0 - 1e-12)


__all__ = ["MAX_ROUNDS", "Violation", "closest_violation", "repair"]


def retimed(q: FloatArray, max_step_m: float, delay_slots: float) -> FloatArray | None:
    """UAV path ``q`` (N+1, 2) flown along the same polyline on another schedule: with
    ``delay_slots`` > 0 it waits that long at the start, then flies at a constant speed to
    the end; < 0, it flies at a constant speed and waits at the end for ``-delay_slots``.
    None when that speed breaks the limit."""
    n_slots = len(q) - 1
    steps = np.linalg.norm(np.diff(q, axis=0), axis=-1)
    arc = np.concatenate([[0.0], np.cumsum(steps)])
    length = float(arc[-1])
    moving = n_slots - abs(delay_slots)
    if moving <= 0.0 or length / moving > max_step_m * (1.0 - 1e-9):
        return None
    n = np.arange(n_slots + 1, dtype=np.float64)
    start = max(delay_slots, 0.0)
    s = length * np.clip((n - start) / moving, 0.0, 1.0)
    out = np.column_stack([np.interp(s, arc, q[:, 0]), np.interp(s, arc, q[:, 1])])
    out[0], out[-1] = q[0], q[-1]
    return np.asarray(out, dtype=np.float64)
