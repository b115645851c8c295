r"""Compiled kernels of the lattice and tube searches (:mod:`planner._jit`).

Each kernel does, loop by loop, the arithmetic of a numpy twin that stays in
its caller (:mod:`planner.lattice.search`, :mod:`planner.lattice.airspace`,
:mod:`planner.online.receding`, :mod:`planner.lattice.dilation`), so that the two give the
same floats and the same choices:

* a maximum is exact, whatever the order its operands are met in, so the
  dilations equal their twins to the bit;
* an ``argmax`` is the first maximum (the first NaN, where there is one), as
  numpy's;
* sums and products are formed from the same operands in the same order as
  the twin's (``dx * dx + dy * dy``, then the comparison), without fastmath.

The numpy twins spend most of their time in per-call overhead at the
planner's sizes (a few dozen slots of 81 candidates, lattices of a few
thousand cells); these loops do the same work in one call.  :func:`row_dilation`,
:func:`worst_sq_distance` and :func:`tube_round_many` also exist in the C extension
``planner/_native.pyx``, which serves them where it was built (the same floats to the
bit: ``tests/planner/test_native.py``).
"""

from __future__ import annotations

import math

import numpy as np

from planner import _jit
from planner.model import BoolArray, FloatArray, IntArray


@_jit.kernel
def _first_max(row: FloatArray) -> int:
    """``np.argmax(row)``: the first maximum, or the first NaN."""
    best = -np.inf
    arg = 0
    for j in range(row.shape[0]):
        v = row[j]
        if math.isnan(v):
            return j
        if v > best:
            best = v
            arg = j
    return arg


@_jit.kernel
def _masked_first_max(score: FloatArray, mask: BoolArray) -> tuple[int, float]:
    """``np.argmax`` of ``np.where(mask, score, -inf)`` and the value there."""
    best = -np.inf
    arg = 0
    for j in range(score.shape[0]):
        v = score[j] if mask[j] else -np.inf
        if math.isnan(v):
            return j, v
        if v > best:
            best = v
            arg = j
    return arg, best


@_jit.kernel
def tube_round_many(
    cand: FloatArray, vals: FloatArray, start: FloatArray, end: FloatArray, step: float
) -> tuple[FloatArray, BoolArray]:
    r"""One round of :func:`planner.lattice.search.tube_refine_many` after the values.

    ``cand (B, K, M, 2)`` candidates of the inner points of each path, ``vals (B, K, M)``
    their values.  Returns the best path ``(B, K, 2)`` through the candidates (moves
    :math:`\lVert c_k - c_{k-1} \rVert \le S` from ``start`` to ``end``) and whether
    one was found (a finite score) per path.
    """
    batch, k_slots, m = vals.shape
    limit = step * step
    path = np.empty((batch, k_slots, 2))
    found = np.zeros(batch, dtype=np.bool_)
    back = np.zeros((k_slots, m), dtype=np.intp)
    score = np.empty(m)
    nxt = np.empty(m)
    linked = np.empty(m, dtype=np.bool_)
    for b in range(batch):
        for i in range(m):
            dx = cand[b, 0, i, 0] - start[0]
            dy = cand[b, 0, i, 1] - start[1]
            score[i] = vals[b, 0, i] if math.sqrt(dx * dx + dy * dy) <= step else -np.inf
        for k in range(1, k_slots):
            for i in range(m):
                xi = cand[b, k, i, 0]
                yi = cand[b, k, i, 1]
                for j in range(m):
                    dx = xi - cand[b, k - 1, j, 0]
                    dy = yi - cand[b, k - 1, j, 1]
                    linked[j] = dx * dx + dy * dy <= limit
                arg, best = _masked_first_max(score, linked)
                back[k, i] = arg
                nxt[i] = best + vals[b, k, i]
            score[:] = nxt
        for i in range(m):
            dx = cand[b, k_slots - 1, i, 0] - end[0]
            dy = cand[b, k_slots - 1, i, 1] - end[1]
            if not math.sqrt(dx * dx + dy * dy) <= step:
                score[i] = -np.inf
        pick = _first_max(score)
        found[b] = np.isfinite(score[pick])
        for k in range(k_slots - 1, -1, -1):
            path[b, k, 0] = cand[b, k, pick, 0]
            path[b, k, 1] = cand[b, k, pick, 1]
            pick = back[k, pick]
    return path, found


@_jit.kernel
def receding_tube_round(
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
    r"""One round of :func:`planner.online.receding.tube` after the values: the candidate index of
    each inner point on the best plan, ``(inner,)``, or ``-1`` everywhere if none is finite.

    ``cx, cy, vals (inner, W)``; ``ends (2, 2)`` the plan's first and last points;
    ``partial, along, slack`` per link as the twin computes them, ``spread (W, W)`` the
    scaled squared offsets.
    """
    inner, w = vals.shape
    back = np.zeros((inner, w), dtype=np.intp)
    score = np.empty(w)
    nxt = np.empty(w)
    ok = np.empty(w, dtype=np.bool_)
    for i in range(w):
        dx = cx[0, i] - ends[0, 0]
        dy = cy[0, i] - ends[0, 1]
        score[i] = vals[0, i] if dx * dx + dy * dy <= s2 else -np.inf
    for k in range(1, inner):
        if partial[k - 1]:
            a = along[k - 1]
            lim = slack[k - 1]
            for i in range(w):
                for j in range(w):
                    ok[j] = (a[i] - a[j]) + spread[i, j] <= lim
                if i == centre:
                    ok[centre] = True
                arg, best = _masked_first_max(score, ok)
                back[k, i] = arg
                nxt[i] = best + vals[k, i]
            score[:] = nxt
        else:
            arg = _first_max(score)
            top = score[arg]
            for i in range(w):
                back[k, i] = arg
                score[i] = top + vals[k, i]
    for i in range(w):
        dx = cx[inner - 1, i] - ends[1, 0]
        dy = cy[inner - 1, i] - ends[1, 1]
        if not dx * dx + dy * dy <= s2:
            score[i] = -np.inf
    picks = np.full(inner, -1, dtype=np.intp)
    pick = _first_max(score)
    if not np.isfinite(score[pick]):
        return picks
    for k in range(inner - 1, -1, -1):
        picks[k] = pick
        pick = back[k, pick]
    return picks


@_jit.kernel
def receding_tube_step(
    q: FloatArray,
    offsets: FloatArray,
    p: float,
    vals: FloatArray,
    s2: float,
    partial: BoolArray,
    along: FloatArray,
    slack: FloatArray,
    spread: FloatArray,
    centre: int,
) -> bool:
    """:func:`receding_tube_round` with the candidates ``q[k] + p * offsets`` (the centre
    ``q[k]`` itself) formed as the twin forms them; moves ``q``'s inner points to the
    picks in place.  Returns whether a finite plan was found (``q`` unchanged if not)."""
    inner = q.shape[0] - 2
    w = offsets.shape[0]
    cx = np.empty((inner, w))
    cy = np.empty((inner, w))
    for k in range(inner):
        for i in range(w):
            cx[k, i] = q[k + 1, 0] + p * offsets[i, 0]
            cy[k, i] = q[k + 1, 1] + p * offsets[i, 1]
        cx[k, centre] = q[k + 1, 0]
        cy[k, centre] = q[k + 1, 1]
    ends = np.empty((2, 2))
    ends[0, 0], ends[0, 1] = q[0, 0], q[0, 1]
    ends[1, 0], ends[1, 1] = q[inner + 1, 0], q[inner + 1, 1]
    picks = receding_tube_round(cx, cy, vals, ends, s2, partial, along, slack, spread, centre)
    if inner and picks[0] < 0:
        return False
    for k in range(inner):
        q[k + 1, 0] = cx[k, picks[k]]
        q[k + 1, 1] = cy[k, picks[k]]
    return True


@_jit.kernel
def _row_maxima(values: FloatArray, widths: IntArray) -> FloatArray:
    """``rows[w, i, j]``: the max of ``values[i, j - w .. j + w]`` (``-inf`` off the grid) for
    every width ``w`` in ``widths`` (other planes are left ``-inf``).

    Each is the max of two blocks of a one-dimensional sparse table of ``2**a`` cells
    (exact: a max; NaN propagates as in ``np.maximum``).
    """
    n0, n1 = values.shape
    top = 0
    for d in range(widths.shape[0]):
        top = max(top, widths[d])
    levels = 0
    while (1 << (levels + 1)) <= 2 * top + 1:
        levels += 1
    pad = top
    width = n1 + 2 * pad
    # table[a, i, p]: max of the padded row i over [p, p + 2**a)
    table = np.full((levels + 1, n0, width), -np.inf)
    for i in range(n0):
        for j in range(n1):
            table[0, i, pad + j] = values[i, j]
    for a in range(1, levels + 1):
        half = 1 << (a - 1)
        for i in range(n0):
            for p in range(width - half):
                u = table[a - 1, i, p]
                v = table[a - 1, i, p + half]
                table[a, i, p] = u if (u >= v or math.isnan(u)) else v
    rows = np.full((top + 1, n0, n1), -np.inf)
    done = np.zeros(top + 1, dtype=np.bool_)
    for d in range(widths.shape[0]):
        wd = widths[d]
        if done[wd]:
            continue
        done[wd] = True
        span = 2 * wd + 1
        a = 0
        while (1 << (a + 1)) <= span:
            a += 1
        off = span - (1 << a)
        for i in range(n0):
            for j in range(n1):
                u = table[a, i, pad + j - wd]
                v = table[a, i, pad + j - wd + off]
                rows[wd, i, j] = u if (u >= v or math.isnan(u)) else v
    return rows


@_jit.kernel
def _disk_at(rows: FloatArray, widths: IntArray, i: int, j: int) -> float:
    """The max over the footprint rows around cell ``(i, j)`` (see :func:`row_dilation`)."""
    n0 = rows.shape[1]
    r = widths.shape[0] // 2
    best = -np.inf
    for d in range(max(-r, -i), min(r, n0 - 1 - i) + 1):
        v = rows[widths[d + r], i + d, j]
        if not (best >= v or math.isnan(best)):
            best = v
    return best


@_jit.kernel
def row_dilation(values: FloatArray, widths: IntArray, out: FloatArray) -> None:
    r"""``out[i, j] = max(values[i + d, j + e])`` over the footprint rows ``d = -r..r``,
    ``|e| <= widths[d + r]`` (``-inf`` off the grid): :func:`planner.lattice.search.disk_max`."""
    rows = _row_maxima(values, widths)
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            out[i, j] = _disk_at(rows, widths, i, j)


@_jit.kernel
def receding_forward(
    value: FloatArray,
    d_start: FloatArray,
    d_end: FloatArray,
    move: float,
    slots: int,
    widths: IntArray,
) -> FloatArray:
    r"""The forward pass of :func:`planner.online.receding._lattice_plan`:
    ``best (slots - 1, nx, ny)``, ``best[k - 1]`` the best value of ``k`` slots ending in
    each cell of the lens ``d_start <= k move, d_end <= (slots - k) move`` (``-inf`` elsewhere)."""
    n0, n1 = value.shape
    best = np.empty((max(slots - 1, 1), n0, n1))
    for i in range(n0):
        for j in range(n1):
            lens = d_start[i, j] <= move and d_end[i, j] <= (slots - 1) * move
            best[0, i, j] = value[i, j] if lens else -np.inf
    for k in range(2, slots):
        rows = _row_maxima(best[k - 2], widths)
        for i in range(n0):
            for j in range(n1):
                if d_start[i, j] <= k * move and d_end[i, j] <= (slots - k) * move:
                    best[k - 1, i, j] = _disk_at(rows, widths, i, j) + value[i, j]
                else:
                    best[k - 1, i, j] = -np.inf
    return best


@_jit.kernel
def worst_sq_distance(points: FloatArray, users: FloatArray) -> FloatArray:
    r"""``(S, M, G)``: :math:`\max_u \lVert r_{g,u} - p \rVert^2` for the points ``(S, M, 2)``
    of each slot and its users ``(S, G, U, 2)``, as :func:`planner.model.worst_sq_range`
    forms it (``dx * dx + dy * dy`` per user, then their maximum) without the altitude."""
    slots, m, _ = points.shape
    groups, users_per = users.shape[1], users.shape[2]
    out = np.empty((slots, m, groups))
    for s in range(slots):
        for i in range(m):
            px = points[s, i, 0]
            py = points[s, i, 1]
            for g in range(groups):
                top = -np.inf
                for u in range(users_per):
                    dx = users[s, g, u, 0] - px
                    dy = users[s, g, u, 1] - py
                    v = dx * dx + dy * dy
                    if not (top >= v or math.isnan(top)):
                        top = v
                out[s, i, g] = top
    return out


# --------------------------------------------------------------------------- airspace


@_jit.kernel
def move_pairs(
    usable: BoolArray, offsets: IntArray, upper: BoolArray
) -> tuple[IntArray, IntArray, IntArray]:
    """The moves of :func:`planner.lattice.airspace.move_mask` to test: ``(move, destination,
    source)`` of every move by an ``upper`` offset between two usable cells (flat cell
    indices ``i * ny + j``), offset by offset, the destinations in C order (as
    ``np.nonzero`` lists them)."""
    nx, ny = usable.shape
    count = 0
    for i in range(nx):
        for j in range(ny):
            if usable[i, j]:
                count += 1
    o_count = offsets.shape[0]
    top = 0
    for o in range(o_count):
        if upper[o]:
            top += count
    po = np.empty(top, dtype=np.intp)
    pd = np.empty(top, dtype=np.intp)
    ps = np.empty(top, dtype=np.intp)
    n = 0
    for o in range(o_count):
        if not upper[o]:
            continue
        di, dj = offsets[o, 0], offsets[o, 1]
        for i in range(nx):
            si = i - di
            if si < 0 or si >= nx:
                continue
            for j in range(ny):
                sj = j - dj
                if usable[i, j] and sj >= 0 and sj < ny and usable[si, sj]:
                    po[n] = o
                    pd[n] = i * ny + j
                    ps[n] = si * ny + sj
                    n += 1
    return po[:n], pd[:n], ps[:n]


@_jit.kernel
def pairs_to_test(
    pair: IntArray,
    dst: IntArray,
    src: IntArray,
    length: FloatArray,
    clearance: FloatArray,
    good: BoolArray,
) -> IntArray:
    """Indices of the pairs still ``good`` whose two ends' clearances do not cover the move:
    ``clearance[dst] + clearance[src] < length[pair]``, as the twin compares them."""
    out = np.empty(pair.shape[0], dtype=np.intp)
    n = 0
    for k in range(pair.shape[0]):
        if good[k] and clearance[dst[k]] + clearance[src[k]] < length[pair[k]]:
            out[n] = k
            n += 1
    return out[:n]


@_jit.kernel
def fill_move_mask(
    usable: BoolArray,
    offsets: IntArray,
    back: IntArray,
    zero: int,
    pair: IntArray,
    dst: IntArray,
    src: IntArray,
    good: BoolArray,
) -> BoolArray:
    """``ok (O, nx, ny)`` of :func:`planner.lattice.airspace.move_mask` from the tested pairs: each
    pair's move into its destination and the reverse move (offset ``back[o]``) into its
    source; staying put (offset ``zero``, ``-1`` if none) is allowed in every usable cell."""
    nx, ny = usable.shape
    ok = np.zeros((offsets.shape[0], nx, ny), dtype=np.bool_)
    for k in range(pair.shape[0]):
        if good[k]:
            o = pair[k]
            d, s = dst[k], src[k]
            ok[o, d // ny, d % ny] = True
            ok[back[o], s // ny, s % ny] = True
    if zero >= 0:
        for i in range(nx):
            for j in range(ny):
                ok[zero, i, j] = usable[i, j]
    return ok


@_jit.kernel
def tube_round_masked(
    cand: FloatArray,
    vals: FloatArray,
    score0: FloatArray,
    head_ok: BoolArray,
    tail_ok: BoolArray,
    last_ok: BoolArray,
    end: FloatArray,
    step: float,
    centre: int,
) -> tuple[FloatArray, bool]:
    r"""The DP of one round of :func:`planner.lattice.search._tube_refine_sequential` with an
    airspace (no energy): ``cand (K, M, 2)``, ``vals (K, M)`` and the first slot's
    ``score0 (M)`` with the dropped candidates at ``-inf``; the move from ``cand[k-1, j]``
    to ``cand[k, i]`` is linked when within ``step`` and ``head_ok[k, i]``,
    ``tail_ok[k, j]`` (the centre to the centre always); the last candidate must reach
    ``end`` and be ``last_ok``.  Returns the best path ``(K, 2)`` and whether it is finite
    (the path is undefined if not)."""
    k_slots, m = vals.shape
    limit = step * step
    back = np.zeros((k_slots, m), dtype=np.intp)
    score = score0.copy()
    nxt = np.empty(m)
    linked = np.empty(m, dtype=np.bool_)
    for k in range(1, k_slots):
        for i in range(m):
            xi = cand[k, i, 0]
            yi = cand[k, i, 1]
            hi = head_ok[k, i]
            for j in range(m):
                dx = xi - cand[k - 1, j, 0]
                dy = yi - cand[k - 1, j, 1]
                linked[j] = dx * dx + dy * dy <= limit and hi and tail_ok[k, j]
            if i == centre:
                linked[centre] = True
            arg, best = _masked_first_max(score, linked)
            back[k, i] = arg
            nxt[i] = best + vals[k, i]
        score[:] = nxt
    for i in range(m):
        dx = cand[k_slots - 1, i, 0] - end[0]
        dy = cand[k_slots - 1, i, 1] - end[1]
        if not (math.sqrt(dx * dx + dy * dy) <= step and last_ok[i]):
            score[i] = -np.inf
    pick = _first_max(score)
    found = bool(np.isfinite(score[pick]))
    path = np.empty((k_slots, 2))
    for k in range(k_slots - 1, -1, -1):
        path[k, 0] = cand[k, pick, 0]
        path[k, 1] = cand[k, pick, 1]
        pick = back[k, pick]
    return path, found


@_jit.kernel
def masked_stage(
    carried: FloatArray,
    offsets: IntArray,
    ok_cells: BoolArray,
    lens: BoolArray,
    values: FloatArray,
    head: float,
) -> FloatArray:
    r"""One stage of :func:`planner.lattice.airspace._lattice_search_airspace`: in the cells of
    ``lens``, the max of ``carried`` over the allowed moves into the cell plus ``head``
    times its value, ``-inf`` elsewhere (``np.where(lens, dilated + head * values, -inf)``
    with the masked dilation).  ``ok_cells (nx, ny, O)``: the move by ``offsets[o]`` into
    the cell is allowed (the mask cell-major, so that a cell's moves are adjacent)."""
    nx, ny = carried.shape
    out = np.empty((nx, ny))
    for i in range(nx):
        for j in range(ny):
            if not lens[i, j]:
                out[i, j] = -np.inf
                continue
            best = -np.inf
            for o in range(offsets.shape[0]):
                if not ok_cells[i, j, o]:
                    continue
                si, sj = i - offsets[o, 0], j - offsets[o, 1]
                if si < 0 or si >= nx or sj < 0 or sj >= ny:
                    continue
                v = carried[si, sj]
                if not (best >= v or math.isnan(best)):
                    best = v
            out[i, j] = best + head * values[i, j]
    return out


@_jit.kernel
def best_move(
    carried: FloatArray, offsets: IntArray, ok: BoolArray, sel: IntArray, i: int, j: int
) -> int:
    """The first ``k`` maximising ``carried`` at the source of the move ``offsets[sel[k]]``
    into cell ``(i, j)`` (``-inf`` where not allowed or off the grid): ``np.argmax`` of
    :func:`planner.lattice.airspace._gather`'s column."""
    nx, ny = carried.shape
    moves = np.full(sel.shape[0], -np.inf)
    for k in range(sel.shape[0]):
        o = sel[k]
        si, sj = i - offsets[o, 0], j - offsets[o, 1]
        if ok[o, i, j] and si >= 0 and si < nx and sj >= 0 and sj < ny:
            moves[k] = carried[si, sj]
    return _first_max(moves)


@_jit.kernel
def halfplane_sides(
    cand: FloatArray,
    segment: IntArray,
    normal: FloatArray,
    offset: FloatArray,
    tol: float,
    ok_tail: BoolArray,
    ok_head: BoolArray,
) -> None:
    r"""Clear ``ok_tail[s, i]`` (candidate ``cand[s-1, i]``, for ``q[s]``) and ``ok_head[s, i]``
    (``cand[s, i]``, for ``q[s+1]``) where the candidate is not on the free side of a line
    ``normal[r] . x >= offset[r]`` of segment ``s = segment[r]`` by the margin
    :math:`\mathrm{tol}\,(1 + |x_0| + |x_1| + |b|)`
    (:func:`planner.lattice.airspace._tube_masks`)."""
    k_slots, m, _ = cand.shape
    for r in range(segment.shape[0]):
        s = segment[r]
        a0, a1, b = normal[r, 0], normal[r, 1], offset[r]
        for k, out in ((s - 1, ok_tail), (s, ok_head)):
            if k < 0 or k >= k_slots:
                continue
            for i in range(m):
                x0, x1 = cand[k, i, 0], cand[k, i, 1]
                margin = tol * (1.0 + abs(x0) + abs(x1) + abs(b))
                if not x0 * a0 + x1 * a1 - b >= margin:
                    out[s, i] = False
