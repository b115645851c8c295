r"""Issue 25: the separation repair's complete fallback, prioritised planning on a lattice,
and the proof that a pair cannot be separated at all.

When the local repair (:func:`planner.fleet.separation.repair`: pushes, speed projection,
time shifts) finds no separated paths, the UAVs are taken in a priority order: the first
keeps its planned path; each next one keeps its own path when that is separated from every
path fixed before it, else it is re-planned around them, the fixed UAVs being moving
obstacles.  The re-plan is a dynamic programme over the UAV's reachable set: a square
lattice over the ellipse :math:`\lVert p - s \rVert + \lVert p - e \rVert \le N S_{\max}`
(plus its start, end and planned points, so it can wait at either end), in slot n only
the points of the lens :math:`\lVert p - s \rVert \le n S_{\max}`,
:math:`\lVert p - e \rVert \le (N - n) S_{\max}`; a move is allowed when it is at most
:math:`S_{\max}` long and its chord keeps at least ``d`` from every fixed UAV's chord of
the same slot over the whole slot (closed form, :func:`chord_min_distance_m`), so the
UAV may wait, detour or go round.  Its value is the UAV's own slot values on its groups
(-inf where a minimum rate fails) less a small pull toward its planned path.

Every order is tried for fleets of at most :data:`ALL_ORDERS_UP_TO` UAVs (the serving
UAVs first), else the given order, its reverse and its rotations; re-plans are cached per
(UAV, fixed prefix) and at most :data:`MAX_REPLANS` are run, each on at most
:data:`MAX_NODES` lattice points per slot, so the cost is bounded.  The first order whose
paths the caller accepts (airspace, minimum rates) wins.

:func:`forced_conflict` proves infeasibility: at time t a UAV can only be in
:math:`D(s, V t) \cap D(e, V (T - t))`; when at some t every point of one pair's lenses is
closer than ``d`` (bounded above by enclosing circles), no plan exists.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from planner.evaluation import values_at
from planner.fleet._separation_choice import chord_min_distance_m
from planner.model import FloatArray
from planner.problem import DISTANCE_RTOL, Problem

#: Lattice points per slot at most (the spacing grows to keep it).
MAX_NODES = 900
#: The finest spacing, relative to the step length and to ``d`` (no finer is useful).
MIN_SPACING_REL = 1.0 / 6.0
#: A lattice coarser than this fraction of the step cannot detour: no re-plan.
MAX_SPACING_REL = 0.5
#: Every priority order is tried up to this many UAVs (4! = 24 orders).
ALL_ORDERS_UP_TO = 4
#: Re-plans (one dynamic programme each) per call at most.
MAX_REPLANS = 48
#: The re-plans aim this much beyond ``d`` (relative).
TARGET_MARGIN = 1e-6
#: The pull toward the planned path: value lost per slot at one step length away.
PULL_PER_STEP = 1e-3


@dataclass(frozen=True)
class Uav:
    """What a re-plan needs of one UAV: its problem (start, end, step), the sub-problem of
    its groups (None: it serves nobody) and its planned path ``(N+1, 2)``."""

    problem: Problem
    groups: Problem | None
    path_m: FloatArray


def _separated(path: FloatArray, fixed: list[FloatArray], target: float) -> bool:
    if not fixed:
        return True
    others = np.stack(fixed)
    dist = chord_min_distance_m(path[None, :-1], path[None, 1:], others[:, :-1], others[:, 1:])
    return bool(dist.min() >= target)


def _lattice(uav: Uav) -> tuple[FloatArray, float] | None:
    """The lattice points over the UAV's reachable ellipse and their spacing (None: too
    coarse to detour)."""
    p = uav.problem
    s, e = np.asarray(p.start_m, dtype=np.float64), np.asarray(p.end_m, dtype=np.float64)
    step = float(p.max_step_m)
    a = 0.5 * p.slots * step
    half = 0.5 * float(np.linalg.norm(e - s))
    b = float(np.sqrt(max(a * a - half * half, 0.0)))
    theta = float(np.arctan2(e[1] - s[1], e[0] - s[0]))
    c, sn = np.cos(theta), np.sin(theta)
    wx = float(np.hypot(a * c, b * sn))
    wy = float(np.hypot(a * sn, b * c))
    area = 4.0 * wx * wy * np.pi / 4.0
    h = max(float(np.sqrt(area / MAX_NODES)), MIN_SPACING_REL * step)
    if h > MAX_SPACING_REL * step:
        return None
    centre = 0.5 * (s + e)
    xs = centre[0] + np.arange(-np.floor(wx / h), np.floor(wx / h) + 1) * h
    ys = centre[1] + np.arange(-np.floor(wy / h), np.floor(wy / h) + 1) * h
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    inside = np.linalg.norm(grid - s, axis=1) + np.linalg.norm(grid - e, axis=1) <= 2 * a
    return grid[inside], h


def replan(uav: Uav, fixed: list[FloatArray], d: float) -> FloatArray | None:
    """UAV ``uav``'s best lattice path ``(N+1, 2)`` that keeps ``d`` from every path of
    ``fixed`` along every slot's chords (module docstring); None when there is none."""
    lattice = _lattice(uav)
    if lattice is None:
        return None
    grid, _ = lattice
    p = uav.problem
    n_slots = p.slots
    step = float(p.max_step_m)
    reach = step * (1.0 + DISTANCE_RTOL)
    s, e = np.asarray(p.start_m, dtype=np.float64), np.asarray(p.end_m, dtype=np.float64)
    target = d * (1.0 + TARGET_MARGIN)
    others = np.stack(fixed)
    layers: list[FloatArray] = [s[None]]
    for n in range(1, n_slots):
        pts = np.concatenate([grid, s[None], e[None], uav.path_m[n][None]])
        keep = (np.linalg.norm(pts - s, axis=1) <= n * reach) & (
            np.linalg.norm(pts - e, axis=1) <= (n_slots - n) * reach
        )
        layers.append(pts[keep])
    layers.append(e[None])
    value = np.zeros(1)
    parents: list[np.ndarray] = []
    for n in range(1, n_slots + 1):
        prev, pts = layers[n - 1], layers[n]
        if uav.groups is None:
            own = np.zeros(len(pts))
        else:
            own = values_at(uav.groups, np.array([n - 1]), pts[None])[0]
        pull = np.sum((pts - uav.path_m[n]) ** 2, axis=1) / (step * step) * PULL_PER_STEP
        node = own - pull
        i, j = np.nonzero(np.linalg.norm(prev[:, None] - pts[None], axis=-1) <= reach)
        ok = np.isfinite(value[i]) & np.isfinite(node[j])
        i, j = i[ok], j[ok]
        if len(i):
            dist = chord_min_distance_m(
                prev[i][:, None], pts[j][:, None], others[None, :, n - 1], others[None, :, n]
            )
            ok = dist.min(axis=1) >= target
            i, j = i[ok], j[ok]
        best = np.full(len(pts), -np.inf)
        parent = np.full(len(pts), -1, dtype=np.intp)
        if len(i):
            cand = value[i]
            order = np.lexsort((-cand, j))
            first = np.ones(len(order), dtype=bool)
            first[1:] = j[order][1:] != j[order][:-1]
            winners = order[first]
            best[j[winners]] = cand[winners] + node[j[winners]]
            parent[j[winners]] = i[winners]
        if not np.isfinite(best).any():
            return None
        value = best
        parents.append(parent)
    if not np.isfinite(value[0]):
        return None
    path = np.empty((n_slots + 1, 2))
    idx = 0
    for n in range(n_slots, 0, -1):
        path[n] = layers[n][idx]
        idx = int(parents[n - 1][idx])
    path[0], path[-1] = s, e
    return path


def _orders(uavs: Sequence[Uav]) -> list[tuple[int, ...]]:
    """The priority orders to try: every one (serving UAVs first) for small fleets, else
    the serving-first order, its reverse and its rotations."""
    k = len(uavs)
    base = tuple(sorted(range(k), key=lambda i: uavs[i].groups is None))
    if k <= ALL_ORDERS_UP_TO:
        return sorted(itertools.permutations(range(k)), key=lambda o: [base.index(i) for i in o])
    rotations = [base[r:] + base[:r] for r in range(k)]
    return [base, base[::-1], *rotations[1:]]


def prioritised(
    uavs: Sequence[Uav], d: float, accept: Callable[[FloatArray], bool]
) -> FloatArray | None:
    """Paths ``(K, N+1, 2)`` at least ``d`` apart along every chord that ``accept`` takes,
    by prioritised planning (module docstring); None when no order gives them."""
    target = d * (1.0 + TARGET_MARGIN)
    cache: dict[tuple[int, ...], FloatArray | None] = {}
    replans = 0
    for lead_mode, order in itertools.product(range(len(LEADS)), _orders(uavs)):
        lead = _lead(uavs[order[0]], LEADS[lead_mode])
        if lead is None:
            continue
        fixed: list[FloatArray] = [lead]
        for pos, k in enumerate(order[1:], start=1):
            if _separated(uavs[k].path_m, fixed, target):
                fixed.append(uavs[k].path_m)
                continue
            key = (lead_mode, *order[: pos + 1])
            if key not in cache:
                if replans >= MAX_REPLANS:
                    return None
                replans += 1
                cache[key] = replan(uavs[k], fixed, d)
            path = cache[key]
            if path is None:
                break
            fixed.append(path)
        if len(fixed) < len(uavs):
            continue
        q = np.zeros((len(uavs), *uavs[0].path_m.shape))
        for k, path in zip(order, fixed, strict=True):
            q[k] = path
        if accept(q):
            return q
    return None


#: How the first UAV of an order flies: its planned path; the same polyline at full speed,
#: waiting at its end (it passes first, the others have the most time after it); the
#: straight line at full speed, waiting at its end.
LEADS = ("planned", "rushed", "straight")


def _lead(uav: Uav, mode: str) -> FloatArray | None:
    """The first UAV's path in ``mode`` (see :data:`LEADS`); None when it is the planned
    path again or breaks the speed limit."""
    if mode == "planned":
        return uav.path_m
    path = uav.path_m
    if mode == "straight":
        path = np.linspace(path[0], path[-1], len(path))
    step = float(uav.problem.max_step_m)
    n_slots = len(path) - 1
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    moving = length / (step * (1.0 - 1e-9))
    if moving > n_slots:
        return None
    s = np.minimum(np.arange(n_slots + 1) / max(moving, 1e-12), 1.0) * length
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    out = np.column_stack([np.interp(s, arc, path[:, 0]), np.interp(s, arc, path[:, 1])])
    out[0], out[-1] = path[0], path[-1]
    if np.array_equal(out, uav.path_m):
        return None
    return np.asarray(out, dtype=np.float64)


def _enclosing(
    c1: FloatArray, r1: FloatArray, c2: FloatArray, r2: FloatArray
) -> tuple[FloatArray, FloatArray]:
    r"""Centres and radii ``(M, 2), (M,)`` of circles that contain the lenses
    :math:`D(c_1, r_1) \cap D(c_2, r_2)`: the smaller disk, or the circle on the common
    chord when it holds both ends of the lens along the centre line."""
    small = r1 <= r2
    centre = np.where(small[:, None], c1, c2)
    radius = np.minimum(r1, r2)
    gap = c2 - c1
    dist = np.linalg.norm(gap, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = gap / dist[:, None]
        x = (dist * dist + r1 * r1 - r2 * r2) / (2.0 * dist)
        half = np.sqrt(np.maximum(r1 * r1 - x * x, 0.0))
        mid = c1 + x[:, None] * u
        near = np.abs(dist - r2 - x)  # the lens's ends on the centre line, from the chord
        far = np.abs(r1 - x)
        chord_ok = (dist > 0) & (dist < r1 + r2) & (np.maximum(near, far) <= half)
    use = chord_ok & (half < radius)
    centre = np.where(use[:, None], mid, centre)
    radius = np.where(use, half, radius)
    return centre, radius


def forced_conflict(problems: Sequence[Problem], d: float) -> tuple[int, int, float] | None:
    """``(i, j, t_s)`` when UAVs i and j provably come closer than ``d`` at time ``t_s``
    whatever they fly (module docstring), else None."""
    p0 = problems[0]
    horizon = p0.slots * p0.slot_duration_s
    t = np.linspace(0.0, horizon, 8 * p0.slots + 1)
    circles = []
    for p in problems:
        speed = float(p.max_step_m) / p0.slot_duration_s
        s = np.broadcast_to(np.asarray(p.start_m, dtype=np.float64), (len(t), 2))
        e = np.broadcast_to(np.asarray(p.end_m, dtype=np.float64), (len(t), 2))
        circles.append(_enclosing(s, speed * t, e, speed * (horizon - t)))
    for i, j in itertools.combinations(range(len(problems)), 2):
        (ci, ri), (cj, rj) = circles[i], circles[j]
        farthest = np.linalg.norm(ci - cj, axis=1) + ri + rj
        n = int(np.argmin(farthest))
        if farthest[n] < d * (1.0 - DISTANCE_RTOL):
            return i, j, float(t[n])
    return None


__all__ = ["Uav", "forced_conflict", "prioritised", "replan"]
