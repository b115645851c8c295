r"""A path-coupled certified upper bound of the optimal total rate (``global``'s certificate).

With the exact power (:mod:`planner.power`) the problem of eq.
``optimizationproblemmain`` is

.. math:: \max_{q[1..N-1]} \sum_{n=1}^{N} R_n(q[n]) \quad \text{s.t.}\quad
          \lVert q[n] - q[n-1] \rVert \le S_{\max},\; q[0], q[N] \text{ fixed},

where :math:`R_n` is slot n's optimal sum rate at breaking point q[n]
(``-inf`` where the minimum rates cannot be met).  The sum of per-slot maxima
(:func:`planner.bounds.upper_bound`) ignores that consecutive points must be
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
       r_{g,u}))` of :mod:`planner.bnb` satisfies :math:`R_n(q) \le \bar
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
       own total plus half the target gap when the plan is known (a path
       through a dropped cell cannot beat the plan by more), raised only
       when the cell budget demands it.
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

from planner.bnb import Trees, cell_gain_bound
from planner.bounds import upper_bound
from planner.lattice import search_box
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
#: Share of the target gap spent on pruning (cells within it of the plan are dropped).
PRUNE_SHARE = 0.5
#: Relative slack on distances and on the bound itself (rounding errs upward).
DIST_SLACK = 1e-9
BOUND_SLACK = 1e-12
#: Pairs of cells examined at once in the move relaxation (memory bound).
PAIR_CHUNK = 1 << 22
#: Side of the blocks of source cells in the move relaxation, in cells.
BLOCK_CELLS = 4
DEBUG = False


def _trees(problem: Problem) -> Trees:
    """The problem's users, channel and altitude (range) as :mod:`planner.bnb` bounds them."""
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

    The gain bound is :func:`planner.bnb.cell_gain_bound`'s, so that it covers
    every channel model and altitude range the branch and bound covers.
    """
    trees = _trees(problem)
    halves = np.full((len(centre), 2), half)
    gains = cell_gain_bound(centre, halves, trees.users_m[row], trees.present[row], trees)
    return np.asarray(slot_scorer(rates, problem.max_power_w)(gains))


def _point_dist(centre: FloatArray, half: float, point: FloatArray) -> FloatArray:
    """Distance from every cell to a point."""
    g = np.maximum(np.abs(centre - point) - half, 0.0)
    return np.asarray(np.sqrt((g * g).sum(axis=-1)))


def _spread_bits(k: np.ndarray) -> np.ndarray:
    """Interleave zeros between the bits of non-negative integers below 2**21 (Morton codes)."""
    k = k.astype(np.uint64) & np.uint64(0x1FFFFF)
    for shift, mask in (
        (32, 0x1F00000000FFFF),
        (16, 0x1F0000FF0000FF),
        (8, 0x100F00F00F00F00F),
        (4, 0x10C30C30C30C30C3),
        (2, 0x1249249249249249),
    ):
        k = (k | (k << np.uint64(shift))) & np.uint64(mask)
    return k


class _Quadtree:
    """The cells of one slot at one level, as a quadtree for range maxima within reach.

    The cells are sorted in Morton order, so that every quadtree node is a
    contiguous run of cells; built once, it serves the forward and the
    backward programme with different values.
    """

    def __init__(self, cells: FloatArray, half: float) -> None:
        self.side = 2.0 * half
        origin = cells.min(axis=0) - half if len(cells) else np.zeros(2)
        key = np.floor((cells - origin) / self.side).astype(np.int64)
        depth = int(key.max()).bit_length() if len(cells) else 0
        self.depth = max(0, min(depth, 20) - 2)
        code = (_spread_bits(key[:, 0]) << np.uint64(1)) | _spread_bits(key[:, 1])
        self.order = np.argsort(code, kind="stable")
        code, key = code[self.order], key[self.order]
        self.starts: list[np.ndarray] = []
        self.boxes: list[FloatArray] = []  # (xlo, ylo, xhi, yhi) of member centres
        for j in range(self.depth + 1):
            shifted = code >> np.uint64(2 * j)
            first = np.flatnonzero(np.r_[True, shifted[1:] != shifted[:-1]])
            lo = origin + ((key[first] >> j) << j) * self.side + half
            self.starts.append(first)
            self.boxes.append(np.concatenate([lo, lo + (2**j - 1) * self.side], axis=1))
        # Children of the nodes of depth j: the runs of depth j-1 starting inside theirs.
        self.children: list[tuple[np.ndarray, np.ndarray]] = [(np.empty(0), np.empty(0))]
        for j in range(1, self.depth + 1):
            ends = np.r_[self.starts[j][1:], len(code)]
            c0 = np.searchsorted(self.starts[j - 1], self.starts[j])
            self.children.append((c0, np.searchsorted(self.starts[j - 1], ends) - c0))

    def best_within(self, dst: FloatArray, value: FloatArray, reach: float) -> FloatArray:
        """For each cell of ``dst``: the best ``value`` over the tree's cells within ``reach``.

        Exact.  A node whose every cell centre is within reach of a
        destination's centre counts with its best value (the centres' distance
        bounds the cells'), a node whose cells are all out of reach is
        skipped, a node whose best value cannot improve the destination's
        answer is dropped, and only the rest is split; at the leaves cells
        are compared one by one.
        """
        out = np.full(len(dst), -np.inf)
        if not len(dst) or not len(value) or not np.isfinite(value).any():
            return out
        value = value[self.order]
        side, limit = self.side, reach * reach
        top_nodes = len(self.starts[self.depth])
        pair_d = np.repeat(np.arange(len(dst)), top_nodes)
        pair_n = np.tile(np.arange(top_nodes), len(dst))
        for j in range(self.depth, -1, -1):
            top = np.maximum.reduceat(value, self.starts[j])
            keep = top[pair_n] > out[pair_d]
            pair_d, pair_n = pair_d[keep], pair_n[keep]
            dc, bx = dst[pair_d], self.boxes[j][pair_n]
            gx = np.maximum(np.maximum(bx[:, 0] - dc[:, 0], dc[:, 0] - bx[:, 2]) - side, 0.0)
            gy = np.maximum(np.maximum(bx[:, 1] - dc[:, 1], dc[:, 1] - bx[:, 3]) - side, 0.0)
            meets = gx * gx + gy * gy <= limit
            if j == 0:
                np.maximum.at(out, pair_d[meets], top[pair_n[meets]])
                break
            fx = np.maximum(np.abs(dc[:, 0] - bx[:, 0]), np.abs(dc[:, 0] - bx[:, 2]))
            fy = np.maximum(np.abs(dc[:, 1] - bx[:, 1]), np.abs(dc[:, 1] - bx[:, 3]))
            full = fx * fx + fy * fy <= limit
            np.maximum.at(out, pair_d[full], top[pair_n[full]])
            split = meets & ~full
            pair_d, pair_n = pair_d[split], pair_n[split]
            c0, count = self.children[j]
            n_child = count[pair_n]
            offset = np.arange(int(n_child.sum())) - np.repeat(
                np.cumsum(n_child) - n_child, n_child
            )
            pair_n = np.repeat(c0[pair_n], n_child) + offset
            pair_d = np.repeat(pair_d, n_child)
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
    box = search_box(problem)
    span = np.maximum(box[2:] - box[:2], 0.0)
    side = max(float(span.max()), step) / FIRST_CELLS_PER_SIDE
    counts = np.maximum(np.ceil(span / side), 1).astype(int)
    ii, jj = np.meshgrid(np.arange(counts[0]), np.arange(counts[1]), indexing="ij")
    grid = box[:2] + (np.stack([ii.ravel(), jj.ravel()], axis=-1) + 0.5) * side
    half = side / 2.0
    inner = n - 1  # slots 1..N-1 carry free points
    cells = [_in_lens(problem, grid, half, k) for k in range(1, n)]
    # Dropping the cells that cannot beat the plan by half the target gap costs at most
    # that half in the bound (the stopping rule allows the whole of it).
    threshold = (
        -np.inf
        if lower_bps_hz is None
        else float(lower_bps_hz) + PRUNE_SHARE * target_gap * abs(float(lower_bps_hz))
    )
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
        trees = [_Quadtree(c, half) for c in cells]
        forward = [
            np.where(_point_dist(cells[0], half, problem.start_m) <= reach, values[0], -np.inf)
        ]
        for k in range(1, inner):
            forward.append(values[k] + trees[k - 1].best_within(cells[k], forward[k - 1], reach))
        backward = [np.empty(0)] * inner
        backward[-1] = np.where(
            _point_dist(cells[-1], half, problem.end_m) <= reach, end_value, -np.inf
        )
        for k in range(inner - 2, -1, -1):
            backward[k] = trees[k + 1].best_within(cells[k], values[k + 1] + backward[k + 1], reach)
        through = [f + b for f, b in zip(forward, backward, strict=True)]
        chain = float(max(t.max() for t in through))
        level_bound = max(chain, dropped)
        best = min(best, level_bound)
        if DEBUG:
            print(_level, [len(c) for c in cells], level_bound, dropped)
        if lower_bps_hz is not None and best - lower_bps_hz <= target_gap * abs(best):
            break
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
        offsets = np.array([[-1.0, -1.0], [-1.0, 1.0], [1.0, -1.0], [1.0, 1.0]]) * half
        cells = [
            _in_lens(problem, (c[m][:, None, :] + offsets[None]).reshape(-1, 2), half, k + 1)
            for k, (c, m) in enumerate(zip(cells, kept, strict=True))
        ]
    return _inflate(best)


def certified_bound(problem: Problem, total_bps_hz: float) -> float:
    """``global``'s certificate for a plan of total ``total_bps_hz``.

    The per-slot bound (:func:`planner.bounds.upper_bound`) first; when it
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
