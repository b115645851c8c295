r"""Compiled kernels of the certificates (:mod:`planner.certificate.certify` and ``bnb``).

Each kernel does the arithmetic of its numpy twin in the same order, so that
the values are the same to the bit (``tests/planner/certificate/test_cert_kernels.py``
runs both on the same inputs):

* :func:`gain_bounds` -- :func:`planner.certificate.bnb.cell_gain_bound` with the
  free-space channel at one altitude, and, in the same output,
  :func:`planner.model.normalised_gains` at probe points: the two arrays the
  branch and bound scores in one call;
* :func:`best_within` -- :func:`planner.certificate.certify.best_within`'s range
  maximum, and :func:`chain_forward` / :func:`chain_backward`, the path
  programme of one level over every slot's cells at once;
* :func:`shared_step` -- one depth of :func:`planner.certificate.bnb.maximise` in the
  shared layout (``planner.certificate.bnb._shared_step`` with ``_SharedDisks``).

Maxima follow ``np.maximum``: a NaN propagates (:func:`_maximum`).  :func:`gain_bounds`,
:func:`shared_step`, :func:`chain_forward` and :func:`chain_backward` also exist in the C
extension ``planner/_native.pyx``, which serves them where it was built (the same floats
to the bit, ``tests/planner/test_native.py``; its chain kernels find the same first
source in reach through a grid of buckets).
"""

from __future__ import annotations

import numpy as np

from planner import _jit
from planner.model import BoolArray, FloatArray, IntArray


@_jit.kernel
def _maximum(a: float, b: float) -> float:
    """``np.maximum`` of two floats: NaN if either is NaN."""
    if np.isnan(a) or a > b:
        return a
    return b


@_jit.kernel
def gain_bounds(
    centre: FloatArray,
    half: FloatArray,
    probe: FloatArray,
    rows: IntArray,
    users: FloatArray,
    present: BoolArray,
    sq_altitude_m2: float,
    gamma0: float,
) -> FloatArray:
    r"""Gains ``(C + P, G)``: cell bounds of cells ``(C, 2)`` of half-sides ``(C, 2)``, then
    the gains at ``probe (P, 2)`` (``P`` is 0 or ``C``); cell or probe ``i`` sees the users
    ``users[rows[i]] (G, U, 2)`` and ``present[rows[i]]``.

    .. math:: \bar a_g = \gamma_0 / (H^2 + \max_u \operatorname{dist}^2(B, r_{g,u})),
              \qquad a_g = \gamma_0 / (H^2 + \max_u \lVert q - r_{g,u} \rVert^2).
    """
    n_cells, n_probes = centre.shape[0], probe.shape[0]
    n_groups, n_users = users.shape[1], users.shape[2]
    out = np.empty((n_cells + n_probes, n_groups))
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
            worst = -np.inf
            for u in range(n_users):
                if is_cell:
                    gx = max(abs(users[row, g, u, 0] - px) - hx, 0.0)
                    gy = max(abs(users[row, g, u, 1] - py) - hy, 0.0)
                else:
                    gx = users[row, g, u, 0] - px
                    gy = users[row, g, u, 1] - py
                worst = _maximum(gx * gx + gy * gy, worst) if u else gx * gx + gy * gy
            out[i, g] = gamma0 / (sq_altitude_m2 + worst)
    return out


@_jit.kernel
def _best_within_into(
    src: FloatArray,
    value: FloatArray,
    dst: FloatArray,
    half: float,
    reach: float,
    out: FloatArray,
) -> None:
    """:func:`best_within` written into ``out`` (the destinations' slots of a longer array)."""
    count = 0
    for i in range(value.shape[0]):
        if np.isfinite(value[i]):
            count += 1
    finite = np.empty(count, dtype=np.intp)
    count = 0
    for i in range(value.shape[0]):
        if np.isfinite(value[i]):
            finite[count] = i
            count += 1
    order = finite[np.argsort(-value[finite])]
    sx, sy, ranked = src[order, 0], src[order, 1], value[order]
    side, limit = 2.0 * half, reach * reach
    for j in range(dst.shape[0]):
        x, y = dst[j, 0], dst[j, 1]
        best = -np.inf
        for i in range(count):
            gx = max(abs(x - sx[i]) - side, 0.0)
            gy = max(abs(y - sy[i]) - side, 0.0)
            if gx * gx + gy * gy <= limit:
                best = ranked[i]
                break
        out[j] = best


@_jit.kernel
def best_within(
    src: FloatArray, value: FloatArray, dst: FloatArray, half: float, reach: float
) -> FloatArray:
    """For each cell of ``dst``: the best finite ``value`` over the cells ``src`` within
    ``reach`` (``-inf`` if none); the first source in reach, best first, settles it."""
    out = np.empty(dst.shape[0])
    _best_within_into(src, value, dst, half, reach, out)
    return out


@_jit.kernel
def chain_forward(
    cells: FloatArray,
    bounds: IntArray,
    values: FloatArray,
    half: float,
    reach: float,
    start_x: float,
    start_y: float,
) -> FloatArray:
    r"""Forward values :math:`F_k` of every layer ``cells[bounds[k]:bounds[k+1]]``.

    Layer 0 is reached from the start point, layer ``k`` from layer ``k - 1``:
    :math:`F_k(B) = \bar R_k(B) + \max_{B' \text{ within reach}} F_{k-1}(B')`.
    """
    forward = np.empty(cells.shape[0])
    for i in range(bounds[0], bounds[1]):
        gx = max(abs(cells[i, 0] - start_x) - half, 0.0)
        gy = max(abs(cells[i, 1] - start_y) - half, 0.0)
        forward[i] = values[i] if np.sqrt(gx * gx + gy * gy) <= reach else -np.inf
    for k in range(1, bounds.shape[0] - 1):
        lo, mid, hi = bounds[k - 1], bounds[k], bounds[k + 1]
        _best_within_into(
            cells[lo:mid], forward[lo:mid], cells[mid:hi], half, reach, forward[mid:hi]
        )
        for i in range(mid, hi):
            forward[i] = values[i] + forward[i]
    return forward


@_jit.kernel
def chain_backward(
    cells: FloatArray,
    bounds: IntArray,
    values: FloatArray,
    half: float,
    reach: float,
    last: FloatArray,
) -> FloatArray:
    r"""Backward values :math:`G_k` (best continuation to the end), ``last`` those of the
    last layer: :math:`G_k(B) = \max_{B' \text{ within reach}} \bar R_{k+1}(B') + G_{k+1}(B')`.
    """
    backward = np.empty(cells.shape[0])
    layers = bounds.shape[0] - 1
    backward[bounds[layers - 1] : bounds[layers]] = last
    for k in range(layers - 2, -1, -1):
        lo, mid, hi = bounds[k], bounds[k + 1], bounds[k + 2]
        ahead = values[mid:hi] + backward[mid:hi]
        _best_within_into(cells[mid:hi], ahead, cells[lo:mid], half, reach, backward[lo:mid])
    return backward


@_jit.kernel
def shared_step(
    centre: FloatArray,
    half: FloatArray,
    upper: FloatArray,
    value: FloatArray,
    centres: FloatArray,
    radii_sq: FloatArray,
    lower: FloatArray,
    best: FloatArray,
    dropped: FloatArray,
    remaining: FloatArray,
    open_: BoolArray,
    rel_gap: float,
    abs_gap: float,
) -> BoolArray:
    """One depth of the shared branch and bound, updating the state arrays in place.

    ``centres (1 or B, D, 2)`` are the problems' disk centres (one row: common to all),
    ``radii_sq (B, D)`` their squared radii.  For each open problem: the best cell
    centre inside its disks is offered as a candidate, then the cells meeting its
    disks whose bound beats the best value by more than the tolerance stay active;
    the others' bounds join ``dropped``.  Returns the cells active for some problem.
    """
    n_cells, n_problems, n_disks = centre.shape[0], radii_sq.shape[0], radii_sq.shape[1]
    common = centres.shape[0] == 1
    n_cols = 0
    for b in range(n_problems):
        if open_[b]:
            n_cols += 1
    cols = np.empty(n_cols, dtype=np.intp)
    n_cols = 0
    for b in range(n_problems):
        if open_[b]:
            cols[n_cols] = b
            n_cols += 1
    meets = np.empty((n_cells, n_cols), dtype=np.bool_)
    top = np.full(n_cols, -np.inf)
    pick = np.zeros(n_cols, dtype=np.intp)
    gap_sq = np.empty(n_disks)
    off_sq = np.empty(n_disks)
    for c in range(n_cells):
        x, y, hx, hy = centre[c, 0], centre[c, 1], half[c, 0], half[c, 1]
        for j in range(n_cols):
            b = cols[j]
            if common and j > 0:
                pass  # the distances to the common centres are those of the first column
            else:
                row = 0 if common else b
                for d in range(n_disks):
                    ox = centres[row, d, 0] - x
                    oy = centres[row, d, 1] - y
                    gx = max(abs(ox) - hx, 0.0)
                    gy = max(abs(oy) - hy, 0.0)
                    gap_sq[d] = gx * gx + gy * gy
                    off_sq[d] = ox * ox + oy * oy
            meet, hold = True, True
            for d in range(n_disks):
                meet = meet and gap_sq[d] <= radii_sq[b, d]
                hold = hold and off_sq[d] <= radii_sq[b, d]
            meets[c, j] = meet
            if hold:
                v = value[c]
                # The first largest, as argmax (a NaN counts as largest).
                if v > top[j] or (np.isnan(v) and not np.isnan(top[j])):
                    top[j] = v
                    pick[j] = c
    keep = np.zeros(n_cells, dtype=np.bool_)
    for j in range(n_cols):
        b = cols[j]
        if top[j] > lower[b]:
            lower[b] = top[j]
            best[b, 0] = centre[pick[j], 0]
            best[b, 1] = centre[pick[j], 1]
        finite = lower[b] if np.isfinite(lower[b]) else 0.0
        threshold = lower[b] + max(abs_gap, rel_gap * abs(finite))
        gone, kept, active = -np.inf, -np.inf, False
        for c in range(n_cells):
            if meets[c, j]:
                if upper[c] > threshold:
                    kept = _maximum(kept, upper[c])
                    keep[c] = True
                    active = True
                else:
                    gone = _maximum(gone, upper[c])
        dropped[b] = _maximum(dropped[b], gone)
        remaining[b] = kept
        open_[b] = active
    return keep
