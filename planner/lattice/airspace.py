r"""The lattice DP and the tube refinement of :mod:`planner.lattice.search` with an airspace.

With no-fly zones and a boundary (:mod:`planner.airspace.zones`) the dynamic programme
of :func:`planner.lattice.search.lattice_search` keeps only the allowed cells and moves:

.. math:: V_n(q) = R_n(q) + \max_{q' \in A(q)} V_{n-1}(q'),
   \quad A(q) = \{q' : \lVert q' - q \rVert \le S_{\max},\ [q', q]
   \text{ allowed}\}

* :func:`move_mask` tests every lattice move once against the zones (a move of a
  stage flown in several slots is one straight line, tested whole); the
  dilation becomes a max over each cell's allowed moves
  (:func:`_masked_dilate`, or :func:`planner.lattice._kernels.masked_stage`).
* The tube refinement (:func:`planner.lattice.search.tube_refine`) keeps, per round,
  the candidates on the free side of the current segments' separating lines
  (:meth:`planner.airspace.zones.AirspaceGeometry.separating_halfplanes`), so a
  refined path stays allowed (:func:`_tube_airspace`, or
  :func:`planner.lattice._kernels.tube_round_masked`).

:mod:`planner.lattice.search` dispatches here when ``problem.airspace`` is set; this
module uses its lattice plan and stage values, so the plans are those the
search made before the split.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from planner import _jit
from planner.evaluation import straight_line
from planner.lattice._kernels import (
    best_move,
    fill_move_mask,
    halfplane_sides,
    masked_stage,
    move_pairs,
    pairs_to_test,
    tube_round_masked,
)
from planner.lattice.grid import (
    MOVE_SHRINK,
    _interpolate,
    _stage_values,
    disk_max,
    plan_lattice,
    search_box,
)
from planner.model import BoolArray, FloatArray, IntArray
from planner.problem import Problem

if TYPE_CHECKING:  # the airspace stack (shapely, scipy) loads with an airspace only (issue 22)
    from planner.airspace.zones import AirspaceGeometry


def _airspace_box(problem: Problem, geom: AirspaceGeometry) -> FloatArray:
    r"""The search box, grown to hold every visibility-graph vertex a path could use.

    A path in the horizon stays in the ellipse :math:`|q - q_0| + |q - q_N| \le N
    S_{\max}`; the allowed paths around the zones bend only at graph vertices,
    so the box of the users, the ends and those vertices in the ellipse holds one.
    """
    box = search_box(problem)
    nodes = geom.graph_vertices_m
    if not len(nodes):
        return box
    span = problem.slots * problem.max_step_m * (1 + 1e-9)
    near = nodes[
        np.linalg.norm(nodes - problem.start_m, axis=1)
        + np.linalg.norm(nodes - problem.end_m, axis=1)
        <= span
    ]
    if not len(near):
        return box
    return np.concatenate([np.minimum(box[:2], near.min(0)), np.maximum(box[2:], near.max(0))])


def move_mask(
    geom: AirspaceGeometry, grid: FloatArray, offsets: IntArray, h: float, usable: BoolArray
) -> BoolArray:
    """``(O, nx, ny)``: the move by ``offsets[o]`` cells *into* cell ``(i, j)`` is allowed.

    Both cells must be usable (allowed points in the lens, hence in the hull of
    the boundary, which is convex).  Disks and polygon blockers are then tested
    apart: a move whose two ends' clearances to them cover its length is clear
    of them, the others are tested exactly (disks with numpy, polygons with
    shapely), each segment once (a move and its reverse are the same segment).
    """
    nx, ny = usable.shape
    o_count = len(offsets)
    r = int(np.abs(offsets).max()) if o_count else 0
    flat = grid.reshape(-1, 2)
    sel = usable.ravel()
    c_disk = np.zeros(nx * ny)
    c_poly = np.zeros(nx * ny)
    c_disk[sel] = geom.disk_clearance_m(flat[sel])
    c_poly[sel] = geom.blocker_clearance_m(flat[sel])
    if _jit.enabled():
        return _move_mask_compiled(geom, flat, offsets, h, usable, c_disk, c_poly)
    pad_usable = np.pad(usable, r, constant_values=False)
    ii, jj = np.nonzero(usable)  # destinations
    si = ii[None, :] - offsets[:, 0, None]  # (O, C) sources
    sj = jj[None, :] - offsets[:, 1, None]
    both = pad_usable[si + r, sj + r]
    # Each segment once: keep offsets pointing into the upper half plane (and +x on the axis).
    upper = (offsets[:, 1] > 0) | ((offsets[:, 1] == 0) & (offsets[:, 0] > 0))
    both &= upper[:, None]
    oo, cc = np.nonzero(both)
    dst = ii[cc] * ny + jj[cc]
    src = si[oo, cc] * ny + sj[oo, cc]
    length = np.hypot(offsets[oo, 0], offsets[oo, 1]) * h
    good = np.ones(len(oo), dtype=bool)
    need = c_disk[dst] + c_disk[src] < length
    good[need] = geom.segments_clear_of_disks(flat[src[need]], flat[dst[need]])
    need = good & (c_poly[dst] + c_poly[src] < length)
    good[need] = geom.segments_clear_of_blockers(flat[src[need]], flat[dst[need]])
    ok = np.zeros((o_count, nx, ny), dtype=bool)
    ok[oo, ii[cc], jj[cc]] = good
    # The reverse move (offset -o, into the source cell) is the same segment.
    reverse = {tuple(o): k for k, o in enumerate(offsets.tolist())}
    back = np.array([reverse[(-int(a), -int(b))] for a, b in offsets], dtype=np.intp)
    ok[back[oo], si[oo, cc], sj[oo, cc]] = good
    if o_count and (zero := np.flatnonzero((offsets[:, 0] == 0) & (offsets[:, 1] == 0))).size:
        ok[zero[0]] = usable  # staying put
    return ok


def _move_mask_compiled(
    geom: AirspaceGeometry,
    flat: FloatArray,
    offsets: IntArray,
    h: float,
    usable: BoolArray,
    c_disk: FloatArray,
    c_poly: FloatArray,
) -> BoolArray:
    """:func:`move_mask` with its bookkeeping in kernels: the same pairs tested against
    the same geometry, so the same mask."""
    offsets = np.ascontiguousarray(offsets, dtype=np.intp)
    usable = np.ascontiguousarray(usable, dtype=np.bool_)
    upper = (offsets[:, 1] > 0) | ((offsets[:, 1] == 0) & (offsets[:, 0] > 0))
    pair, dst, src = move_pairs(usable, offsets, upper)
    length = np.hypot(offsets[:, 0], offsets[:, 1]) * h
    good = np.ones(len(pair), dtype=bool)
    points = np.ascontiguousarray(flat, dtype=np.float64)
    need = pairs_to_test(pair, dst, src, length, c_disk, good)
    if len(need):
        good[need] = geom.segments_clear_of_disks(points[src[need]], points[dst[need]])
    need = pairs_to_test(pair, dst, src, length, c_poly, good)
    if len(need):
        good[need] = geom.segments_clear_of_blockers(points[src[need]], points[dst[need]])
    back = _reverse_offsets(offsets)
    zero = np.flatnonzero((offsets[:, 0] == 0) & (offsets[:, 1] == 0))
    return fill_move_mask(
        usable, offsets, back, int(zero[0]) if zero.size else -1, pair, dst, src, good
    )


def _reverse_offsets(offsets: IntArray) -> IntArray:
    """``back[k]``: the index of ``-offsets[k]`` in ``offsets`` (a symmetric set)."""
    r = int(np.abs(offsets).max()) if len(offsets) else 0
    side = 2 * r + 1
    index = np.full(side * side, -1, dtype=np.intp)
    index[(offsets[:, 0] + r) * side + offsets[:, 1] + r] = np.arange(len(offsets))
    back: IntArray = np.asarray(index[(r - offsets[:, 0]) * side + r - offsets[:, 1]])
    if np.any(back < 0):
        raise ValueError("the move offsets are not symmetric")
    return back


_MASKS: dict[tuple[object, ...], tuple[IntArray, BoolArray, BoolArray]] = {}


def _cached_move_mask(
    geom: AirspaceGeometry, grid: FloatArray, offsets: IntArray, h: float, usable: BoolArray
) -> BoolArray:
    """:func:`move_mask`, reused across the relaxed and strict searches of one problem.

    A mask over more cells and a larger footprint on the same grid serves a
    smaller one (cells outside the smaller set are never reached: their values
    are ``-inf``).  One entry is kept (the last problem's).
    """
    key = (id(geom), grid.shape, float(grid[0, 0, 0]), float(grid[0, 0, 1]), h)
    found = _MASKS.get(key)
    if found is not None:
        have, cells, mask = found
        index = {tuple(o): k for k, o in enumerate(have.tolist())}
        if np.all(cells >= usable) and all(tuple(o) in index for o in offsets.tolist()):
            return mask[[index[tuple(o)] for o in offsets.tolist()]]
    mask = move_mask(geom, grid, offsets, h, usable)
    _MASKS.clear()
    _MASKS[key] = (offsets, usable, mask)
    return mask


#: Per reach, the partial cells of :func:`_masked_dilate`, their moves' sources and the pad.
_DilationMemo = dict[float, tuple[IntArray, IntArray, IntArray, int]]


def _masked_dilate(
    carried: FloatArray,
    offsets: IntArray,
    ok: BoolArray,
    reach_cells: float,
    usable: BoolArray,
    memo: _DilationMemo | None = None,
) -> FloatArray:
    """Max of ``carried`` over the allowed moves of length <= ``reach_cells`` into each cell.

    Where every such move is allowed this is the plain dilation (a maximum filter);
    only the usable cells with a forbidden move are gathered move by move.  The
    cells and the sources of their moves depend on the reach only, so ``memo``
    keeps them for the next stage of the same search (the same values).
    """
    out = disk_max(carried, reach_cells)
    found = None if memo is None else memo.get(reach_cells)
    if found is None:
        sel = np.flatnonzero(np.hypot(offsets[:, 0], offsets[:, 1]) <= reach_cells)
        ci, cj = np.nonzero(usable & ~np.all(ok[sel], axis=0))
        r = int(np.abs(offsets[sel]).max()) if len(sel) else 0
        width = carried.shape[1] + 2 * r
        source = (r - offsets[sel, 0, None] + ci[None]) * width + (
            r - offsets[sel, 1, None] + cj[None]
        )
        # A forbidden move reads the sentinel past the padded grid: -inf.
        source = np.where(ok[sel][:, ci, cj], source, (carried.shape[0] + 2 * r) * width)
        found = (ci, cj, source, r)
        if memo is not None:
            memo[reach_cells] = found
    ci, cj, source, r = found
    if len(ci):
        pad = np.pad(carried, r, constant_values=-np.inf).ravel()
        out[ci, cj] = np.append(pad, -np.inf)[source].max(axis=0)
    return out


def _cell_major(
    offsets: IntArray,
    ok: BoolArray,
    reach_cells: float,
    memo: dict[float, tuple[IntArray, BoolArray]],
) -> tuple[IntArray, BoolArray]:
    """The moves of length <= ``reach_cells`` and their mask cell-major ``(nx, ny, O')``
    (the argument of :func:`planner.lattice._kernels.masked_stage`), made once per reach."""
    found = memo.get(reach_cells)
    if found is None:
        sel = np.flatnonzero(np.hypot(offsets[:, 0], offsets[:, 1]) <= reach_cells)
        found = (
            np.ascontiguousarray(offsets[sel], dtype=np.intp),
            np.ascontiguousarray(ok[sel].transpose(1, 2, 0), dtype=np.bool_),
        )
        memo[reach_cells] = found
    return found


def _gather(
    carried: FloatArray, offsets: IntArray, ok: BoolArray, ci: IntArray, cj: IntArray
) -> FloatArray:
    """``(O, C)``: ``carried`` at the source of each move into cells ``(ci, cj)``, ``-inf`` where
    the move is not allowed or leaves the grid."""
    r = int(np.abs(offsets).max()) if len(offsets) else 0
    pad = np.pad(carried, r, constant_values=-np.inf)
    vals = pad[r - offsets[:, 0, None] + ci[None], r - offsets[:, 1, None] + cj[None]]
    return np.where(ok[:, ci, cj], vals, -np.inf)


def _lattice_search_airspace(
    problem: Problem, relax_cells: float, values_memo: dict[bytes, FloatArray] | None = None
) -> FloatArray | None:
    """:func:`planner.lattice.search.lattice_search` with an airspace: cells and moves outside it
    are excluded.

    The same stages and lenses as without zones; the dilation becomes a max over
    the allowed moves of each cell (a move of a stage flown in several slots is
    one straight line, tested whole).
    """
    from planner.airspace.zones import geometry

    assert problem.airspace is not None
    step = problem.max_step_m
    geom = geometry(problem.airspace, step)
    n = problem.slots
    if n == 1:
        line = straight_line(problem)
        return line if geom.path_allowed(line) else None
    box = _airspace_box(problem, geom)
    plan = plan_lattice(problem, box)
    h = plan.spacing_m
    xs = np.arange(box[0], box[2] + 0.5 * h, h)
    ys = np.arange(box[1], box[3] + 0.5 * h, h)
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)
    flat = grid.reshape(-1, 2)
    ends = plan.stage_ends
    lengths = np.diff(ends)
    if len(ends) == 2:
        line = straight_line(problem)
        return line if geom.path_allowed(line) else None
    inner = ends[1:-1]
    values = _stage_values(problem, inner, grid, box, values_memo)
    d_start = np.linalg.norm(grid - problem.start_m, axis=-1)
    d_end = np.linalg.norm(grid - problem.end_m, axis=-1)
    head = (lengths + 1) / 2.0
    tail = (lengths - 1) / 2.0
    extra = relax_cells * h
    reach = lengths * step * MOVE_SHRINK + extra
    stages = len(lengths)
    lens = [
        (d_start <= ends[s] * step * MOVE_SHRINK + s * extra)
        & (d_end <= (n - ends[s]) * step * MOVE_SHRINK + (stages - s) * extra)
        for s in range(1, len(ends) - 1)
    ]
    usable = np.logical_or.reduce(lens) & geom.points_allowed(flat).reshape(grid.shape[:2])
    lens = [m & usable for m in lens]
    top = float(reach[1:-1].max()) / h if len(reach) > 2 else 0.0
    r = math.floor(top)
    ii, jj = np.mgrid[-r : r + 1, -r : r + 1]
    keep = ii**2 + jj**2 <= top**2
    offsets = np.stack([ii[keep], jj[keep]], axis=1).astype(np.intp)
    ok = _cached_move_mask(geom, grid, offsets, h, usable)
    cells = np.flatnonzero(usable.ravel())
    first = np.zeros(flat.shape[0], dtype=bool)
    near = cells[d_start.ravel()[cells] <= reach[0]]
    from_start = np.broadcast_to(problem.start_m, (len(near), 2))
    first[near] = geom.segments_allowed(from_start, flat[near])
    final = np.zeros(flat.shape[0], dtype=bool)
    near = cells[d_end.ravel()[cells] <= reach[-1]]
    final[near] = geom.segments_allowed(flat[near], np.broadcast_to(problem.end_m, (len(near), 2)))
    best: list[np.ndarray] = [
        np.where(first.reshape(usable.shape) & lens[0], head[0] * values[0], -np.inf)
    ]

    def carry(s: int) -> np.ndarray:
        return best[s - 1] + tail[s] * values[s - 1] if tail[s] > 0 else best[s - 1]

    compiled = _jit.enabled()
    memo: _DilationMemo = {}
    cell_major: dict[float, tuple[IntArray, BoolArray]] = {}  # per reach, for the kernel
    for s in range(1, len(inner)):
        if compiled:
            stage_moves, ok_cells = _cell_major(offsets, ok, reach[s] / h, cell_major)
            best.append(
                masked_stage(
                    np.ascontiguousarray(carry(s), dtype=np.float64),
                    stage_moves,
                    ok_cells,
                    np.ascontiguousarray(lens[s], dtype=np.bool_),
                    np.ascontiguousarray(values[s], dtype=np.float64),
                    float(head[s]),
                )
            )
            continue
        dilated = _masked_dilate(carry(s), offsets, ok, reach[s] / h, usable, memo)
        best.append(np.where(lens[s], dilated + head[s] * values[s], -np.inf))
    last = np.where(final.reshape(usable.shape), carry(len(inner)), -np.inf)
    if not np.isfinite(last.max()):
        return None
    picks = [tuple(int(v) for v in np.unravel_index(int(np.argmax(last)), last.shape))]
    for s in range(len(inner) - 1, 0, -1):
        i, j = picks[-1]
        sel = np.flatnonzero(np.hypot(offsets[:, 0], offsets[:, 1]) <= reach[s] / h)
        if compiled:
            carried = np.ascontiguousarray(carry(s), dtype=np.float64)
            o = int(sel[best_move(carried, offsets, ok, sel, i, j)])
        else:
            moves = _gather(carry(s), offsets[sel], ok[sel], np.array([i]), np.array([j]))[:, 0]
            o = int(sel[int(np.argmax(moves))])
        picks.append((i - int(offsets[o, 0]), j - int(offsets[o, 1])))
    stage_points = np.vstack([problem.start_m, *[grid[p] for p in reversed(picks)], problem.end_m])
    return _interpolate(stage_points, ends)


def _tube_round_compiled(
    geom: AirspaceGeometry,
    q: FloatArray,
    cand: FloatArray,
    vals: FloatArray,
    score: FloatArray,
    patch_m: float,
    centre: int,
    end_step: tuple[FloatArray, float],
) -> FloatArray | None:
    """One airspace round of :func:`planner.lattice.search._tube_refine_sequential` (no energy) by
    :func:`planner.lattice._kernels.tube_round_masked`: the links formed and masked inside
    the kernel as :func:`planner.lattice.search._links` and :func:`_tube_airspace` form them, the
    same DP; ``end_step`` is the end point and ``S_max``.  Returns the new path, or None if
    the round found none."""
    masks = _tube_masks(geom, q, cand, patch_m * math.sqrt(2.0), centre)
    vals, score, last, head_ok, tail_ok = _masked_round(vals, score, masks, centre)
    path, found = tube_round_masked(
        np.ascontiguousarray(cand, dtype=np.float64),
        np.ascontiguousarray(vals, dtype=np.float64),
        np.ascontiguousarray(score, dtype=np.float64),
        head_ok,
        tail_ok,
        last,
        np.ascontiguousarray(end_step[0], dtype=np.float64),
        end_step[1],
        centre,
    )
    if not found:
        return None
    out = q.copy()
    out[1:-1] = path
    return out


def _tube_masks(
    geom: AirspaceGeometry, q: FloatArray, cand: FloatArray, moved_m: float, centre: int
) -> tuple[BoolArray, BoolArray, BoolArray]:
    """``(allowed, ok_head, ok_tail)`` of :func:`_tube_airspace`: ``allowed (K, M)`` the
    candidates that may move (the centre always), ``ok_tail[s, i]`` a candidate for ``q[s]``
    on the free side of segment ``s``'s lines, ``ok_head[s, i]`` one for ``q[s+1]``."""
    k_slots, m, _ = cand.shape
    segment, normal, offset, frozen = geom.separating_halfplanes(q, moved_m * (1 + 1e-9), 0.0)
    ok_tail = np.ones((k_slots + 1, m), dtype=bool)
    ok_head = np.ones((k_slots + 1, m), dtype=bool)
    if _jit.enabled():
        halfplane_sides(
            np.ascontiguousarray(cand, dtype=np.float64),
            np.ascontiguousarray(segment, dtype=np.intp),
            np.ascontiguousarray(normal, dtype=np.float64).reshape(-1, 2),
            np.ascontiguousarray(offset, dtype=np.float64),
            HALFPLANE_TOL,
            ok_tail,
            ok_head,
        )
    else:
        for s_id in np.unique(segment):
            rows = segment == s_id
            a, b = normal[rows], offset[rows]
            if s_id >= 1:
                ok_tail[s_id] = _free_side(cand[s_id - 1], a, b)
            if s_id <= k_slots - 1:
                ok_head[s_id] = _free_side(cand[s_id], a, b)
    allowed = np.ones((k_slots, m), dtype=bool)
    for f in frozen:
        if 1 <= f <= k_slots:
            allowed[f - 1] = False
    allowed[:, centre] = True
    return allowed, ok_head, ok_tail


#: Relative margin by which a tube candidate must clear a separating line (of the scale
#: ``1 + |x| + |b|``): far above the rounding of the dot product however it is formed, so a
#: candidate passed here passes the exact test too (fewer candidates, never more).
HALFPLANE_TOL = 1e-12


def _free_side(points: FloatArray, normal: FloatArray, offset: FloatArray) -> BoolArray:
    """``(M,)``: each point is on the free side of every line ``normal[r] . x >= offset[r]``
    by the margin of :data:`HALFPLANE_TOL` (the arithmetic of
    :func:`planner.lattice._kernels.halfplane_sides`)."""
    x0, x1 = points[:, 0, None], points[:, 1, None]
    margin = HALFPLANE_TOL * (1.0 + np.abs(x0) + np.abs(x1) + np.abs(offset[None, :]))
    side = x0 * normal[None, :, 0] + x1 * normal[None, :, 1] - offset[None, :]
    return np.asarray(np.all(side >= margin, axis=1))


def _masked_round(
    vals: FloatArray,
    score: FloatArray,
    masks: tuple[BoolArray, BoolArray, BoolArray],
    centre: int,
) -> tuple[FloatArray, FloatArray, BoolArray, BoolArray, BoolArray]:
    """The values, the first score and the last candidates of :func:`_tube_airspace`, and
    per slot ``k`` the candidates whose links in (``head_ok[k]``) and out
    (``tail_ok[k]``, of slot ``k - 1``) are kept: ``(K, M)`` each, row 0 unused."""
    allowed, ok_head, ok_tail = masks
    k_slots = len(allowed)
    vals = np.where(allowed, vals, -np.inf)
    first = allowed[0] & ok_head[0]
    first[centre] = True
    score = np.where(first, score, -np.inf)
    head_ok = ok_head[:k_slots] & allowed
    tail_ok = np.ones_like(head_ok)
    tail_ok[1:] = ok_tail[1:k_slots] & allowed[:-1]
    last = allowed[-1] & ok_tail[k_slots]
    last[centre] = True
    return vals, score, last, head_ok, tail_ok


def _tube_airspace(
    geom: AirspaceGeometry,
    q: FloatArray,
    cand: FloatArray,
    vals: FloatArray,
    score: FloatArray,
    linked: BoolArray,
    moved_m: float,
    centre: int,
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Restrict one tube round to the airspace (``linked`` is updated in place).

    A candidate moves at most ``moved_m`` from the current path, so a candidate
    segment stays within ``moved_m`` of the current one and can only meet the
    zone pieces that are that close to it.  For each of them the current
    segment's separating line (:meth:`AirspaceGeometry.separating_halfplanes`)
    is kept: a candidate segment whose two ends are on the free side of every
    such line is allowed (the other candidates are dropped, soundly).  Returns
    the values and the first slot's score with the dropped candidates at
    ``-inf``, and which last candidates may fly to the end.
    """
    masks = _tube_masks(geom, q, cand, moved_m, centre)
    vals, score, last, head_ok, tail_ok = _masked_round(vals, score, masks, centre)
    for k in range(1, len(vals)):
        # Link from cand[k-1] (q[k]) to cand[k] (q[k+1]): segment k.
        pairs = linked[k - 1] & head_ok[k][:, None] & tail_ok[k][None, :]
        pairs[centre, centre] = True
        linked[k - 1] = pairs
    return vals, score, last
