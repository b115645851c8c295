r"""The receding-horizon online decision (policy ``receding``), without an airspace.

At slot ``n`` the UAV at :math:`q_0 = q[n-1]` plans the ``m = N - n + 1`` slots
left as if the users stayed where they are now, and flies the plan's first
step.  The users being fixed, every slot of the plan has the same value
:math:`V(q)` (:mod:`planner.power`), and the plan solves

.. math:: \max_{q_1..q_{m-1}} \sum_{k=1}^{m-1} V(q_k) \quad\text{s.t.}\quad
          \lVert q_k - q_{k-1} \rVert \le S_{\max},\; q_m = q[N]

(eq. ``optimizationproblemmain`` restricted to the horizon; the last slot's
value is a constant).  As :func:`planner.lattice.search.lattice_search` and
:func:`planner.lattice.search.tube_refine` do for a whole plan, a dynamic programme
over a lattice finds the plan's shape and a tube refinement its detail, but
the fixed users make both cheaper:

* ``V`` is computed once on the lattice, in the column layout of
  :mod:`planner.online.slot_search`;
* the lattice need only resolve a move into a few cells
  (:data:`CELLS_PER_STEP`, the least the offline lattice allows), since the
  tube refinement starts from a patch of two cells; it covers the horizon's
  reachable lens only;
* with one slot left before the end (``m = 2``) the plan is a single point:
  the greedy decision's certified branch and bound solves it exactly.

Quality against the offline lattice and tube of the previous receding
decision is printed by ``bench/bench_planner.py --only online`` (planned
horizon value and flown total, per instance).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from planner import _jit
from planner.lattice._kernels import receding_forward, receding_tube_step
from planner.lattice.dilation import _row_widths, disk_dilation
from planner.lattice.grid import MOVE_SHRINK, plan_lattice, search_box
from planner.lattice.search import lattice_search, tube_refine
from planner.model import BoolArray, FloatArray, IntArray
from planner.online.receding_airspace import airspace_lattice_plan, session_lattice
from planner.online.slot_search import SlotValues, slot_values
from planner.power import slot_scorer_columns
from planner.problem import Problem

if TYPE_CHECKING:
    from planner.online.config import OnlineConfig

#: Lattice cells one move spans (the plan's shape only; the tube refines it).
CELLS_PER_STEP = 8.0
#: Tube refinement: the rounds, each a patch of (2K+1) x (2K+1) candidates per point and
#: its half-width (in units of the first patch, of half-width :data:`TUBE_PATCH_STEPS`
#: moves).  A first patch of a whole move lets the tube correct a lattice point that the
#: lattice could only place a few cells off (a first move to the edge of the reachable
#: disk).  Fewer candidates in the later rounds (5 x 5) lost 1e-4 of the planned value
#: on a third of the states for no measurable time.
TUBE_PATCH_STEPS = 1.0
TUBE_SCHEDULE: tuple[tuple[int, float], ...] = tuple((4, 2.5**-k) for k in range(6))

#: ``values(x, y) -> V`` at points given as coordinate rows ``(P,)``.
Values = Callable[[FloatArray, FloatArray], FloatArray]


def receding_plan(
    values: Values,
    start_m: FloatArray,
    end_m: FloatArray,
    slots: int,
    step_m: float,
    box: FloatArray,
) -> FloatArray | None:
    """The plan ``q_0..q_m`` (``(m+1, 2)``, ``m = slots``) from ``start_m`` to ``end_m``.

    ``box`` (``xmin, ymin, xmax, ymax``) holds the users and both ends: no plan
    leaving it is better (:mod:`planner.certificate.bnb`: projecting onto it shortens every
    user distance and every move).  None when the lattice holds no path (the
    lens of the horizon is thinner than a cell); the caller then decides otherwise.
    """
    path = _lattice_plan(values, np.stack([start_m, end_m]), slots, step_m, box)
    if path is None:
        return None
    return tube(values, path, step_m, TUBE_PATCH_STEPS * step_m)


def _lattice_plan(
    values: Values, ends_m: FloatArray, slots: int, step_m: float, box: FloatArray
) -> FloatArray | None:
    """Dynamic programme over the lattice (one stage per slot) from ``ends_m[0]`` to
    ``ends_m[1]``, then backtracking."""
    start_m, end_m = ends_m
    m = slots
    h = step_m / CELLS_PER_STEP
    reach = (m - 1) * step_m
    lo = np.maximum(np.maximum(start_m, end_m) - reach, box[:2])
    hi = np.minimum(np.minimum(start_m, end_m) + reach, box[2:])
    if np.any(hi < lo):
        return None
    xs = np.arange(lo[0], hi[0] + 0.5 * h, h)
    ys = np.arange(lo[1], hi[1] + 0.5 * h, h)
    # The grid's coordinates as a column and a row: broadcasting gives the same floats as
    # the full meshgrid, without building it.
    gx, gy = xs[:, None], ys[None, :]
    if isinstance(values, SlotValues):
        value = values.grid(xs[None], ys[None])[0]  # the same floats, per axis
    else:
        fx, fy = np.meshgrid(xs, ys, indexing="ij")
        value = values(fx.ravel(), fy.ravel()).reshape(fx.shape)
    d_start = np.hypot(gx - start_m[0], gy - start_m[1])
    d_end = np.hypot(gx - end_m[0], gy - end_m[1])
    move = step_m * MOVE_SHRINK
    r = math.floor(move / h)
    best: list[FloatArray] | FloatArray
    if _jit.enabled():
        best = receding_forward(
            np.ascontiguousarray(value, dtype=np.float64),
            np.ascontiguousarray(d_start),
            np.ascontiguousarray(d_end),
            move,
            m,
            _row_widths(move / h),
        )
    else:
        best = [np.where((d_start <= move) & (d_end <= (m - 1) * move), value, -np.inf)]
        for k in range(2, m):
            lens = (d_start <= k * move) & (d_end <= (m - k) * move)
            best.append(np.where(lens, _dilate_onto(best[-1], lens, move / h, r) + value, -np.inf))
    last = best[-1]
    if not np.isfinite(last.max()):
        return None
    top = np.unravel_index(int(np.argmax(last)), last.shape)
    picks: list[tuple[int, int]] = [(int(top[0]), int(top[1]))]
    for k in range(m - 3, -1, -1):
        i, j = picks[-1]
        lo_i, lo_j = max(0, i - r), max(0, j - r)
        window = best[k][lo_i : i + r + 1, lo_j : j + r + 1]
        near = np.hypot(
            xs[lo_i : i + r + 1, None] - xs[i],
            ys[None, lo_j : j + r + 1] - ys[j],
        )
        window = np.where(near <= move, window, -np.inf)
        a, b = np.unravel_index(int(np.argmax(window)), window.shape)
        picks.append((lo_i + int(a), lo_j + int(b)))
    inner = [[xs[i], ys[j]] for i, j in reversed(picks)]
    return np.vstack([start_m, np.array(inner), end_m])


def _dilate_onto(carried: FloatArray, lens: BoolArray, reach_cells: float, r: int) -> FloatArray:
    """:func:`planner.lattice.search.disk_max` of ``carried``, exact on the cells of ``lens`` (and
    ``-inf`` away from them): only the box of the lens grown by the footprint is dilated."""
    out = np.full(carried.shape, -np.inf)
    ii, jj = np.nonzero(lens)
    if not len(ii):
        return out
    i0, i1 = max(0, int(ii.min()) - r), min(carried.shape[0], int(ii.max()) + r + 1)
    j0, j1 = max(0, int(jj.min()) - r), min(carried.shape[1], int(jj.max()) + r + 1)
    out[i0:i1, j0:j1] = disk_dilation(carried[i0:i1, j0:j1], reach_cells)
    return out


@functools.lru_cache(maxsize=8)
def _patch(half: int) -> tuple[FloatArray, FloatArray, int]:
    """A ``(2 half + 1)^2`` patch: offsets ``(W, 2)`` in patch units, their squared pairwise
    distances ``(W, W)`` and the index of ``(0, 0)`` (read-only)."""
    ticks = np.arange(-half, half + 1) / half
    offsets = np.stack([a.ravel() for a in np.meshgrid(ticks, ticks, indexing="ij")], axis=1)
    spread = np.sum((offsets[:, None, :] - offsets[None, :, :]) ** 2, axis=-1)
    offsets.flags.writeable = spread.flags.writeable = False
    return offsets, spread, len(offsets) // 2


@functools.lru_cache(maxsize=8)
def _row_starts(width: int) -> IntArray:
    """The flat index of each row's first entry in a ``(width, width)`` array (read-only)."""
    rows = np.arange(width) * width
    rows.flags.writeable = False
    return rows


def tube(values: Values, q: FloatArray, step_m: float, patch_m: float) -> FloatArray:
    """Refine a feasible plan ``q (m+1, 2)``: per round a DP over a patch of candidates
    around each inner point (the current point among them, so it never gets worse);
    the rounds of :data:`TUBE_SCHEDULE`, from ``patch_m``."""
    q = np.array(q, dtype=np.float64)
    inner = len(q) - 2
    if inner < 1:
        return q
    s2 = step_m * step_m
    compiled = _jit.enabled()
    for half, scale in TUBE_SCHEDULE:
        offsets, spread_sq, centre = _patch(half)
        p = patch_m * scale
        if isinstance(values, SlotValues):
            # The patch is a grid per point: the same floats as at the candidates (the
            # centre's offset is 0), its squared offsets computed per axis.
            ticks = p * offsets[: 2 * half + 1, 1]
            grid = values.grid(q[1:-1, 0, None] + ticks, q[1:-1, 1, None] + ticks)
            vals = grid.reshape(inner, len(offsets))
            cand = None
        else:
            cand = _candidates(q, offsets, p, centre)
            vals = values(cand[:, 0].ravel(), cand[:, 1].ravel()).reshape(inner, len(offsets))
        # Consecutive patches whose every pair is within a move (with a margin against
        # rounding): the best predecessor is the same for every candidate.
        gap = q[2:-1] - q[1:-2]  # (inner - 1, 2), as np.diff
        partial = np.hypot(gap[:, 0], gap[:, 1]) + 2.0 * math.sqrt(2.0) * p > step_m * (1.0 - 1e-12)
        # Candidate j of point k reaches candidate i of point k+1 when
        # |d + p (o_i - o_j)|^2 = |d|^2 + 2 p d.(o_i - o_j) + p^2 |o_i - o_j|^2 <= S^2,
        # with a margin of 1e-12 against rounding (never a move longer than S); the
        # current plan's own move (centre to centre) is always kept.
        along = np.ascontiguousarray((gap @ offsets.T) * (2.0 * p))  # (inner - 1, width)
        slack = s2 * (1.0 - 1e-12) - np.einsum("kc,kc->k", gap, gap)
        spread = spread_sq * (p * p)
        vals = np.ascontiguousarray(vals, dtype=np.float64)
        if compiled:
            if not receding_tube_step(
                q, offsets, p, vals, s2, partial, along, slack, spread, centre
            ):
                break  # cannot happen from a feasible plan; keep it unchanged
            continue
        if cand is None:
            cand = _candidates(q, offsets, p, centre)
        cx, cy = cand[:, 0], cand[:, 1]
        picks = _tube_round(cx, cy, vals, q[[0, -1]], s2, partial, along, slack, spread, centre)
        if picks[0] < 0:
            break  # cannot happen from a feasible plan; keep it unchanged
        ks = np.arange(inner)
        q[1:-1, 0] = cx[ks, picks]
        q[1:-1, 1] = cy[ks, picks]
    return q


def _candidates(q: FloatArray, offsets: FloatArray, p: float, centre: int) -> FloatArray:
    """``(inner, 2, width)``: the patch of half-width ``p`` around each inner point of ``q``
    (the centre is the point itself)."""
    cand = q[1:-1, :, None] + p * offsets.T[None]
    cand[:, :, centre] = q[1:-1]
    return cand


def _tube_round(
    cx: FloatArray,
    cy: FloatArray,
    vals: FloatArray,
    ends: FloatArray,
    s2: float,
    partial: BoolArray,
    along: FloatArray,
    slack: FloatArray,
    spread: FloatArray,
    centre: int,
) -> IntArray:
    """One round's DP over the patches (the numpy twin of
    :func:`planner.lattice._kernels.receding_tube_round`): the candidate picked for each
    inner point, ``-1`` everywhere when no plan is finite."""
    inner = len(vals)
    first = (cx[0] - ends[0, 0]) ** 2 + (cy[0] - ends[0, 1]) ** 2 <= s2
    score = np.where(first, vals[0], -np.inf)
    back = np.zeros(vals.shape, dtype=np.intp)
    rows = _row_starts(vals.shape[1])
    for k in range(1, inner):
        if partial[k - 1]:
            ok = (along[k - 1][:, None] - along[k - 1][None, :]) + spread <= slack[k - 1]
            ok[centre, centre] = True
            total = np.where(ok, score, -np.inf)
            back[k] = total.argmax(axis=1)
            # The value at each row's argmax (its maximum, the same float), gathered
            # flat: cheaper than a second reduction.
            score = total.ravel()[rows + back[k]] + vals[k]
        else:
            back[k] = int(score.argmax())
            score = score[back[k]] + vals[k]
    last = (cx[-1] - ends[1, 0]) ** 2 + (cy[-1] - ends[1, 1]) ** 2 <= s2
    score = np.where(last, score, -np.inf)
    picks = np.full(inner, -1, dtype=np.intp)
    pick = int(score.argmax())
    if not np.isfinite(score[pick]):
        return picks
    for k in range(inner - 1, -1, -1):
        picks[k] = pick
        pick = int(back[k, pick])
    return picks


def receding_plan_free(
    config: OnlineConfig, n: int, previous_m: FloatArray, users_m: FloatArray, present: BoolArray
) -> FloatArray | None:
    """The receding plan ``q[n-1..N]`` at slot ``n`` without an airspace (:func:`receding_plan`)."""
    score = slot_scorer_columns(config.min_rate_bps_hz, config.max_power_w)
    values = slot_values(
        users_m, present, config.altitude_m, config.gamma0, score, config.channel_model
    )
    pts = users_m[np.broadcast_to(present[:, None], users_m.shape[:-1])].reshape(-1, 2)
    pts = np.vstack([pts, previous_m, config.end_m])
    box = np.concatenate([pts.min(axis=0), pts.max(axis=0)])
    remaining = config.slots - n + 1
    return receding_plan(values, previous_m, config.end_m, remaining, config.max_step_m, box)


def lattice_receding_plan(
    config: OnlineConfig, n: int, previous_m: FloatArray, users_m: FloatArray, present: BoolArray
) -> FloatArray | None:
    """The receding plan ``q[n-1..N]`` by the offline search (:func:`planner.lattice.search.
    lattice_search` and :func:`~planner.lattice.search.tube_refine`): with an airspace, and the
    reference the benchmark compares :func:`receding_plan_free` with."""
    remaining = config.slots - n + 1
    sub = Problem(
        start_m=previous_m,
        end_m=config.end_m,
        altitude_m=config.altitude_m,
        max_speed_mps=config.max_speed_mps,
        max_power_w=config.max_power_w,
        duration_s=config.duration_s * remaining / config.slots,
        slots=remaining,
        ref_gain_db=config.ref_gain_db,
        noise_power_dbw=config.noise_power_dbw,
        group_names=config.group_names,
        min_rate_bps_hz=config.min_rate_bps_hz,
        users_m=np.repeat(users_m[None], remaining, axis=0),
        present=np.repeat(present[None], remaining, axis=0),
        propulsion=config.propulsion,  # issue 12
        channel_model=config.channel_model,
        airspace=config.airspace,
    )
    if config.airspace is None:
        path = lattice_search(sub)
        spacing = plan_lattice(sub, search_box(sub)).spacing_m
    else:
        path = _airspace_path(config, sub, users_m, present)
        spacing = config.max_step_m / CELLS_PER_STEP
        if path is None:  # the session lattice misses a thin lens: the problem's own lattice
            path = lattice_search(sub)
            spacing = plan_lattice(sub, search_box(sub)).spacing_m
    if path is None:
        return None
    return tube_refine(sub, path, 4.0 * spacing, rounds=5)


def _airspace_path(
    config: OnlineConfig, sub: Problem, users_m: FloatArray, present: BoolArray
) -> FloatArray | None:
    """The lattice plan with zones, on the session's lattice
    (:mod:`planner.online.receding_airspace`): within the box of the users, both ends and the
    zones' graph vertices a plan can use."""
    from planner.airspace.zones import geometry

    assert config.airspace is not None
    step = config.max_step_m
    geom = geometry(config.airspace, step)
    lat = session_lattice(
        config.airspace,
        step,
        (float(config.start_m[0]), float(config.start_m[1])),
        (float(config.end_m[0]), float(config.end_m[1])),
        config.slots * step,
        CELLS_PER_STEP,
    )
    start, end = sub.start_m, sub.end_m
    nodes = geom.graph_vertices_m
    span = sub.slots * step * (1 + 1e-9)
    near = nodes[
        np.linalg.norm(nodes - start, axis=1) + np.linalg.norm(nodes - end, axis=1) <= span
    ]
    pts = users_m[np.broadcast_to(present[:, None], users_m.shape[:-1])].reshape(-1, 2)
    pts = np.vstack([pts, start, end, near.reshape(-1, 2)])
    box = np.concatenate([pts.min(axis=0), pts.max(axis=0)])
    score = slot_scorer_columns(config.min_rate_bps_hz, config.max_power_w)
    values = slot_values(
        users_m, present, config.altitude_m, config.gamma0, score, config.channel_model
    )
    return airspace_lattice_plan(values, geom, lat, np.stack([start, end]), sub.slots, step, box)
