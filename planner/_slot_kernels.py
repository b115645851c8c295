r"""Compiled kernels of the one-slot search (:mod:`planner.online.slot_search`), free-space channel.

:func:`maximise_kernel` and :func:`polish_kernel` are
:func:`planner.online.slot_search.maximise_one` and
:func:`~planner.online.slot_search.polish_one` as plain loops: the same cells in the same order,
the same probes, bounds, pruning and budget, the same arithmetic operation by operation (the
gain bound of a cell, the radial projections, the disk tests, the closed-form
value of :func:`planner.power.slot_scorer`).  They differ from their numpy twins only where
numpy's ``log2`` and ``exp2`` (vectorised, SIMD) round differently from the C library's
(by one unit in the last place, on about 0.1 % of arguments), which can reorder two
values equal to ~1e-16 relative; ``tests/planner/test_slot_kernels.py`` compares them.
:func:`scorer_parts`, :func:`maximise_kernel` and :func:`polish_kernel` also exist in the
C extension ``planner/_native.pyx``, which serves them where it was built (the same
floats to the bit: ``tests/planner/test_native.py``).

The value of one point (:func:`_value`) takes its gains ``a (G,)``:

.. math:: V(a) = \sum_{k \ge 2} c_{(k)} + \log_2\bigl(1 + a_{(1)} \max(S_1, 0)\bigr),
          \qquad S_{k-1} = 2^{-c_{(k)}} (S_k + 1/a_{(k)}) - 1/a_{(k)},\; S_G = P_{\max},

``-inf`` unless :math:`S_1 \ge (2^{c_{(1)}} - 1)/a_{(1)}` and :math:`S_1 \ge 0`
(:mod:`planner.power`, eq. ``optmiationproblempowermain``).  With equal minimum rates
(``uniform``) no requirement follows its group through the sort, as in
:func:`planner.power.slot_scorer`'s ``uniform``.
"""

from __future__ import annotations

import math

import numpy as np

from planner import _jit
from planner.model import BoolArray, FloatArray, IntArray

#: The layout of a kernel's ``scorer`` constants: every minimum rate equal (1.0) or not
#: (0.0), that rate with the QoS margin (0 when none), ``2^-rate``, ``2^rate - 1``, the power
#: budget (W) and :data:`planner.power.QOS_MARGIN_BPS_HZ`.
SCORER = ("uniform", "rate", "keep", "grow", "budget_w", "margin")


@_jit.kernel
def _uniform_parts(a: FloatArray, scorer: FloatArray) -> tuple[float, int, bool]:
    """Equal minimum rates: sort ``a (G,)`` in place, strongest first, and return the
    argument of the strongest group's ``log2``, the number of other groups served and
    whether the point is feasible (the value is ``served * rate + log2(arg)``)."""
    n = a.shape[0]
    keep, grow, budget = scorer[2], scorer[3], scorer[4]
    # Odd-even transposition, largest first, without branches (the sorted values do not
    # depend on the algorithm): a handful of groups in random order.
    for r in range(n):
        for i in range(r % 2, n - 1, 2):
            x, y = a[i], a[i + 1]
            a[i] = x if x > y else y
            a[i + 1] = y if x > y else x
    total = budget
    served = 0
    for k in range(n - 1, 0, -1):
        if a[k] > 0.0:
            inv = 1.0 / a[k]
            total = keep * (total + inv) - inv
            served += 1
    inv0 = 1.0 / a[0] if a[0] > 0.0 else 0.0
    feasible = total >= grow * inv0 and total >= 0.0
    return 1.0 + a[0] * max(total, 0.0), served, feasible


@_jit.kernel
def _log_value(arg: float, served: int, feasible: bool, rate: float) -> float:
    """The value from :func:`_uniform_parts`: ``served * rate + log2(arg)``, or ``-inf``."""
    return float(served * rate + math.log2(arg)) if feasible else -np.inf


@_jit.kernel
def scorer_parts(gains: FloatArray, scorer: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray]:
    """:func:`planner.power.slot_scorer` with equal minimum rates, but the ``log2``: for each
    row of ``gains (P, G)``, the argument of the strongest group's ``log2``, the rate of the
    others and whether the row is feasible (the caller takes numpy's ``log2``, the twin's)."""
    count, groups = gains.shape
    rate = scorer[1]
    arg, base = np.empty(count), np.empty(count)
    feasible = np.empty(count, dtype=np.bool_)
    a = np.empty(groups)
    for m in range(count):
        for g in range(groups):
            a[g] = gains[m, g]
        arg[m], served, feasible[m] = _uniform_parts(a, scorer)
        base[m] = served * rate
    return arg, base, feasible


@_jit.kernel
def grid_parts(
    users: FloatArray,
    present: BoolArray,
    channel: FloatArray,
    xs: FloatArray,
    ys: FloatArray,
    scorer: FloatArray,
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """:meth:`planner.online.slot_search.SlotValues.grid` with equal minimum rates, but
    the ``log2``: at the points ``(xs[k, a], ys[k, b])``, flattened ``(K * A * B,)``, the
    argument of the strongest group's ``log2``, the rate of the others and whether the point
    is feasible.  The caller takes numpy's ``log2`` (the twin's, to the bit).
    ``users (2, G, U)``, the other inputs as :func:`maximise_kernel`'s."""
    _, groups, size = users.shape
    rows, cols_a = xs.shape
    cols_b = ys.shape[1]
    h2, gamma0, rate = channel[0], channel[1], scorer[1]
    count = rows * cols_a * cols_b
    arg, base = np.empty(count), np.empty(count)
    feasible = np.empty(count, dtype=np.bool_)
    dx2 = np.empty((cols_a, groups, size))
    dy2 = np.empty((cols_b, groups, size))
    a = np.empty(groups)
    m = 0
    for k in range(rows):
        # The squared offsets per axis, as the twin's (the same floats), then summed x first.
        for i in range(cols_a):
            for g in range(groups):
                for u in range(size):
                    d = users[0, g, u] - xs[k, i]
                    dx2[i, g, u] = d * d
        for j in range(cols_b):
            for g in range(groups):
                for u in range(size):
                    d = users[1, g, u] - ys[k, j]
                    dy2[j, g, u] = d * d
        for i in range(cols_a):
            for j in range(cols_b):
                for g in range(groups):
                    worst = -np.inf
                    for u in range(size):
                        worst = max(worst, dx2[i, g, u] + dy2[j, g, u])
                    a[g] = gamma0 / (h2 + worst) if present[g] else 0.0
                arg[m], served, feasible[m] = _uniform_parts(a, scorer)
                base[m] = served * rate
                m += 1
    return arg, base, feasible


@_jit.kernel
def _value(a: FloatArray, order: FloatArray, rates: FloatArray, scorer: FloatArray) -> float:
    """The slot value of the gains ``a (G,)`` (sorted in place, strongest first);
    ``order (G,)`` is scratch space for the general case's permutation; ``scorer`` is
    :data:`SCORER`'s constants."""
    n = a.shape[0]
    uniform, rate, budget, margin = scorer[0] != 0.0, scorer[1], scorer[4], scorer[5]
    if uniform:
        return _log_value(*_uniform_parts(a, scorer), rate)
    # General requirements: a stable sort of the groups by gain, strongest first
    # (``np.argsort(-a, kind="stable")``), carrying each group's rate.
    for i in range(n):
        order[i] = rates[i]
    for i in range(1, n):
        x, c = a[i], order[i]
        j = i - 1
        while j >= 0 and a[j] < x:
            a[j + 1] = a[j]
            order[j + 1] = order[j]
            j -= 1
        a[j + 1] = x
        order[j + 1] = c
    for k in range(n):
        c = order[k] if a[k] > 0.0 else 0.0
        order[k] = c + margin if c > 0.0 else 0.0
    total = budget
    for k in range(n - 1, 0, -1):
        inv = 1.0 / a[k] if a[k] > 0.0 else 0.0
        total = 2.0 ** (-order[k]) * (total + inv) - inv
    inv0 = 1.0 / a[0] if a[0] > 0.0 else 0.0
    if not (total >= (2.0 ** order[0] - 1.0) * inv0 and total >= 0.0):
        return -np.inf
    # numpy's order of the sum over the last axis: the first term plus the rest from 0.
    rest = 0.0
    for k in range(2, n):
        rest += order[k]
    required = order[1] + rest if n > 1 else 0.0
    return required + math.log2(1.0 + a[0] * max(total, 0.0))


@_jit.kernel
def _box_gains(
    x: float,
    y: float,
    hx: float,
    hy: float,
    users: FloatArray,
    present: BoolArray,
    channel: FloatArray,
    a: FloatArray,
) -> None:
    """``a (G,)``: the worst-user gains over the box ``[x -+ hx] x [y -+ hy]`` (at the point
    when both half-widths are 0), as :meth:`planner.online.slot_search._Prepared.gains`.

    The kernels call this and :func:`_uniform_parts` directly from their loops, not through
    a function that calls them: each nested call of a compiled function with arrays costs
    reference counts, several times the arithmetic here."""
    _, groups, count = users.shape
    h2, gamma0 = channel[0], channel[1]
    for g in range(groups):
        a[g] = 0.0
        if present[g]:
            worst = -np.inf
            for u in range(count):
                dx = max(abs(users[0, g, u] - x) - hx, 0.0)
                dy = max(abs(users[1, g, u] - y) - hy, 0.0)
                worst = max(worst, dx * dx + dy * dy)
            a[g] = gamma0 / (h2 + worst)


@_jit.kernel
def _holds_box(x0: float, y0: float, x1: float, y1: float, disks: FloatArray) -> bool:
    """:meth:`planner.online.slot_search._Prepared.holds_box`."""
    for d in range(disks.shape[1]):
        cx, cy, r = disks[0, d], disks[1, d], disks[2, d]
        dx = max(cx - x0, x1 - cx)
        dy = max(cy - y0, y1 - cy)
        if dx * dx + dy * dy > r * r * (1.0 - 1e-9):
            return False
    return True


@_jit.kernel
def _inside(x: float, y: float, disks: FloatArray) -> bool:
    """:meth:`planner.online.slot_search._Prepared.inside` of one point."""
    for d in range(disks.shape[1]):
        dx = x - disks[0, d]
        dy = y - disks[1, d]
        r = disks[2, d]
        if not dx * dx + dy * dy <= r * r:
            return False
    return True


@_jit.kernel
def binding_disks(
    centres: FloatArray, radii: FloatArray, box: FloatArray, grow_m: float, projects: bool
) -> FloatArray:
    """:func:`planner.online.slot_search._binding_disks`, the kept disks as ``(3, D)``: the centres'
    x, y and the radii (``centres (D, 2)``, ``radii (D,)``, ``box (4,)``)."""
    count = radii.shape[0]
    keep = np.ones(count, dtype=np.bool_)
    corners = np.empty((4, 2))
    for i in range(2):
        for j in range(2):
            corners[2 * i + j, 0] = box[0] - grow_m if i == 0 else box[2] + grow_m
            corners[2 * i + j, 1] = box[1] - grow_m if j == 0 else box[3] + grow_m
    kept = 0
    for d in range(count):
        cx, cy = centres[d, 0], centres[d, 1]
        inner = radii[d] * (1.0 - 1e-9)
        held = True
        for k in range(4 + d):  # the grown box's corners, then the centres before d
            x, y = corners[k, 0], corners[k, 1]
            if k >= 4:
                x, y = centres[k - 4, 0], centres[k - 4, 1]
            if not (x - cx) ** 2 + (y - cy) ** 2 <= inner**2:
                held = False
                break
        if not held:
            for e in range(count):
                if e == d or not keep[e] or (projects and e > d):
                    continue
                if math.hypot(centres[e, 0] - cx, centres[e, 1] - cy) + radii[e] <= inner:
                    held = True
                    break
        keep[d] = not held
        kept += not held
    out = np.empty((3, kept))
    m = 0
    for d in range(count):
        if keep[d]:
            out[0, m], out[1, m], out[2, m] = centres[d, 0], centres[d, 1], radii[d]
            m += 1
    return out


@_jit.kernel
def maximise_kernel(
    users: FloatArray,
    present: BoolArray,
    channel: FloatArray,
    rates: FloatArray,
    scorer: FloatArray,
    centres: FloatArray,
    radii_m: FloatArray,
    box: FloatArray,
    grid: IntArray,
    gaps: FloatArray,
    limits: IntArray,
) -> FloatArray:
    """:func:`planner.online.slot_search.maximise_one`: ``[x, y, value, upper]`` (NaN point and
    ``-inf`` value when nothing is feasible).

    ``users (2, G, U)``, ``present (G,)``, ``channel``: ``[H^2, gamma0]``, ``rates (G,)``,
    ``scorer`` (:data:`SCORER`), the disks' ``centres (D, 2)`` and ``radii_m (D,)``, ``box``,
    ``grid``: the initial cells per axis, ``gaps``: ``[rel_gap, abs_gap]``, ``limits``:
    ``[max_depth, max_cells, split]``.
    """
    a = np.empty(users.shape[1])
    order = np.empty(users.shape[1])
    nx, ny = grid[0], grid[1]
    rel_gap, abs_gap = gaps[0], gaps[1]
    max_depth, max_cells, split = limits[0], limits[1], limits[2]
    uniform, rate = scorer[0] != 0.0, scorer[1]
    disks = binding_disks(centres, radii_m, box, 0.0, True)
    cx, cy, radii = disks[0], disks[1], disks[2]
    r2 = radii * radii
    span_x, span_y = box[2] - box[0], box[3] - box[1]
    count = nx * ny
    px = np.empty(count)
    py = np.empty(count)
    for i in range(nx):
        for j in range(ny):
            px[i * ny + j] = box[0] + (i + 0.5) / nx * span_x
            py[i * ny + j] = box[1] + (j + 0.5) / ny * span_y
    half_x, half_y = span_x / (2 * nx), span_y / (2 * ny)
    kids = split * split
    ticks = np.empty(split)
    for i in range(split):
        ticks[i] = 2.0 * i - (split - 1)
    lower, dropped, remaining = -np.inf, -np.inf, -np.inf
    best_x, best_y = np.nan, np.nan
    for _ in range(max_depth):
        count = px.shape[0]
        lo_x, lo_y, hi_x, hi_y = np.inf, np.inf, -np.inf, -np.inf
        for i in range(count):
            lo_x, hi_x = min(lo_x, px[i]), max(hi_x, px[i])
            lo_y, hi_y = min(lo_y, py[i]), max(hi_y, py[i])
        lo_x, lo_y, hi_x, hi_y = lo_x - half_x, lo_y - half_y, hi_x + half_x, hi_y + half_y
        interior = _holds_box(lo_x, lo_y, hi_x, hi_y, disks)
        upper = np.empty(count)
        meets = np.empty(count, dtype=np.bool_)
        found, best_v, bx, by = False, -np.inf, np.nan, np.nan
        for i in range(count):
            x, y = px[i], py[i]
            _box_gains(x, y, half_x, half_y, users, present, channel, a)
            if uniform:
                upper[i] = _log_value(*_uniform_parts(a, scorer), rate)
            else:
                upper[i] = _value(a, order, rates, scorer)
            meets[i] = True
            ok = True
            if not interior:
                for d in range(cx.shape[0]):
                    gx = max(abs(cx[d] - px[i]) - half_x, 0.0)
                    gy = max(abs(cy[d] - py[i]) - half_y, 0.0)
                    if not gx * gx + gy * gy <= r2[d]:
                        meets[i] = False
                        break
                # The probe: one pass of radial projections onto the disks.
                for d in range(cx.shape[0]):
                    ox, oy = x - cx[d], y - cy[d]
                    dist = math.sqrt(ox * ox + oy * oy)
                    if dist > radii[d]:
                        scale = radii[d] * (1.0 - 1e-12) / max(dist, 1e-300)
                        x, y = cx[d] + ox * scale, cy[d] + oy * scale
                ok = meets[i] and _inside(x, y, disks)
            if ok:
                _box_gains(x, y, 0.0, 0.0, users, present, channel, a)
                if uniform:
                    value = _log_value(*_uniform_parts(a, scorer), rate)
                else:
                    value = _value(a, order, rates, scorer)
                # The first largest value, as numpy's argmax.
                if not found or value > best_v:
                    found, best_v, bx, by = True, value, x, y
        if found and best_v > lower:
            lower, best_x, best_y = best_v, bx, by
        tolerance = max(abs_gap, rel_gap * abs(lower if np.isfinite(lower) else 0.0))
        live = 0
        remaining = -np.inf
        active = np.empty(count, dtype=np.bool_)
        for i in range(count):
            active[i] = meets[i] and upper[i] > lower + tolerance
            if active[i]:
                live += 1
                remaining = max(remaining, upper[i])
            elif meets[i]:
                dropped = max(dropped, upper[i])
        if live == 0:
            remaining = -np.inf
            break
        if live * kids > max_cells:
            # np.flatnonzero, as a loop: its implementation lives in numba.np.arraymath,
            # whose import (scipy.linalg for BLAS) would cost every fresh process that
            # loads this kernel from the cache about 0.3 s (issue 22)
            idx = np.empty(live, dtype=np.int64)
            k = 0
            for i in range(count):
                if active[i]:
                    idx[k] = i
                    k += 1
            ranked = idx[np.argsort(-upper[idx], kind="mergesort")]
            for i in ranked[max_cells // kids :]:
                active[i] = False
                dropped = max(dropped, upper[i])
            live = max_cells // kids
        half_x, half_y = half_x / split, half_y / split
        nxt_x = np.empty(live * kids)
        nxt_y = np.empty(live * kids)
        m = 0
        for i in range(count):
            if not active[i]:
                continue
            for s in range(split):
                for t in range(split):
                    nxt_x[m] = px[i] + ticks[s] * half_x
                    nxt_y[m] = py[i] + ticks[t] * half_y
                    m += 1
        px, py = nxt_x, nxt_y
    out = np.empty(4)
    out[0], out[1], out[2] = best_x, best_y, lower
    out[3] = max(lower, dropped, remaining)
    return out


@_jit.kernel
def polish_kernel(
    users: FloatArray,
    present: BoolArray,
    channel: FloatArray,
    rates: FloatArray,
    scorer: FloatArray,
    point: FloatArray,
    ticks: FloatArray,
    zoom: FloatArray,
    centres: FloatArray,
    radii_m: FloatArray,
    iterations: int,
) -> FloatArray:
    """:func:`planner.online.slot_search.polish_one`: ``[x, y, value]``;
    ``zoom``: ``[step, shrink]``, the other inputs as :func:`maximise_kernel`'s."""
    around = np.array([point[0], point[1], point[0], point[1]])
    disks = binding_disks(centres, radii_m, around, 3.0 * zoom[0], True)
    a = np.empty(users.shape[1])
    order = np.empty(users.shape[1])
    step, shrink = zoom[0], zoom[1]
    uniform, rate = scorer[0] != 0.0, scorer[1]
    x, y, value = point[0], point[1], -np.inf
    k = ticks.shape[0]
    for _ in range(iterations):
        check = not _holds_box(x - step, y - step, x + step, y + step, disks)
        best_v, best_x, best_y = -np.inf, np.nan, np.nan
        first = True
        for i in range(k):
            for j in range(k):
                qx, qy = x + step * ticks[i], y + step * ticks[j]
                _box_gains(qx, qy, 0.0, 0.0, users, present, channel, a)
                if uniform:
                    v = _log_value(*_uniform_parts(a, scorer), rate)
                else:
                    v = _value(a, order, rates, scorer)
                if check and not _inside(qx, qy, disks):
                    v = -np.inf
                if first or v > best_v:
                    best_v, best_x, best_y = v, qx, qy
                    first = False
        if best_v > value:
            x, y, value = best_x, best_y, best_v
        step *= shrink
    out = np.empty(3)
    out[0], out[1], out[2] = x, y, value
    return out
