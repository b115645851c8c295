r"""A path-coupled certified upper bound of the optimal total rate (``global``'s certificate).

With the exact power (:mod:`planner.power`) the problem of eq.
``optimizationproblemmain`` is

.. math:: \max_{q[1..N-1]} \sum_{n=1}^{N} R_n(q[n]) \quad \text{s.t.}\quad
          \lVert q[n] - q[n-1] \rVert \le S_{\max},\; q[0], q[N] \text{ fixed},

where :math:`R_n` is slot n's optimal sum rate at breaking point q[n]
(``-inf`` where the minimum rates cannot be met).  The sum of per-slot maxima
(:func:`planner.certificate.bounds.upper_bound`) ignores that consecutive points must be
close; this module keeps that coupling.

Why the bound is valid
    1. *Box.* Every point may be restricted to the bounding box of the
       users, the start and the end: clamping each q[n] to that box is a
       projection onto a convex set, so it never lengthens a move (the speed
       limit still holds), leaves q[0] and q[N] in place and shortens every
       user distance, so no slot value drops (:math:`R_n` is non-decreasing
       in every group's gain).  The optimum over paths in the box is the
       optimum.
    2. *Cells.* Cover the box with closed square cells.  For a cell
       :math:`B`, :math:`\bar R_n(B) = R_n(\bar a(B))` with the gain bound
       :math:`\bar a_g(B) = \gamma_0 / (H^2 + \max_u \operatorname{dist}^2(B,
       r_{g,u}))` of :mod:`planner.certificate.bnb` satisfies :math:`R_n(q) \le \bar
       R_n(B)` for every :math:`q \in B` (monotonicity again).
    3. *Moves.* Map a feasible path to cells :math:`B_n \ni q[n]`.  Then
       :math:`\operatorname{dist}(B_{n-1}, B_n) \le \lVert q[n] - q[n-1]
       \rVert \le S_{\max}`, :math:`\operatorname{dist}(q[0], B_1) \le
       S_{\max}`, :math:`\operatorname{dist}(B_{N-1}, q[N]) \le S_{\max}`,
       and :math:`B_n` meets the reachable lens of slot n.  So the path's
       value is at most that of the best *cell chain* obeying those
       relaxed moves, :math:`R_N(q[N]) + \sum_{n<N} \bar R_n(B_n)`, which a
       dynamic programme over cells computes exactly:
       :math:`F_n(B) = \bar R_n(B) + \max_{B' : \operatorname{dist}(B', B)
       \le S_{\max}} F_{n-1}(B')`.
    4. *Pruning.* With forward values :math:`F_n` and backward values
       :math:`G_n` (best continuation to q[N]), :math:`F_n(B) + G_n(B)` bounds
       every path through :math:`B` at slot n.  A cell whose through-value
       is at most a threshold :math:`\theta` is dropped for good, and
       :math:`\theta` joins the bound (``dropped``): a path through a dropped
       cell is worth at most :math:`\theta`; every other path lies in kept
       cells, whose children (four per cell) carry the next, finer
       programme.  So after every level
       :math:`\max(\text{DP over kept cells}, \max \theta)` is a valid bound,
       and the smallest of them is returned.  :math:`\theta` is the plan's
       own total plus a share (``PRUNE_SHARE``) of the target gap when the
       plan is known (a path through a dropped cell cannot beat the plan by
       more), raised only when the cell budget demands it.  Any
       :math:`\theta` keeps the bound valid; the share only trades levels
       against the cells kept.
    5. *Rounding.* Slot values use the minimum rates themselves (not the
       closed form's tiny safety margin, which would make them a hair too
       small), distances are compared with a relative slack, and the result
       is inflated by a relative ``1e-12``: every approximation errs upward.

The bound holds for the problem as posed here: fixed altitude, the speed
limit and the minimum rates.  Further constraints of a request (an energy
budget, no-fly zones) only shrink the feasible set, so it stays an upper
bound there too (a looser one).

The bound converges to the optimum as cells shrink (the cell values and the
relaxed moves are off by :math:`O(h)` for cells of side :math:`h`); the
pruning keeps only a thin tube of cells around near-optimal paths.
"""

from __future__ import annotations

import math

import numpy as np

from planner import _jit
from planner.certificate import _kernels as _cert_kernels
from planner.certificate.bnb import Trees, cell_gain_bound, free_space_gains
from planner.certificate.bounds import upper_bound
from planner.lattice.grid import search_box
from planner.model import BoolArray, FloatArray
from planner.power import QOS_MARGIN_BPS_HZ, slot_scorer
from planner.problem import Problem

#: Longest horizon given the path-coupled bound; longer ones get the per-slot bound
#: (its fixed-user tree is shared by every slot, the path programme's cells are not).
PATH_BOUND_MAX_SLOTS = 60
#: Cells per side of the box at the coarsest level (about).
FIRST_CELLS_PER_SIDE = 24
#: Refinement levels (each halves the cell side).
MAX_LEVELS = 10
#: Most cells over all slots at one level.
MAX_CELLS = 30_000
#: Stop refining once the bound is within this fraction of the plan's total.
TARGET_GAP = 9e-4
#: Share of the target gap spent on pruning (cells within it of the plan are dropped; the
#: rest is left to the cell chain).  0.8 rather than 0.5: on the bench's 13 of 40
#: paper-scale instances that need the path bound, about 25 % less time, the same
#: largest gap (0.087 %), median there 0.052 -> 0.072 %.
PRUNE_SHARE = 0.8
#: Relative slack on distances and on the bound itself (rounding errs upward).
DIST_SLACK = 1e-9
BOUND_SLACK = 1e-12
#: Pairs of cells examined at once in the move relaxation (memory bound).
PAIR_CHUNK = 1 << 22
DEBUG = False
#: A cell's four children: their centres' offsets in half-sides of a child.
_CHILDREN = np.array([[-1.0, -1.0], [-1.0, 1.0], [1.0, -1.0], [1.0, 1.0]])


def _trees(problem: Problem) -> Trees:
    """The problem's users, channel and altitude (range) as :mod:`planner.certificate.bnb`
    bounds them."""
    spec = getattr(problem, "altitude_range", None)
    return Trees(
        problem.users_m,
        problem.present,
        np.zeros((len(problem.users_m), 4)),
        problem.altitude_m,
        problem.gamma0,
        channel=getattr(problem, "channel_model", None),
        altitude_range_m=None if spec is None else (spec.min_m, spec.max_m),
    )


def _cell_scores(
    problem: Problem, row: int, centre: FloatArray, half: float, rates: FloatArray
) -> FloatArray:
    """:math:`\bar R_n(B)` of square cells of half-side ``half`` at ``centre (C, 2)``.

    The gain bound is :func:`planner.certificate.bnb.cell_gain_bound`'s, so that it covers
    every channel model and altitude range the branch and bound covers.
    """
    trees = _trees(problem)
    halves = np.full((len(centre), 2), half)
    gains = cell_gain_bound(centre, halves, trees.users_m[row], trees.present[row], trees)
    return np.asarray(slot_scorer(rates, problem.max_power_w)(gains))


def _point_dist(centre: FloatArray, half: float, point: FloatArray) -> FloatArray:
    """Distance from every cell to a point.

    Per coordinate: ``sqrt((g * g).sum(axis=-1))`` of the gaps ``g``, whose sum over two
    coordinates is ``gx^2 + gy^2`` in any order (the same floats), without numpy's slow
    reduction along a short last axis.
    """
    gx = np.abs(centre[:, 0] - point[0])
    gx -= half
    np.maximum(gx, 0.0, out=gx)
    gx *= gx
    gy = np.abs(centre[:, 1] - point[1])
    gy -= half
    np.maximum(gy, 0.0, out=gy)
    gy *= gy
    gx += gy
    return np.asarray(np.sqrt(gx))


def best_within(
    src: FloatArray, value: FloatArray, dst: FloatArray, half: float, reach: float
) -> FloatArray:
    """For each cell of ``dst``: the best ``value`` over the cells ``src`` within ``reach``.

    All cells are squares of half-side ``half``; two cells are within reach when
    their distance (the gap between the squares, not between the centres) is at
    most ``reach``.  Exact: the sources are taken best first, in blocks that
    double in size, and a destination is settled by the first source in reach
    (no later one can beat it).  In the programme's tubes most destinations are
    settled by the first few sources, so the work stays near linear.
    The compiled kernel (:func:`planner.certificate._kernels.best_within`) settles each
    destination by the first source in reach the same way, one source at a time.
    """
    if _jit.enabled():
        return _cert_kernels.best_within(_floats(src), _floats(value), _floats(dst), half, reach)
    out = np.full(len(dst), -np.inf)
    finite = np.isfinite(value)
    if not len(dst) or not finite.any():
        return out
    order = np.argsort(-value[finite], kind="stable")
    sx, sy = src[finite][order, 0], src[finite][order, 1]
    ranked = value[finite][order]
    side, limit = 2.0 * half, reach * reach
    pending = np.arange(len(dst))
    lo, size = 0, 4
    while len(pending) and lo < len(ranked):
        size = max(1, min(size, PAIR_CHUNK // len(pending)))
        hi = min(lo + size, len(ranked))
        gx = np.abs(dst[pending, 0, None] - sx[None, lo:hi])
        gx -= side
        np.maximum(gx, 0.0, out=gx)
        gx *= gx
        gy = np.abs(dst[pending, 1, None] - sy[None, lo:hi])
        gy -= side
        np.maximum(gy, 0.0, out=gy)
        gy *= gy
        gx += gy
        hit = gx <= limit
        settled = hit.any(axis=1)
        out[pending[settled]] = ranked[lo + hit[settled].argmax(axis=1)]
        pending = pending[~settled]
        lo, size = hi, 4 * size
    return out


def path_upper_bound(
    problem: Problem,
    lower_bps_hz: float | None = None,
    *,
    target_gap: float = TARGET_GAP,
    max_levels: int = MAX_LEVELS,
) -> float:
    """Certified upper bound of the optimal total rate (bit/s/Hz), see the module docstring.

    Parameters
    ----------
    lower_bps_hz : the total of a feasible plan, if known; it sets the pruning
        threshold (cells that cannot beat it are dropped) and the stopping rule.
    target_gap : stop once the bound is within this fraction of ``lower_bps_hz``.
    max_levels : most refinement levels (each halves the cells' side).
    """
    n, step = problem.slots, problem.max_step_m
    rates = np.maximum(problem.min_rate_bps_hz - QOS_MARGIN_BPS_HZ, 0.0)
    # The fixed end point as a cell of no width: its exact value (or, with an altitude
    # range, the bound over the range).
    end_value = float(_cell_scores(problem, n - 1, problem.end_m[None], 0.0, rates)[0])
    if n == 1 or not math.isfinite(end_value):
        return _inflate(end_value)
    reach = step * (1.0 + DIST_SLACK)
    if _jit.enabled():
        return _inflate(
            _path_levels_compiled(problem, rates, end_value, lower_bps_hz, target_gap, max_levels)
        )
    inner = n - 1  # slots 1..N-1 carry free points
    cells, half = _first_cells(problem)
    threshold = _threshold(lower_bps_hz, target_gap)
    dropped = -np.inf
    best = math.inf
    for _level in range(max_levels):
        values = [_cell_scores(problem, k, cells[k], half, rates) for k in range(inner)]
        keep0 = [np.isfinite(v) for v in values]
        cells = [c[m] for c, m in zip(cells, keep0, strict=True)]
        values = [v[m] for v, m in zip(values, keep0, strict=True)]
        if any(len(c) == 0 for c in cells):
            # Every path crosses a dropped cell (or none is feasible at all).
            best = min(best, dropped)
            break
        forward = [
            np.where(_point_dist(cells[0], half, problem.start_m) <= reach, values[0], -np.inf)
        ]
        for k in range(1, inner):
            forward.append(
                values[k] + best_within(cells[k - 1], forward[k - 1], cells[k], half, reach)
            )
        last = np.where(_point_dist(cells[-1], half, problem.end_m) <= reach, end_value, -np.inf)
        # The best cell chain, from the forward programme alone (the backward one is needed
        # only for pruning, so the last level skips it).
        chain = float((forward[-1] + last).max())
        level_bound = max(chain, dropped)
        best = min(best, level_bound)
        if DEBUG:
            print(_level, [len(c) for c in cells], level_bound, dropped)
        if lower_bps_hz is not None and best - lower_bps_hz <= target_gap * abs(best):
            break
        backward = [np.empty(0)] * inner
        backward[-1] = last
        for k in range(inner - 2, -1, -1):
            backward[k] = best_within(
                cells[k + 1], values[k + 1] + backward[k + 1], cells[k], half, reach
            )
        through = [f + b for f, b in zip(forward, backward, strict=True)]
        # Keep the cells some chain through which beats the threshold; respect the budget.
        total_kept = sum(int((t > threshold).sum()) for t in through)
        cut = threshold
        if 4 * total_kept > MAX_CELLS:
            every = np.concatenate(through)
            cut = max(cut, float(np.sort(every)[::-1][MAX_CELLS // 4]))
        kept = [t > cut for t in through]
        for t, m in zip(through, kept, strict=True):
            if (~m).any():
                dropped = max(dropped, float(t[~m].max()))
        if not any(m.any() for m in kept):
            break
        half /= 2.0
        offsets = _CHILDREN * half
        cells = [
            _in_lens(problem, (c[m][:, None, :] + offsets[None]).reshape(-1, 2), half, k + 1)
            for k, (c, m) in enumerate(zip(cells, kept, strict=True))
        ]
    return _inflate(best)


def _path_levels_compiled(
    problem: Problem,
    rates: FloatArray,
    end_value: float,
    lower_bps_hz: float | None,
    target_gap: float,
    max_levels: int,
) -> float:
    """:func:`path_upper_bound`'s levels with the compiled kernels: the same levels, the same
    values (before the inflation).

    Every slot's cells sit in one array, slot after slot (``layer`` is the slot
    index, ``bounds`` where each slot's cells begin), so that a level scores its
    cells in one call and runs its whole programme in two kernels
    (:func:`planner.certificate._kernels.chain_forward` and ``chain_backward``).
    """
    n = problem.slots
    reach = lens_step = problem.max_step_m * (1.0 + DIST_SLACK)
    inner = n - 1
    per_slot, half = _first_cells(problem)
    cells = np.concatenate(per_slot)
    layer = np.repeat(np.arange(inner), [len(c) for c in per_slot])
    score = slot_scorer(rates, problem.max_power_w)
    trees = _trees(problem)
    start_x, start_y = (float(v) for v in problem.start_m)
    threshold = _threshold(lower_bps_hz, target_gap)
    dropped = -np.inf
    best = math.inf
    for _level in range(max_levels):
        halves = np.full((len(cells), 2), half)
        gains = free_space_gains(trees, cells, halves, None, layer)
        if gains is None:
            gains = cell_gain_bound(
                cells, halves, trees.users_m[layer], trees.present[layer], trees
            )
        values = np.asarray(score(gains))
        finite = np.isfinite(values)
        cells, layer, values = cells[finite], layer[finite], values[finite]
        bounds = np.searchsorted(layer, np.arange(inner + 1))
        if (np.diff(bounds) == 0).any():
            best = min(best, dropped)
            break
        cells = np.ascontiguousarray(cells)
        forward = _cert_kernels.chain_forward(cells, bounds, values, half, reach, start_x, start_y)
        tail = cells[bounds[-2] :]
        last = np.where(_point_dist(tail, half, problem.end_m) <= reach, end_value, -np.inf)
        chain = float((forward[bounds[-2] :] + last).max())
        best = min(best, max(chain, dropped))
        if lower_bps_hz is not None and best - lower_bps_hz <= target_gap * abs(best):
            break
        through = forward + _cert_kernels.chain_backward(cells, bounds, values, half, reach, last)
        cut = threshold
        if 4 * int((through > threshold).sum()) > MAX_CELLS:
            cut = max(cut, float(np.sort(through)[::-1][MAX_CELLS // 4]))
        kept = through > cut
        if not kept.all():
            dropped = max(dropped, float(through[~kept].max()))
        if not kept.any():
            break
        half /= 2.0
        cells = (cells[kept][:, None, :] + _CHILDREN[None] * half).reshape(-1, 2)
        layer = np.repeat(layer[kept], 4)
        slot = layer + 1
        inside = (_point_dist(cells, half, problem.start_m) <= slot * lens_step) & (
            _point_dist(cells, half, problem.end_m) <= (n - slot) * lens_step
        )
        cells, layer = cells[inside], layer[inside]
    return best


def _first_cells(problem: Problem) -> tuple[list[FloatArray], float]:
    """The coarsest level: each free slot's grid cells that meet its lens, and their half-side."""
    box = search_box(problem)
    span = np.maximum(box[2:] - box[:2], 0.0)
    side = max(float(span.max()), problem.max_step_m) / FIRST_CELLS_PER_SIDE
    counts = np.maximum(np.ceil(span / side), 1).astype(int)
    ii, jj = np.meshgrid(np.arange(counts[0]), np.arange(counts[1]), indexing="ij")
    grid = box[:2] + (np.stack([ii.ravel(), jj.ravel()], axis=-1) + 0.5) * side
    half = side / 2.0
    return [_in_lens(problem, grid, half, k) for k in range(1, problem.slots)], half


def _threshold(lower_bps_hz: float | None, target_gap: float) -> float:
    r"""The pruning threshold :math:`\theta` (``-inf`` without a plan).

    Dropping the cells that cannot beat the plan by PRUNE_SHARE of the target gap costs
    at most that share in the bound (the stopping rule allows the whole of it).
    """
    if lower_bps_hz is None:
        return -math.inf
    return float(lower_bps_hz) + PRUNE_SHARE * target_gap * abs(float(lower_bps_hz))


def _floats(values: FloatArray) -> FloatArray:
    return np.ascontiguousarray(values, dtype=np.float64)


def certified_bound(problem: Problem, total_bps_hz: float) -> float:
    """``global``'s certificate for a plan of total ``total_bps_hz``.

    The per-slot bound (:func:`planner.certificate.bounds.upper_bound`) first; when it
    leaves more than :data:`TARGET_GAP`, the path-coupled bound
    (:func:`path_upper_bound`, up to :data:`PATH_BOUND_MAX_SLOTS` slots), and
    the smaller of the two (both are valid).  With an airspace (issue 9) the
    per-slot bound only, as before.
    """
    if problem.slots == 1:
        return path_upper_bound(problem, total_bps_hz)  # exact: the one point is the end
    per_slot = upper_bound(problem)
    if per_slot - total_bps_hz <= TARGET_GAP * abs(per_slot):
        return per_slot
    if (
        problem.slots > PATH_BOUND_MAX_SLOTS
        or getattr(problem, "airspace", None) is not None
        or getattr(problem, "slot_altitudes_m", None) is not None
    ):
        # With an airspace the plan is held below the free optimum the cells bound, so
        # pruning against it would keep every cell: the per-slot bound stands (as before).
        return per_slot
    path = path_upper_bound(problem, total_bps_hz)
    # Below the plan's total can only be rounding: then the per-slot bound stands alone.
    return min(per_slot, path) if path >= total_bps_hz else per_slot


def _in_lens(problem: Problem, centre: FloatArray, half: float, slot: int) -> FloatArray:
    """The cells that meet slot ``slot``'s reachable lens (within reach of start and end)."""
    step = problem.max_step_m * (1.0 + DIST_SLACK)
    ok: BoolArray = (_point_dist(centre, half, problem.start_m) <= slot * step) & (
        _point_dist(centre, half, problem.end_m) <= (problem.slots - slot) * step
    )
    return centre[ok]


def _inflate(bound: float) -> float:
    return bound + BOUND_SLACK * abs(bound) if math.isfinite(bound) else bound
