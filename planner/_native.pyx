# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True
# cython: initializedcheck=False, nonecheck=False, infer_types=False
r"""The kernels a plain ``global`` plan calls, as a C extension module (issue 22).

Each function here is the numba kernel of the same name (:data:`KERNELS` maps the
kernel's ``module.name`` to it) written again in Cython: the same loops in the same order,
the same operations on the same operands, compiled without fast-math and without FMA
contraction (``setup.py``: ``-ffp-contract=off``, ``-fno-fast-math``), so that the floats
are those of the numba kernel to the bit.  The rules that keeps:

* ``max(a, b)`` and ``min(a, b)`` are Python's (and numba's): ``b`` only if ``b > a``
  (``b < a``), so a NaN in ``b`` never wins (:func:`_pymax`); ``np.maximum`` propagates a
  NaN (:func:`_npmax`);
* ``2.0 ** x`` is ``exp2(x)`` and ``math.log2`` is ``log2``: the C library's, as LLVM
  lowers numba's (``x ** 2`` is ``x * x``);
* an ``argmax`` is the first maximum, a stable sort is a merge sort.

It is loaded like any extension module (no compiler, no cache), so a fresh process pays
about a millisecond for it, against numba's import and cache loading (0.3-0.4 s).
:mod:`planner._jit` dispatches to it; ``tests/planner/test_native.py`` compares every
function with its numba kernel bit for bit.
"""

from libc.math cimport INFINITY, NAN, atan2, exp2, fabs, hypot, isfinite, isnan, log2, sqrt
from libc.stdlib cimport free, malloc, qsort

import numpy as np

ctypedef Py_ssize_t idx_t
ctypedef long long i64
# numpy's bool arrays (buffer format '?') are read and written through one-byte views.
ctypedef unsigned char u8


cdef inline double _pymax(double a, double b) noexcept nogil:
    """Python's ``max(a, b)``: ``b`` only if it is larger."""
    return b if b > a else a


cdef inline double _pymin(double a, double b) noexcept nogil:
    """Python's ``min(a, b)``: ``b`` only if it is smaller."""
    return b if b < a else a


cdef inline double _npmax(double a, double b) noexcept nogil:
    """``np.maximum`` of two floats: NaN if ``a`` is NaN, else the larger (``b`` on a tie)."""
    if isnan(a) or a > b:
        return a
    return b


cdef inline u8[::1] _bytes(object flags):
    """A bool array's one-byte view (numpy bools are 0 or 1)."""
    return flags.view(np.uint8)


cdef inline const u8[:] _cbytes(object flags):
    return flags.view(np.uint8)


cdef inline const u8[:, :] _cbytes2(object flags):
    return flags.view(np.uint8)


# ----------------------------------------------------------------- planner._slot_kernels


cdef inline double _uniform_parts(
    double* a, idx_t n, double keep, double grow, double budget, i64* served, bint* feasible
) noexcept nogil:
    """``_uniform_parts``: sorts ``a`` in place, returns the ``log2`` argument."""
    cdef idx_t r, i, k
    cdef double x, y, total, inv, inv0
    cdef i64 count = 0
    for r in range(n):
        i = r % 2
        while i < n - 1:
            x = a[i]
            y = a[i + 1]
            a[i] = x if x > y else y
            a[i + 1] = y if x > y else x
            i += 2
    total = budget
    for k in range(n - 1, 0, -1):
        if a[k] > 0.0:
            inv = 1.0 / a[k]
            total = keep * (total + inv) - inv
            count += 1
    inv0 = 1.0 / a[0] if a[0] > 0.0 else 0.0
    feasible[0] = total >= grow * inv0 and total >= 0.0
    served[0] = count
    return 1.0 + a[0] * _pymax(total, 0.0)


cdef inline double _uniform_value(double* a, idx_t n, const double[:] scorer) noexcept nogil:
    """``_log_value(*_uniform_parts(a, scorer), rate)``."""
    cdef i64 served
    cdef bint feasible
    cdef double arg = _uniform_parts(a, n, scorer[2], scorer[3], scorer[4], &served, &feasible)
    if feasible:
        return served * scorer[1] + log2(arg)
    return -INFINITY


def scorer_parts(const double[:, :] gains, const double[:] scorer):
    """``planner._slot_kernels.scorer_parts``."""
    cdef idx_t count = gains.shape[0], groups = gains.shape[1], m, g
    cdef double rate = scorer[1]
    cdef i64 served
    cdef bint ok
    arg_a = np.empty(count)
    base_a = np.empty(count)
    feasible_a = np.empty(count, dtype=np.bool_)
    cdef double[::1] arg = arg_a, base = base_a
    cdef u8[::1] feasible = _bytes(feasible_a)
    cdef double* a = <double*>malloc(max(groups, 1) * sizeof(double))
    with nogil:
        for m in range(count):
            for g in range(groups):
                a[g] = gains[m, g]
            arg[m] = _uniform_parts(a, groups, scorer[2], scorer[3], scorer[4], &served, &ok)
            feasible[m] = ok
            base[m] = served * rate
    free(a)
    return arg_a, base_a, feasible_a


cdef double _value(double* a, double* order, idx_t n, const double[:] rates,
                   const double[:] scorer) noexcept nogil:
    """``_value``: the slot value of the gains ``a`` (sorted in place)."""
    cdef bint uniform = scorer[0] != 0.0
    cdef double budget = scorer[4], margin = scorer[5]
    cdef idx_t i, j, k
    cdef double x, c, total, inv, inv0, rest, required
    if uniform:
        return _uniform_value(a, n, scorer)
    for i in range(n):
        order[i] = rates[i]
    for i in range(1, n):
        x = a[i]
        c = order[i]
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
        total = exp2(-order[k]) * (total + inv) - inv
    inv0 = 1.0 / a[0] if a[0] > 0.0 else 0.0
    if not (total >= (exp2(order[0]) - 1.0) * inv0 and total >= 0.0):
        return -INFINITY
    rest = 0.0
    for k in range(2, n):
        rest += order[k]
    required = order[1] + rest if n > 1 else 0.0
    return required + log2(1.0 + a[0] * _pymax(total, 0.0))


cdef inline void _box_gains(double x, double y, double hx, double hy, const double[:, :, :] users,
                            const u8[:] present, double h2, double gamma0,
                            double* a) noexcept nogil:
    """``_box_gains``: the worst-user gains over a box (a point when ``hx = hy = 0``)."""
    cdef idx_t groups = users.shape[1], count = users.shape[2], g, u
    cdef double worst, dx, dy
    for g in range(groups):
        a[g] = 0.0
        if present[g]:
            worst = -INFINITY
            for u in range(count):
                dx = _pymax(fabs(users[0, g, u] - x) - hx, 0.0)
                dy = _pymax(fabs(users[1, g, u] - y) - hy, 0.0)
                worst = _pymax(worst, dx * dx + dy * dy)
            a[g] = gamma0 / (h2 + worst)


cdef struct Disks:
    idx_t count
    double* x
    double* y
    double* r


cdef inline bint _holds_box(double x0, double y0, double x1, double y1, Disks* disks) noexcept nogil:
    cdef idx_t d
    cdef double cx, cy, r, dx, dy
    for d in range(disks.count):
        cx = disks.x[d]
        cy = disks.y[d]
        r = disks.r[d]
        dx = _pymax(cx - x0, x1 - cx)
        dy = _pymax(cy - y0, y1 - cy)
        if dx * dx + dy * dy > r * r * (1.0 - 1e-9):
            return False
    return True


cdef inline bint _inside(double x, double y, Disks* disks) noexcept nogil:
    cdef idx_t d
    cdef double dx, dy, r
    for d in range(disks.count):
        dx = x - disks.x[d]
        dy = y - disks.y[d]
        r = disks.r[d]
        if not dx * dx + dy * dy <= r * r:
            return False
    return True


cdef int _binding_disks(const double[:, :] centres, const double[:] radii, double* box,
                        double grow_m, bint projects, Disks* out) noexcept nogil:
    """``binding_disks`` into ``out`` (its arrays malloc'ed: :func:`_free_disks`)."""
    cdef idx_t count = radii.shape[0], d, e, k, i, j, kept = 0, m
    cdef double corners[8]
    cdef double cx, cy, inner, x, y
    cdef bint held
    cdef u8* keep = <u8*>malloc(max(count, 1))
    for i in range(count):
        keep[i] = 1
    for i in range(2):
        for j in range(2):
            corners[2 * (2 * i + j)] = box[0] - grow_m if i == 0 else box[2] + grow_m
            corners[2 * (2 * i + j) + 1] = box[1] - grow_m if j == 0 else box[3] + grow_m
    for d in range(count):
        cx = centres[d, 0]
        cy = centres[d, 1]
        inner = radii[d] * (1.0 - 1e-9)
        held = True
        for k in range(4 + d):
            x = corners[2 * k] if k < 4 else centres[k - 4, 0]
            y = corners[2 * k + 1] if k < 4 else centres[k - 4, 1]
            if not (x - cx) * (x - cx) + (y - cy) * (y - cy) <= inner * inner:
                held = False
                break
        if not held:
            for e in range(count):
                if e == d or not keep[e] or (projects and e > d):
                    continue
                if hypot(centres[e, 0] - cx, centres[e, 1] - cy) + radii[e] <= inner:
                    held = True
                    break
        keep[d] = not held
        kept += not held
    out.count = kept
    out.x = <double*>malloc(max(kept, 1) * sizeof(double))
    out.y = <double*>malloc(max(kept, 1) * sizeof(double))
    out.r = <double*>malloc(max(kept, 1) * sizeof(double))
    m = 0
    for d in range(count):
        if keep[d]:
            out.x[m] = centres[d, 0]
            out.y[m] = centres[d, 1]
            out.r[m] = radii[d]
            m += 1
    free(keep)
    return 0


cdef inline void _free_disks(Disks* disks) noexcept nogil:
    free(disks.x)
    free(disks.y)
    free(disks.r)


cdef void _stable_sort_desc(i64* idx, idx_t n, double* key, i64* tmp) noexcept nogil:
    """``idx[np.argsort(-key[idx], kind="mergesort")]`` in place: a stable merge sort."""
    cdef idx_t width = 1, lo, mid, hi, a, b, k
    cdef i64* src = idx
    cdef i64* dst = tmp
    cdef i64* swap
    while width < n:
        lo = 0
        while lo < n:
            mid = min(lo + width, n)
            hi = min(lo + 2 * width, n)
            a = lo
            b = mid
            k = lo
            while a < mid and b < hi:
                # the right run's element goes first only if strictly ahead (stable)
                if -key[src[b]] < -key[src[a]]:
                    dst[k] = src[b]
                    b += 1
                else:
                    dst[k] = src[a]
                    a += 1
                k += 1
            while a < mid:
                dst[k] = src[a]
                a += 1
                k += 1
            while b < hi:
                dst[k] = src[b]
                b += 1
                k += 1
            lo += 2 * width
        swap = src
        src = dst
        dst = swap
        width *= 2
    if src != idx:
        for k in range(n):
            idx[k] = src[k]


def maximise_kernel(
    const double[:, :, :] users,
    present_a,
    const double[:] channel,
    const double[:] rates,
    const double[:] scorer,
    const double[:, :] centres,
    const double[:] radii_m,
    const double[:] box_v,
    const i64[:] grid,
    const double[:] gaps,
    const i64[:] limits,
):
    """``planner._slot_kernels.maximise_kernel``: ``[x, y, value, upper]``."""
    cdef const u8[:] present = _cbytes(present_a)
    cdef idx_t groups = users.shape[1]
    cdef i64 nx = grid[0], ny = grid[1]
    cdef double rel_gap = gaps[0], abs_gap = gaps[1]
    cdef i64 max_depth = limits[0], max_cells = limits[1], split = limits[2]
    cdef bint uniform = scorer[0] != 0.0
    cdef double h2 = channel[0], gamma0 = channel[1]
    cdef double box[4]
    cdef Disks disks
    cdef idx_t i, j, d, s, t, m, k, count, live, n_keep
    cdef i64 kids = split * split, depth
    cdef double span_x, span_y, half_x, half_y, lower, dropped, remaining, best_x, best_y
    cdef double lo_x, lo_y, hi_x, hi_y, best_v, bx, by, x, y, ox, oy, dist, scale, value
    cdef double gx, gy, tolerance
    cdef bint interior, found, ok
    cdef double* a = <double*>malloc(max(groups, 1) * sizeof(double))
    cdef double* order = <double*>malloc(max(groups, 1) * sizeof(double))
    cdef double* r2
    cdef double* px
    cdef double* py
    cdef double* nxt_x
    cdef double* nxt_y
    cdef double* ticks = <double*>malloc(max(split, 1) * sizeof(double))
    cdef double* upper
    cdef u8* meets
    cdef u8* active
    cdef i64* idx
    cdef i64* tmp
    out_a = np.empty(4)
    cdef double[::1] out = out_a
    with nogil:
        for i in range(4):
            box[i] = box_v[i]
        _binding_disks(centres, radii_m, box, 0.0, True, &disks)
        r2 = <double*>malloc(max(disks.count, 1) * sizeof(double))
        for d in range(disks.count):
            r2[d] = disks.r[d] * disks.r[d]
        span_x = box[2] - box[0]
        span_y = box[3] - box[1]
        count = nx * ny
        px = <double*>malloc(max(count, 1) * sizeof(double))
        py = <double*>malloc(max(count, 1) * sizeof(double))
        for i in range(nx):
            for j in range(ny):
                px[i * ny + j] = box[0] + (i + 0.5) / nx * span_x
                py[i * ny + j] = box[1] + (j + 0.5) / ny * span_y
        half_x = span_x / (2 * nx)
        half_y = span_y / (2 * ny)
        for i in range(split):
            ticks[i] = 2.0 * i - (split - 1)
        lower = -INFINITY
        dropped = -INFINITY
        remaining = -INFINITY
        best_x = NAN
        best_y = NAN
        for depth in range(max_depth):
            lo_x = INFINITY
            lo_y = INFINITY
            hi_x = -INFINITY
            hi_y = -INFINITY
            for i in range(count):
                lo_x = _pymin(lo_x, px[i])
                hi_x = _pymax(hi_x, px[i])
                lo_y = _pymin(lo_y, py[i])
                hi_y = _pymax(hi_y, py[i])
            lo_x = lo_x - half_x
            lo_y = lo_y - half_y
            hi_x = hi_x + half_x
            hi_y = hi_y + half_y
            interior = _holds_box(lo_x, lo_y, hi_x, hi_y, &disks)
            upper = <double*>malloc(max(count, 1) * sizeof(double))
            meets = <u8*>malloc(max(count, 1))
            found = False
            best_v = -INFINITY
            bx = NAN
            by = NAN
            for i in range(count):
                x = px[i]
                y = py[i]
                _box_gains(x, y, half_x, half_y, users, present, h2, gamma0, a)
                if uniform:
                    upper[i] = _uniform_value(a, groups, scorer)
                else:
                    upper[i] = _value(a, order, groups, rates, scorer)
                meets[i] = True
                ok = True
                if not interior:
                    for d in range(disks.count):
                        gx = _pymax(fabs(disks.x[d] - px[i]) - half_x, 0.0)
                        gy = _pymax(fabs(disks.y[d] - py[i]) - half_y, 0.0)
                        if not gx * gx + gy * gy <= r2[d]:
                            meets[i] = False
                            break
                    for d in range(disks.count):
                        ox = x - disks.x[d]
                        oy = y - disks.y[d]
                        dist = sqrt(ox * ox + oy * oy)
                        if dist > disks.r[d]:
                            scale = disks.r[d] * (1.0 - 1e-12) / _pymax(dist, 1e-300)
                            x = disks.x[d] + ox * scale
                            y = disks.y[d] + oy * scale
                    ok = meets[i] and _inside(x, y, &disks)
                if ok:
                    _box_gains(x, y, 0.0, 0.0, users, present, h2, gamma0, a)
                    if uniform:
                        value = _uniform_value(a, groups, scorer)
                    else:
                        value = _value(a, order, groups, rates, scorer)
                    if not found or value > best_v:
                        found = True
                        best_v = value
                        bx = x
                        by = y
            if found and best_v > lower:
                lower = best_v
                best_x = bx
                best_y = by
            tolerance = _pymax(abs_gap, rel_gap * fabs(lower if isfinite(lower) else 0.0))
            live = 0
            remaining = -INFINITY
            active = <u8*>malloc(max(count, 1))
            for i in range(count):
                active[i] = meets[i] and upper[i] > lower + tolerance
                if active[i]:
                    live += 1
                    remaining = _pymax(remaining, upper[i])
                elif meets[i]:
                    dropped = _pymax(dropped, upper[i])
            if live == 0:
                remaining = -INFINITY
                free(upper)
                free(meets)
                free(active)
                break
            if live * kids > max_cells:
                idx = <i64*>malloc(live * sizeof(i64))
                tmp = <i64*>malloc(live * sizeof(i64))
                k = 0
                for i in range(count):
                    if active[i]:
                        idx[k] = i
                        k += 1
                _stable_sort_desc(idx, live, upper, tmp)
                n_keep = max_cells // kids
                for k in range(n_keep, live):
                    active[idx[k]] = False
                    dropped = _pymax(dropped, upper[idx[k]])
                free(idx)
                free(tmp)
                live = n_keep
            half_x = half_x / split
            half_y = half_y / split
            nxt_x = <double*>malloc(max(live * kids, 1) * sizeof(double))
            nxt_y = <double*>malloc(max(live * kids, 1) * sizeof(double))
            m = 0
            for i in range(count):
                if not active[i]:
                    continue
                for s in range(split):
                    for t in range(split):
                        nxt_x[m] = px[i] + ticks[s] * half_x
                        nxt_y[m] = py[i] + ticks[t] * half_y
                        m += 1
            free(px)
            free(py)
            px = nxt_x
            py = nxt_y
            count = live * kids
            free(upper)
            free(meets)
            free(active)
        out[0] = best_x
        out[1] = best_y
        out[2] = lower
        out[3] = _pymax(_pymax(lower, dropped), remaining)
        free(px)
        free(py)
        free(r2)
        _free_disks(&disks)
    free(a)
    free(order)
    free(ticks)
    return out_a


def polish_kernel(
    const double[:, :, :] users,
    present_a,
    const double[:] channel,
    const double[:] rates,
    const double[:] scorer,
    const double[:] point,
    const double[:] ticks,
    const double[:] zoom,
    const double[:, :] centres,
    const double[:] radii_m,
    i64 iterations,
):
    """``planner._slot_kernels.polish_kernel``: ``[x, y, value]``."""
    cdef const u8[:] present = _cbytes(present_a)
    cdef idx_t groups = users.shape[1], k = ticks.shape[0], i, j
    cdef double around[4]
    cdef Disks disks
    cdef double step = zoom[0], shrink = zoom[1], h2 = channel[0], gamma0 = channel[1]
    cdef bint uniform = scorer[0] != 0.0, check, first
    cdef double x, y, value, best_v, best_x, best_y, qx, qy, v
    cdef i64 it
    cdef double* a = <double*>malloc(max(groups, 1) * sizeof(double))
    cdef double* order = <double*>malloc(max(groups, 1) * sizeof(double))
    out_a = np.empty(3)
    cdef double[::1] out = out_a
    with nogil:
        around[0] = point[0]
        around[1] = point[1]
        around[2] = point[0]
        around[3] = point[1]
        _binding_disks(centres, radii_m, around, 3.0 * zoom[0], True, &disks)
        x = point[0]
        y = point[1]
        value = -INFINITY
        for it in range(iterations):
            check = not _holds_box(x - step, y - step, x + step, y + step, &disks)
            best_v = -INFINITY
            best_x = NAN
            best_y = NAN
            first = True
            for i in range(k):
                for j in range(k):
                    qx = x + step * ticks[i]
                    qy = y + step * ticks[j]
                    _box_gains(qx, qy, 0.0, 0.0, users, present, h2, gamma0, a)
                    if uniform:
                        v = _uniform_value(a, groups, scorer)
                    else:
                        v = _value(a, order, groups, rates, scorer)
                    if check and not _inside(qx, qy, &disks):
                        v = -INFINITY
                    if first or v > best_v:
                        best_v = v
                        best_x = qx
                        best_y = qy
                        first = False
            if best_v > value:
                x = best_x
                y = best_y
                value = best_v
            step *= shrink
        out[0] = x
        out[1] = y
        out[2] = value
        _free_disks(&disks)
    free(a)
    free(order)
    return out_a


# ----------------------------------------------------------------- planner.lattice._kernels


cdef inline idx_t _first_max(double* row, idx_t n) noexcept nogil:
    """``np.argmax(row)``: the first maximum, or the first NaN."""
    cdef double best = -INFINITY, v
    cdef idx_t arg = 0, j
    for j in range(n):
        v = row[j]
        if isnan(v):
            return j
        if v > best:
            best = v
            arg = j
    return arg


cdef inline idx_t _masked_first_max(double* score, u8* mask, idx_t n, double* value) noexcept nogil:
    """``np.argmax`` of ``np.where(mask, score, -inf)``, the value there in ``value``."""
    cdef double best = -INFINITY, v
    cdef idx_t arg = 0, j
    for j in range(n):
        v = score[j] if mask[j] else -INFINITY
        if isnan(v):
            value[0] = v
            return j
        if v > best:
            best = v
            arg = j
    value[0] = best
    return arg


def tube_round_many(const double[:, :, :, :] cand, const double[:, :, :] vals,
                    const double[:] start, const double[:] end, double step):
    """``planner.lattice._kernels.tube_round_many``: ``(path, found)``."""
    cdef idx_t batch = vals.shape[0], k_slots = vals.shape[1], m = vals.shape[2]
    cdef idx_t b, i, j, k, pick, arg
    cdef double limit = step * step, dx, dy, xi, yi, best
    path_a = np.empty((batch, k_slots, 2))
    found_a = np.zeros(batch, dtype=np.bool_)
    cdef double[:, :, ::1] path = path_a
    cdef u8[::1] found = _bytes(found_a)
    cdef idx_t* back = <idx_t*>malloc(max(k_slots * m, 1) * sizeof(idx_t))
    cdef double* score = <double*>malloc(max(m, 1) * sizeof(double))
    cdef double* nxt = <double*>malloc(max(m, 1) * sizeof(double))
    cdef u8* linked = <u8*>malloc(max(m, 1))
    with nogil:
        for i in range(k_slots * m):
            back[i] = 0
        for b in range(batch):
            for i in range(m):
                dx = cand[b, 0, i, 0] - start[0]
                dy = cand[b, 0, i, 1] - start[1]
                score[i] = vals[b, 0, i] if sqrt(dx * dx + dy * dy) <= step else -INFINITY
            for k in range(1, k_slots):
                for i in range(m):
                    xi = cand[b, k, i, 0]
                    yi = cand[b, k, i, 1]
                    for j in range(m):
                        dx = xi - cand[b, k - 1, j, 0]
                        dy = yi - cand[b, k - 1, j, 1]
                        linked[j] = dx * dx + dy * dy <= limit
                    arg = _masked_first_max(score, linked, m, &best)
                    back[k * m + i] = arg
                    nxt[i] = best + vals[b, k, i]
                for i in range(m):
                    score[i] = nxt[i]
            for i in range(m):
                dx = cand[b, k_slots - 1, i, 0] - end[0]
                dy = cand[b, k_slots - 1, i, 1] - end[1]
                if not sqrt(dx * dx + dy * dy) <= step:
                    score[i] = -INFINITY
            pick = _first_max(score, m)
            found[b] = isfinite(score[pick])
            for k in range(k_slots - 1, -1, -1):
                path[b, k, 0] = cand[b, k, pick, 0]
                path[b, k, 1] = cand[b, k, pick, 1]
                pick = back[k * m + pick]
    free(back)
    free(score)
    free(nxt)
    free(linked)
    return path_a, found_a


cdef inline double _npmax_first(double u, double v) noexcept nogil:
    """``u if (u >= v or isnan(u)) else v`` (the sparse table's max)."""
    return u if (u >= v or isnan(u)) else v


def row_dilation(const double[:, :] values, const i64[:] widths, double[:, :] out):
    """``planner.lattice._kernels.row_dilation`` (``_row_maxima`` then ``_disk_at``)."""
    cdef idx_t n0 = values.shape[0], n1 = values.shape[1], nw = widths.shape[0]
    cdef idx_t top = 0, levels = 0, pad, width, i, j, p, d, wd, span, off, r, lvl
    cdef i64 half
    cdef double u, v, best
    cdef double* table
    cdef double* rows
    cdef u8* done
    with nogil:
        for d in range(nw):
            top = max(top, <idx_t>widths[d])
        while (1 << (levels + 1)) <= 2 * top + 1:
            levels += 1
        pad = top
        width = n1 + 2 * pad
        # table[a, i, p]: the max of the padded row i over [p, p + 2**a)
        table = <double*>malloc(max((levels + 1) * n0 * width, 1) * sizeof(double))
        for p in range((levels + 1) * n0 * width):
            table[p] = -INFINITY
        for i in range(n0):
            for j in range(n1):
                table[i * width + pad + j] = values[i, j]
        for lvl in range(1, levels + 1):
            half = 1 << (lvl - 1)
            for i in range(n0):
                for p in range(width - half):
                    u = table[((lvl - 1) * n0 + i) * width + p]
                    v = table[((lvl - 1) * n0 + i) * width + p + half]
                    table[(lvl * n0 + i) * width + p] = _npmax_first(u, v)
        rows = <double*>malloc(max((top + 1) * n0 * n1, 1) * sizeof(double))
        for p in range((top + 1) * n0 * n1):
            rows[p] = -INFINITY
        done = <u8*>malloc(top + 1)
        for p in range(top + 1):
            done[p] = 0
        for d in range(nw):
            wd = widths[d]
            if done[wd]:
                continue
            done[wd] = 1
            span = 2 * wd + 1
            lvl = 0
            while (1 << (lvl + 1)) <= span:
                lvl += 1
            off = span - (1 << lvl)
            for i in range(n0):
                for j in range(n1):
                    u = table[(lvl * n0 + i) * width + pad + j - wd]
                    v = table[(lvl * n0 + i) * width + pad + j - wd + off]
                    rows[(wd * n0 + i) * n1 + j] = _npmax_first(u, v)
        # _disk_at of every cell
        r = nw // 2
        for i in range(n0):
            for j in range(n1):
                best = -INFINITY
                for d in range(max(-r, -i), min(r, n0 - 1 - i) + 1):
                    v = rows[(widths[d + r] * n0 + i + d) * n1 + j]
                    if not (best >= v or isnan(best)):
                        best = v
                out[i, j] = best
        free(table)
        free(rows)
        free(done)


def worst_sq_distance(const double[:, :, :] points, const double[:, :, :, :] users):
    """``planner.lattice._kernels.worst_sq_distance``: ``(S, M, G)``."""
    cdef idx_t slots = points.shape[0], m = points.shape[1]
    cdef idx_t groups = users.shape[1], users_per = users.shape[2], s, i, g, u
    cdef double px, py, top, dx, dy, v
    out_a = np.empty((slots, m, groups))
    cdef double[:, :, ::1] out = out_a
    with nogil:
        for s in range(slots):
            for i in range(m):
                px = points[s, i, 0]
                py = points[s, i, 1]
                for g in range(groups):
                    top = -INFINITY
                    for u in range(users_per):
                        dx = users[s, g, u, 0] - px
                        dy = users[s, g, u, 1] - py
                        v = dx * dx + dy * dy
                        if not (top >= v or isnan(top)):
                            top = v
                    out[s, i, g] = top
    return out_a


# ----------------------------------------------------------------- planner.alternation


# planner.alternation._worst_users's margins, and math.pi
cdef double _RADIUS_MARGIN = 1e-6
cdef double _ROUND_MARGIN = 1e-12
cdef double _LENS_MARGIN = 1e-9
cdef double _ANGLE_MARGIN = 1e-9
cdef double _PI = 3.141592653589793


cdef double _lens_min(double gx, double gy, double* ca, double ra, double* cb,
                      double rb) noexcept nogil:
    """``_lens_min``: the minimum of ``gx x + gy y`` over the lens."""
    cdef double norm = sqrt(gx * gx + gy * gy)
    cdef double hx = gx / norm, hy = gy / norm, best = INFINITY
    cdef double c1x, c1y, r1, c2x, c2y, r2, qx, qy, ex, ey, value, dx, dy, d, a, h, ux, uy
    cdef double px, py, sign
    cdef int order, si
    for order in range(2):
        if order == 0:
            c1x, c1y, r1 = ca[0], ca[1], ra
            c2x, c2y, r2 = cb[0], cb[1], rb
        else:
            c1x, c1y, r1 = cb[0], cb[1], rb
            c2x, c2y, r2 = ca[0], ca[1], ra
        qx = c1x - r1 * hx
        qy = c1y - r1 * hy
        ex = qx - c2x
        ey = qy - c2y
        value = gx * qx + gy * qy
        if ex * ex + ey * ey <= r2 * r2 and value < best:
            best = value
    dx = cb[0] - ca[0]
    dy = cb[1] - ca[1]
    d = sqrt(dx * dx + dy * dy)
    if d > 0.0 and d <= ra + rb and d >= fabs(ra - rb):
        a = (ra * ra - rb * rb + d * d) / (2.0 * d)
        h = sqrt(_pymax(ra * ra - a * a, 0.0))
        ux = dx / d
        uy = dy / d
        for si in range(2):
            sign = 1.0 if si == 0 else -1.0
            px = ca[0] + a * ux - sign * h * uy
            py = ca[1] + a * uy + sign * h * ux
            value = gx * px + gy * py
            if value < best:
                best = value
    return best


cdef int _cmp_double(const void* a, const void* b) noexcept nogil:
    cdef double x = (<const double*>a)[0], y = (<const double*>b)[0]
    return (x > y) - (x < y)


def candidates_loop(
    const double[:, :, :] users_m,
    const double[:, :] points_m,
    wanted_a,
    double trust_radius_m,
    const double[:, :] centre_a,
    const double[:] radius_a,
    const double[:, :] centre_b,
    const double[:] radius_b,
):
    """``planner.alternation._worst_users._candidates_loop``: the kept users ``(M, U)``."""
    cdef const u8[:, :] wanted = _cbytes2(wanted_a)
    cdef idx_t n_rows = wanted.shape[0], width = wanted.shape[1], m, u, v, k, j, count
    keep_a = np.array(wanted_a, dtype=np.bool_, copy=True, order="C")
    if width < 2 or n_rows == 0:
        return keep_a
    cdef u8[:, ::1] keep = keep_a.view(np.uint8)
    cdef double dx, dy, ox, oy, sep2, reach, slack, ra, rb, far, xu, yu, xv, yv, gx, gy
    cdef double best, n2u, n2v, widest
    cdef double ca[2]
    cdef double cb[2]
    cdef bint unknown
    cdef u8* distinct = <u8*>malloc(width)
    cdef u8* free_ = <u8*>malloc(width)
    cdef double* d2 = <double*>malloc(width * sizeof(double))
    cdef double* angles = <double*>malloc(width * sizeof(double))
    with nogil:
        for m in range(n_rows):
            for u in range(width):  # a repeat of an earlier wanted user
                distinct[u] = wanted[m, u]
                for v in range(u):
                    if wanted[m, u] and wanted[m, v]:
                        dx = users_m[m, u, 0] - users_m[m, v, 0]
                        dy = users_m[m, u, 1] - users_m[m, v, 1]
                        if dx * dx + dy * dy == 0.0:
                            distinct[u] = False
            for u in range(width):
                free_[u] = distinct[u]
            if trust_radius_m >= 0.0:
                for u in range(width):
                    ox = users_m[m, u, 0] - points_m[m, 0]
                    oy = users_m[m, u, 1] - points_m[m, 1]
                    d2[u] = ox * ox + oy * oy
                for u in range(width):
                    if not distinct[u]:
                        continue
                    for v in range(width):
                        if not distinct[v]:
                            continue
                        dx = users_m[m, u, 0] - users_m[m, v, 0]
                        dy = users_m[m, u, 1] - users_m[m, v, 1]
                        sep2 = dx * dx + dy * dy
                        reach = 2.0 * trust_radius_m * (1.0 + _RADIUS_MARGIN) * sqrt(sep2)
                        slack = _ROUND_MARGIN * (d2[v] + d2[u])
                        if sep2 > 0.0 and d2[v] - d2[u] > reach + slack:
                            free_[u] = False
                            break
            elif radius_a[m] >= 0.0:
                ca[0] = centre_a[m, 0] - points_m[m, 0]
                ca[1] = centre_a[m, 1] - points_m[m, 1]
                cb[0] = centre_b[m, 0] - points_m[m, 0]
                cb[1] = centre_b[m, 1] - points_m[m, 1]
                ra = radius_a[m] * (1.0 + _RADIUS_MARGIN)
                rb = radius_b[m] * (1.0 + _RADIUS_MARGIN)
                far = _pymax(
                    sqrt(ca[0] * ca[0] + ca[1] * ca[1]) + ra,
                    sqrt(cb[0] * cb[0] + cb[1] * cb[1]) + rb,
                )
                for u in range(width):
                    if not distinct[u]:
                        continue
                    xu = users_m[m, u, 0] - points_m[m, 0]
                    yu = users_m[m, u, 1] - points_m[m, 1]
                    for v in range(width):
                        if not distinct[v]:
                            continue
                        xv = users_m[m, v, 0] - points_m[m, 0]
                        yv = users_m[m, v, 1] - points_m[m, 1]
                        gx = 2.0 * (xu - xv)
                        gy = 2.0 * (yu - yv)
                        if not sqrt(gx * gx + gy * gy) > 0.0:
                            continue
                        best = _lens_min(gx, gy, ca, ra, cb, rb)
                        n2u = xu * xu + yu * yu
                        n2v = xv * xv + yv * yv
                        slack = _LENS_MARGIN * (n2v + n2u + far * far)
                        if best < INFINITY and best + (n2v - n2u) > slack:
                            free_[u] = False
                            break
            count = 0
            for u in range(width):
                keep[m, u] = free_[u]
                if free_[u]:
                    count += 1
            if count < 4:
                continue
            for u in range(width):  # strictly inside the hull of the other kept users
                if not free_[u]:
                    continue
                k = 0
                unknown = False
                for v in range(width):
                    if free_[v] and v != u:
                        angles[k] = atan2(
                            users_m[m, v, 1] - users_m[m, u, 1], users_m[m, v, 0] - users_m[m, u, 0]
                        )
                        unknown = unknown or isnan(angles[k])
                        k += 1
                if unknown:
                    continue
                qsort(angles, k, sizeof(double), _cmp_double)
                widest = angles[0] + 2.0 * _PI - angles[k - 1]
                for j in range(1, k):
                    widest = _pymax(widest, angles[j] - angles[j - 1])
                if widest < _PI - _ANGLE_MARGIN:
                    keep[m, u] = False
    free(distinct)
    free(free_)
    free(d2)
    free(angles)
    return keep_a


# ----------------------------------------------------------------- planner.certificate._kernels


def gain_bounds(
    const double[:, :] centre,
    const double[:, :] half,
    const double[:, :] probe,
    const i64[:] rows,
    const double[:, :, :, :] users,
    present_a,
    double sq_altitude_m2,
    double gamma0,
):
    """``planner.certificate._kernels.gain_bounds``: ``(C + P, G)``."""
    cdef const u8[:, :] present = _cbytes2(present_a)
    cdef idx_t n_cells = centre.shape[0], n_probes = probe.shape[0]
    cdef idx_t n_groups = users.shape[1], n_users = users.shape[2], i, j, g, u
    cdef i64 row
    cdef bint is_cell
    cdef double px, py, hx, hy, worst, gx, gy
    out_a = np.empty((n_cells + n_probes, n_groups))
    cdef double[:, ::1] out = out_a
    with nogil:
        for i in range(n_cells + n_probes):
            is_cell = i < n_cells
            j = i if is_cell else i - n_cells
            row = rows[j]
            if is_cell:
                px, py, hx, hy = centre[j, 0], centre[j, 1], half[j, 0], half[j, 1]
            else:
                px, py, hx, hy = probe[j, 0], probe[j, 1], 0.0, 0.0
            for g in range(n_groups):
                if not present[row, g]:
                    out[i, g] = 0.0
                    continue
                worst = -INFINITY
                for u in range(n_users):
                    if is_cell:
                        gx = _pymax(fabs(users[row, g, u, 0] - px) - hx, 0.0)
                        gy = _pymax(fabs(users[row, g, u, 1] - py) - hy, 0.0)
                    else:
                        gx = users[row, g, u, 0] - px
                        gy = users[row, g, u, 1] - py
                    worst = _npmax(gx * gx + gy * gy, worst) if u else gx * gx + gy * gy
                out[i, g] = gamma0 / (sq_altitude_m2 + worst)
    return out_a


cdef inline idx_t _bucket(double v, double lo, double width, idx_t buckets) noexcept nogil:
    """The bucket of ``v`` on an axis of ``buckets`` from ``lo`` (clamped; NaN: the first)."""
    cdef double at
    if buckets <= 1:
        return 0
    at = (v - lo) / width
    if not at >= 0.0:
        return 0
    if at >= buckets - 1:
        return buckets - 1
    return <idx_t>at


cdef void _best_within_into(const double[:, :] cells, double* value, idx_t src_lo, idx_t src_hi,
                            idx_t dst_lo, idx_t dst_hi, double half, double reach,
                            double* out) noexcept nogil:
    """``_best_within_into``: for each destination cell, the best finite source value in
    reach (``-inf`` if none).  ``value`` and ``out`` are indexed by cell.

    numba's kernel ranks the sources best first and gives each destination the first
    source in reach: about 200 tests per destination on the paper setting's seed 101,
    whose best sources lie far from most cells.  Here (past a few thousand pairs) the
    sources go the other way round, best first, each claiming the destinations in its
    reach that no better source claimed: the destinations are filed in a grid of buckets
    about the reach wide, a source tests only the unclaimed ones in the buckets within
    its reach (with a margin of 1e-6: a bucket skipped holds no destination that passes),
    and the sources stop once every destination is claimed.  Each destination is claimed
    by the first source in rank order that passes the same test on the same floats: the
    source numba's kernel finds, so the same value.
    """
    cdef idx_t n = src_hi - src_lo, n_dst = dst_hi - dst_lo, count = 0, i, j, r
    cdef double x, y, gx, gy, side = 2.0 * half, limit = reach * reach
    cdef i64* order = <i64*>malloc(max(n, 1) * sizeof(i64))
    cdef i64* tmp = <i64*>malloc(max(n, 1) * sizeof(i64))
    cdef double* sx = <double*>malloc(max(n, 1) * sizeof(double))
    cdef double* sy = <double*>malloc(max(n, 1) * sizeof(double))
    cdef double* ranked = <double*>malloc(max(n, 1) * sizeof(double))
    for i in range(src_lo, src_hi):
        if isfinite(value[i]):
            order[count] = i
            count += 1
    # the best first (the order among equal values does not change a value found)
    _stable_sort_desc(order, count, value, tmp)
    for i in range(count):
        sx[i] = cells[order[i], 0]
        sy[i] = cells[order[i], 1]
        ranked[i] = value[order[i]]
    if count * n_dst > 4096 and _claimed(cells, dst_lo, dst_hi, sx, sy, ranked, count, side,
                                         reach, out):
        pass
    else:
        for j in range(dst_lo, dst_hi):
            x = cells[j, 0]
            y = cells[j, 1]
            out[j] = -INFINITY
            for r in range(count):
                gx = _pymax(fabs(x - sx[r]) - side, 0.0)
                gy = _pymax(fabs(y - sy[r]) - side, 0.0)
                if gx * gx + gy * gy <= limit:
                    out[j] = ranked[r]
                    break
    free(order)
    free(tmp)
    free(sx)
    free(sy)
    free(ranked)


cdef inline double _gap(double lo, double hi, double v, double side) noexcept nogil:
    """The kernel's ``max(abs(x - v) - side, 0)`` at the nearer end of ``[lo, hi]`` (0 inside):
    a lower bound of it for every ``x`` in ``[lo, hi]``, rounding included (subtraction,
    ``abs`` and ``max`` are monotone in ``x``)."""
    if v < lo:
        return _pymax(fabs(lo - v) - side, 0.0)
    if v > hi:
        return _pymax(fabs(hi - v) - side, 0.0)
    return 0.0


cdef bint _claimed(const double[:, :] cells, idx_t dst_lo, idx_t dst_hi, double* sx,
                   double* sy, double* ranked, idx_t count, double side, double reach,
                   double* out) noexcept nogil:
    """:func:`_best_within_into`'s sources claiming destinations (``False``: not done, where
    the coordinates or the reach are not finite; the caller scans instead)."""
    cdef idx_t n_dst = dst_hi - dst_lo, nbx, nby, b, j, k, r, left, bi, bj
    cdef idx_t x0, x1, y0, y1, end
    cdef double lo_x = INFINITY, lo_y = INFINITY, hi_x = -INFINITY, hi_y = -INFINITY
    cdef double x, y, gx, gy, limit = reach * reach, width_x, width_y, most
    cdef double span = (side + reach) * (1.0 + 1e-6) + 1e-9
    cdef idx_t* start
    cdef idx_t* fill
    cdef idx_t* filed
    cdef idx_t* home
    cdef double* box  # per bucket: the min and max x and y of the destinations filed there
    for j in range(dst_lo, dst_hi):
        x = cells[j, 0]
        y = cells[j, 1]
        if not (isfinite(x) and isfinite(y)):
            return False
        lo_x = _pymin(lo_x, x)
        hi_x = _pymax(hi_x, x)
        lo_y = _pymin(lo_y, y)
        hi_y = _pymax(hi_y, y)
    for r in range(count):
        if not (isfinite(sx[r]) and isfinite(sy[r])):
            return False
    if not isfinite(span):
        return False
    # Buckets an eighth of the reach wide, but no more than about one per destination
    # (and 128 a side): a source looks at the buckets within its reach and skips those
    # whose destinations are all out of it.
    most = min(128.0, sqrt(<double>n_dst) + 1.0)
    nbx = <idx_t>min(most, 8.0 * (hi_x - lo_x) / span + 1.0)
    nby = <idx_t>min(most, 8.0 * (hi_y - lo_y) / span + 1.0)
    width_x = (hi_x - lo_x) / nbx if nbx > 1 else 1.0
    width_y = (hi_y - lo_y) / nby if nby > 1 else 1.0
    start = <idx_t*>malloc((nbx * nby + 1) * sizeof(idx_t))
    fill = <idx_t*>malloc((nbx * nby) * sizeof(idx_t))
    box = <double*>malloc(4 * nbx * nby * sizeof(double))
    filed = <idx_t*>malloc(max(n_dst, 1) * sizeof(idx_t))
    home = <idx_t*>malloc(max(n_dst, 1) * sizeof(idx_t))
    for b in range(nbx * nby + 1):
        start[b] = 0
    for b in range(nbx * nby):
        fill[b] = 0
        box[4 * b] = INFINITY
        box[4 * b + 1] = -INFINITY
        box[4 * b + 2] = INFINITY
        box[4 * b + 3] = -INFINITY
    for j in range(dst_lo, dst_hi):
        out[j] = -INFINITY
        x = cells[j, 0]
        y = cells[j, 1]
        b = _bucket(x, lo_x, width_x, nbx) * nby + _bucket(y, lo_y, width_y, nby)
        home[j - dst_lo] = b
        start[b + 1] += 1
        box[4 * b] = _pymin(box[4 * b], x)
        box[4 * b + 1] = _pymax(box[4 * b + 1], x)
        box[4 * b + 2] = _pymin(box[4 * b + 2], y)
        box[4 * b + 3] = _pymax(box[4 * b + 3], y)
    for b in range(nbx * nby):
        start[b + 1] += start[b]
    for j in range(dst_lo, dst_hi):
        b = home[j - dst_lo]
        filed[start[b] + fill[b]] = j
        fill[b] += 1
    left = n_dst
    for r in range(count):  # best first
        if left == 0:
            break
        x0 = _bucket(sx[r] - span, lo_x, width_x, nbx)
        x1 = _bucket(sx[r] + span, lo_x, width_x, nbx)
        y0 = _bucket(sy[r] - span, lo_y, width_y, nby)
        y1 = _bucket(sy[r] + span, lo_y, width_y, nby)
        for bi in range(x0, x1 + 1):
            for bj in range(y0, y1 + 1):
                b = bi * nby + bj
                if fill[b] == 0:
                    continue
                gx = _gap(box[4 * b], box[4 * b + 1], sx[r], side)
                gy = _gap(box[4 * b + 2], box[4 * b + 3], sy[r], side)
                if not gx * gx + gy * gy <= limit:  # no destination there is in reach
                    continue
                k = start[b]
                end = start[b] + fill[b]
                while k < end:
                    j = filed[k]
                    gx = _pymax(fabs(cells[j, 0] - sx[r]) - side, 0.0)
                    gy = _pymax(fabs(cells[j, 1] - sy[r]) - side, 0.0)
                    if gx * gx + gy * gy <= limit:  # the kernel's test, on the same floats
                        out[j] = ranked[r]
                        end -= 1
                        filed[k] = filed[end]  # claimed: out of the bucket
                        left -= 1
                    else:
                        k += 1
                fill[b] = end - start[b]
    free(start)
    free(fill)
    free(box)
    free(filed)
    free(home)
    return True


def chain_forward(const double[:, :] cells, const i64[:] bounds, const double[:] values,
                  double half, double reach, double start_x, double start_y):
    """``planner.certificate._kernels.chain_forward``: the forward values of every layer."""
    cdef idx_t n = cells.shape[0], i, k, lo, mid, hi
    cdef double gx, gy
    forward_a = np.empty(n)
    cdef double[::1] fwd = forward_a
    cdef double* forward = &fwd[0] if n else NULL
    with nogil:
        for i in range(bounds[0], bounds[1]):
            gx = _pymax(fabs(cells[i, 0] - start_x) - half, 0.0)
            gy = _pymax(fabs(cells[i, 1] - start_y) - half, 0.0)
            forward[i] = values[i] if sqrt(gx * gx + gy * gy) <= reach else -INFINITY
        for k in range(1, bounds.shape[0] - 1):
            lo, mid, hi = bounds[k - 1], bounds[k], bounds[k + 1]
            _best_within_into(cells, forward, lo, mid, mid, hi, half, reach, forward)
            for i in range(mid, hi):
                forward[i] = values[i] + forward[i]
    return forward_a


def chain_backward(const double[:, :] cells, const i64[:] bounds, const double[:] values,
                   double half, double reach, const double[:] last):
    """``planner.certificate._kernels.chain_backward``: the backward values of every layer."""
    cdef idx_t n = cells.shape[0], layers = bounds.shape[0] - 1, i, k, lo, mid, hi
    backward_a = np.empty(n)
    cdef double[::1] bwd = backward_a
    cdef double* backward = &bwd[0] if n else NULL
    cdef double* ahead = <double*>malloc(max(n, 1) * sizeof(double))
    with nogil:
        for i in range(bounds[layers - 1], bounds[layers]):
            backward[i] = last[i - bounds[layers - 1]]
        for k in range(layers - 2, -1, -1):
            lo, mid, hi = bounds[k], bounds[k + 1], bounds[k + 2]
            for i in range(mid, hi):
                ahead[i] = values[i] + backward[i]
            _best_within_into(cells, ahead, mid, hi, lo, mid, half, reach, backward)
    free(ahead)
    return backward_a


def shared_step(
    const double[:, :] centre,
    const double[:, :] half,
    const double[:] upper,
    const double[:] value,
    const double[:, :, :] centres,
    const double[:, :] radii_sq,
    double[:] lower,
    double[:, :] best,
    double[:] dropped,
    double[:] remaining,
    open_a,
    double rel_gap,
    double abs_gap,
):
    """``planner.certificate._kernels.shared_step``: the cells active for some problem."""
    cdef u8[::1] open_ = _bytes(open_a)
    cdef idx_t n_cells = centre.shape[0], n_problems = radii_sq.shape[0]
    cdef idx_t n_disks = radii_sq.shape[1], n_cols = 0, b, c, j, d, row
    cdef bint common = centres.shape[0] == 1, meet, hold, active
    cdef double x, y, hx, hy, ox, oy, gx, gy, v, finite, threshold, gone, kept
    keep_a = np.zeros(n_cells, dtype=np.bool_)
    cdef u8[::1] keep = _bytes(keep_a)
    cdef idx_t* cols = <idx_t*>malloc(max(n_problems, 1) * sizeof(idx_t))
    cdef u8* meets
    cdef double* top
    cdef idx_t* pick
    cdef double* gap_sq = <double*>malloc(max(n_disks, 1) * sizeof(double))
    cdef double* off_sq = <double*>malloc(max(n_disks, 1) * sizeof(double))
    with nogil:
        for b in range(n_problems):
            if open_[b]:
                cols[n_cols] = b
                n_cols += 1
        meets = <u8*>malloc(max(n_cells * n_cols, 1))
        top = <double*>malloc(max(n_cols, 1) * sizeof(double))
        pick = <idx_t*>malloc(max(n_cols, 1) * sizeof(idx_t))
        for j in range(n_cols):
            top[j] = -INFINITY
            pick[j] = 0
        for c in range(n_cells):
            x, y, hx, hy = centre[c, 0], centre[c, 1], half[c, 0], half[c, 1]
            for j in range(n_cols):
                b = cols[j]
                if not (common and j > 0):
                    row = 0 if common else b
                    for d in range(n_disks):
                        ox = centres[row, d, 0] - x
                        oy = centres[row, d, 1] - y
                        gx = _pymax(fabs(ox) - hx, 0.0)
                        gy = _pymax(fabs(oy) - hy, 0.0)
                        gap_sq[d] = gx * gx + gy * gy
                        off_sq[d] = ox * ox + oy * oy
                meet = True
                hold = True
                for d in range(n_disks):
                    meet = meet and gap_sq[d] <= radii_sq[b, d]
                    hold = hold and off_sq[d] <= radii_sq[b, d]
                meets[c * n_cols + j] = meet
                if hold:
                    v = value[c]
                    if v > top[j] or (isnan(v) and not isnan(top[j])):
                        top[j] = v
                        pick[j] = c
        for j in range(n_cols):
            b = cols[j]
            if top[j] > lower[b]:
                lower[b] = top[j]
                best[b, 0] = centre[pick[j], 0]
                best[b, 1] = centre[pick[j], 1]
            finite = lower[b] if isfinite(lower[b]) else 0.0
            threshold = lower[b] + _pymax(abs_gap, rel_gap * fabs(finite))
            gone = -INFINITY
            kept = -INFINITY
            active = False
            for c in range(n_cells):
                if meets[c * n_cols + j]:
                    if upper[c] > threshold:
                        kept = _npmax(kept, upper[c])
                        keep[c] = True
                        active = True
                    else:
                        gone = _npmax(gone, upper[c])
            dropped[b] = _npmax(dropped[b], gone)
            remaining[b] = kept
            open_[b] = active
        free(meets)
        free(top)
        free(pick)
    free(cols)
    free(gap_sq)
    free(off_sq)
    return keep_a


#: The numba kernel each function stands for, by its ``module.name`` (:mod:`planner._jit`).
KERNELS = {
    "planner._slot_kernels.scorer_parts": scorer_parts,
    "planner._slot_kernels.maximise_kernel": maximise_kernel,
    "planner._slot_kernels.polish_kernel": polish_kernel,
    "planner.lattice._kernels.row_dilation": row_dilation,
    "planner.lattice._kernels.worst_sq_distance": worst_sq_distance,
    "planner.lattice._kernels.tube_round_many": tube_round_many,
    "planner.alternation._worst_users._candidates_loop": candidates_loop,
    "planner.certificate._kernels.gain_bounds": gain_bounds,
    "planner.certificate._kernels.shared_step": shared_step,
    "planner.certificate._kernels.chain_forward": chain_forward,
    "planner.certificate._kernels.chain_backward": chain_backward,
}
