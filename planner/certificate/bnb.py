r"""Certified maximisation of a slot's value over a region, by branch and bound.

The value of a slot at breaking point ``q`` is a function ``f(a(q))`` of the
normalised worst-user gains (e.g. the exact sum rate of :mod:`planner.power`,
or minus the least power that meets the minimum rates).  Every such ``f`` used
here is non-decreasing in each gain, and over an axis-aligned cell ``B``

.. math:: a_g(q) \le \bar a_g(B) = \frac{\gamma_0}{H^2 + \max_u
          \operatorname{dist}^2(B, r_{g,u})} \qquad \forall q \in B,

so :math:`f(\bar a(B))` bounds ``f`` on the cell.  Cells are split in four
until the best value found is within the requested gap of every remaining
bound; the returned ``upper`` is always a valid bound, whatever the budget.

The region of a problem is the intersection of disks (the speed limit, the
reachability constraint ``eq. qmobile``, the reachable lens of a slot) with a
box.  Restricting the search to the bounding box of the users and the disk
centres loses nothing: projecting onto a convex set that holds every user and
every centre shortens every user distance and keeps every disk constraint.

Several problems may share one *tree* (the same users: fixed users over many
slots), so that each cell is bounded and evaluated once for all of them.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from planner import _jit
from planner.certificate import _kernels as _cert_kernels
from planner.channel import ChannelModel
from planner.model import BoolArray, FloatArray, IntArray, max_last_axis, normalised_gains

Score = Callable[[FloatArray], FloatArray]


class AllowedRegion(Protocol):
    """What :func:`maximise` asks of an airspace (:class:`planner.airspace.zones.AirspaceGeometry`).
    """

    def points_allowed(self, points_m: FloatArray) -> BoolArray: ...

    def cells_forbidden(self, centre_m: FloatArray, half_m: FloatArray) -> BoolArray: ...


DEBUG = False


@dataclass(frozen=True)
class Trees:
    """User sets the problems are posed over (``K`` trees)."""

    users_m: FloatArray  # (K, G, U, 2)
    present: BoolArray  # (K, G)
    box: FloatArray  # (K, 4): xmin, ymin, xmax, ymax of the search domain
    altitude_m: float
    gamma0: float
    channel: ChannelModel | None = field(default=None, kw_only=True)  # issue 12
    #: Issue 12: the altitude is a variable in ``[min, max]`` (bounds over the whole range).
    altitude_range_m: tuple[float, float] | None = field(default=None, kw_only=True)


@dataclass(frozen=True)
class Disks:
    """Per-problem disk constraints ``||q - centre|| <= radius`` (``B`` problems, ``D`` disks)."""

    tree: IntArray  # (B,) tree index of each problem
    centres: FloatArray  # (B, D, 2)
    radii: FloatArray  # (B, D)


@dataclass(frozen=True)
class BnBResult:
    point_m: FloatArray  # (B, 2) best point found (NaN when none is feasible)
    value: FloatArray  # (B,) its value (-inf when none)
    upper: FloatArray  # (B,) certified upper bound over the region (-inf: region empty/infeasible)


def cell_gain_bound(
    centre: FloatArray, half: FloatArray, users: FloatArray, present: BoolArray, trees: Trees
) -> FloatArray:
    """Upper bounds of every group's gain over cells ``(C, 2)`` with users ``(C, G, U, 2)``."""
    gx = np.abs(users[..., 0] - centre[:, 0, None, None])
    gx -= half[:, 0, None, None]
    np.maximum(gx, 0.0, out=gx)
    gy = np.abs(users[..., 1] - centre[:, 1, None, None])
    gy -= half[:, 1, None, None]
    np.maximum(gy, 0.0, out=gy)
    gx *= gx
    gy *= gy
    gx += gy
    if trees.altitude_range_m is not None:
        gains = _range_gain_bound(trees, max_last_axis(gx))
    elif trees.channel is not None and not trees.channel.free_space:
        # Issue 12: the gain falls with the distance, so the nearest point bounds it too.
        gains = trees.channel.gains(
            trees.gamma0, trees.altitude_m, trees.altitude_m**2 + max_last_axis(gx)
        )
    else:
        gains = trees.gamma0 / (trees.altitude_m**2 + max_last_axis(gx))
    return gains if present.all() else np.where(present, gains, 0.0)


def free_space_gains(
    trees: Trees,
    centre: FloatArray,
    half: FloatArray,
    probe: FloatArray | None,
    rows: IntArray,
) -> FloatArray | None:
    """The compiled :func:`cell_gain_bound` of cells ``(C, 2)`` (half-sides ``(C, 2)``), then
    :func:`_gains` at ``probe (C, 2)`` if given, in one ``(C or 2C, G)`` array; cell ``i``
    sees the users of tree ``rows[i]``.  ``None`` when the kernels are off or the channel is
    not free space at one altitude (the numpy functions cover those).
    """
    if not _jit.enabled() or trees.altitude_range_m is not None:
        return None
    if trees.channel is not None and not trees.channel.free_space:
        return None
    return _cert_kernels.gain_bounds(
        np.ascontiguousarray(centre, dtype=np.float64),
        np.ascontiguousarray(half, dtype=np.float64),
        np.ascontiguousarray(centre[:0] if probe is None else probe, dtype=np.float64),
        np.ascontiguousarray(rows, dtype=np.intp),
        np.ascontiguousarray(trees.users_m, dtype=np.float64),
        np.ascontiguousarray(trees.present, dtype=np.bool_),
        float(trees.altitude_m) ** 2,
        float(trees.gamma0),
    )


#: Issue 12: sub-intervals of the altitude range in the cell bound, levels of the probes.
ALTITUDE_BOUND_PIECES = 32
ALTITUDE_PROBE_LEVELS = 8


def _range_gain_bound(trees: Trees, sq_distance_m2: FloatArray) -> FloatArray:
    r"""Issue 12: :math:`\max_{H \in [H_{\min}, H_{\max}]} a(H, d)` bounded from above.

    On a piece :math:`[H_k, H_{k+1}]` the free-space factor is largest at
    :math:`H_k` and the excess loss least at :math:`H_{k+1}` (the highest
    elevation), so :math:`\gamma_0 / (H_k^2 + d^2) \cdot 10^{-\ell(H_{k+1}, d)/10}`
    bounds the gain there; the bound is the largest over the pieces.
    """
    assert trees.altitude_range_m is not None
    lo, hi = trees.altitude_range_m
    free = trees.channel is None or trees.channel.free_space
    if free or hi <= lo:
        return np.asarray(trees.gamma0 / (lo**2 + sq_distance_m2))
    assert trees.channel is not None
    edges = np.linspace(lo, hi, ALTITUDE_BOUND_PIECES + 1)
    best = np.zeros_like(sq_distance_m2)
    for h_lo, h_hi in itertools.pairwise(edges):
        loss = trees.channel.excess_loss_db(h_hi, h_hi**2 + sq_distance_m2)
        bound = trees.gamma0 / (h_lo**2 + sq_distance_m2) * 10.0 ** (-loss / 10.0)
        np.maximum(best, bound, out=best)
    return best


def _gains(points: FloatArray, users: FloatArray, present: BoolArray, trees: Trees) -> FloatArray:
    """Gains at candidate points; issue 12: with an altitude range, each group's best level."""
    if trees.altitude_range_m is None:
        return normalised_gains(
            points, users, present, trees.altitude_m, trees.gamma0, trees.channel
        )
    lo, hi = trees.altitude_range_m
    levels = np.linspace(lo, hi, ALTITUDE_PROBE_LEVELS) if hi > lo else np.array([lo])
    if trees.channel is None or trees.channel.free_space:
        levels = levels[:1]
    return np.asarray(
        np.max(
            [
                normalised_gains(points, users, present, z, trees.gamma0, trees.channel)
                for z in levels
            ],
            axis=0,
        )
    )


def _inside(points: FloatArray, centres: FloatArray, radii: FloatArray) -> BoolArray:
    """``points (P, 2)`` inside every disk of ``centres (P, D, 2)``, ``radii (P, D)``."""
    d = points[:, None, :] - centres
    return np.asarray(np.all(np.einsum("pdk,pdk->pd", d, d) <= radii**2, axis=-1))


def _project(
    points: FloatArray, centres: FloatArray, radii: FloatArray, passes: int = 2
) -> FloatArray:
    """Move ``points (P, 2)`` into the disks by successive radial projections (may still miss)."""
    out = points
    for _ in range(passes):
        for d in range(centres.shape[1]):
            off = out - centres[:, d]
            dist = np.sqrt(np.einsum("pk,pk->p", off, off))
            scale = radii[:, d] * (1.0 - 1e-12) / np.maximum(dist, 1e-300)
            out = np.where((dist > radii[:, d])[:, None], centres[:, d] + off * scale[:, None], out)
    return out


def _box_meets_disks(
    centre: FloatArray, half: FloatArray, centres: FloatArray, radii: FloatArray
) -> BoolArray:
    gap = np.maximum(np.abs(centres - centre[:, None, :]) - half[:, None, :], 0.0)
    return np.asarray(np.all(np.einsum("pdk,pdk->pd", gap, gap) <= radii**2, axis=-1))


def maximise(
    trees: Trees,
    disks: Disks,
    score: Score,
    *,
    rel_gap: float = 1e-4,
    abs_gap: float = 1e-9,
    max_depth: int = 40,
    initial_grid: int = 8,
    max_cells: int = 8192,
    split: int = 2,
    airspace: AllowedRegion | None = None,
) -> BnBResult:
    """Maximise ``score(a(q))`` over each problem's region (see module docstring).

    With ``airspace`` (issue 9) the region also excludes what it forbids: a cell
    it wholly forbids is dropped and a candidate it forbids is not taken (the
    bound stays valid; the branch and bound just prunes more).

    Two layouts: one problem per tree (``disks.tree == arange(K)``), whose
    cells each serve one problem and take as candidate their centre moved
    into the region; or one tree shared by every problem (fixed users over
    many slots), whose cells are bounded once and tested against every
    problem's disks, the candidates being the centres plus each disk centre
    moved into the region.  Refine the best point with :func:`polish` when
    the maximiser itself matters.
    """
    n_problems = len(disks.tree)
    shared = len(trees.box) == 1 and n_problems > 1
    if not shared and not np.array_equal(disks.tree, np.arange(len(trees.box))):
        raise ValueError("maximise: one tree per problem, or one tree for all problems")
    state = _Search(n_problems, rel_gap, abs_gap)
    lens = _SharedDisks(disks) if shared else None
    if shared:
        # Candidates that cells may never reach: a region reduced to a point, for one.
        seeds = _project(
            disks.centres.reshape(-1, 2),
            np.repeat(disks.centres, disks.centres.shape[1], 0),
            np.repeat(disks.radii, disks.radii.shape[1], 0),
        )
        owner = np.repeat(np.arange(n_problems), disks.centres.shape[1])
        ok = _inside(seeds, disks.centres[owner], disks.radii[owner])
        values = score(_gains(seeds, trees.users_m[0], trees.present[0], trees))
        if airspace is not None:
            ok &= airspace.points_allowed(seeds)
        state.offer(owner[ok], values[ok], seeds[ok])

    # A cell splits into split x split children; offsets of their centres in half-widths.
    ticks = 2.0 * np.arange(split) - (split - 1)
    offsets = np.stack(np.meshgrid(ticks, ticks, indexing="ij"), axis=-1).reshape(-1, 2)
    # Initial cells: a grid over each tree's box.
    ticks = (np.arange(initial_grid) + 0.5) / initial_grid
    gx, gy = np.meshgrid(ticks, ticks, indexing="ij")
    unit = np.stack([gx.ravel(), gy.ravel()], axis=-1)
    span = trees.box[:, 2:] - trees.box[:, :2]
    cell_tree = np.repeat(np.arange(len(trees.box)), len(unit))
    centre = (trees.box[:, None, :2] + unit[None] * span[:, None, :]).reshape(-1, 2)
    half = np.repeat(span / (2 * initial_grid), len(unit), axis=0)

    for depth in range(max_depth):
        users = trees.users_m[:1] if shared or len(trees.box) == 1 else trees.users_m[cell_tree]
        present = trees.present[:1] if shared or len(trees.box) == 1 else trees.present[cell_tree]
        probe = (
            centre
            if shared
            else _project(centre, disks.centres[cell_tree], disks.radii[cell_tree], passes=1)
        )
        rows = cell_tree if not shared and len(trees.box) > 1 else np.zeros(len(centre), np.intp)
        gains = free_space_gains(trees, centre, half, probe, rows)
        if gains is None:
            gains = np.concatenate(
                [
                    cell_gain_bound(centre, half, users, present, trees),
                    _gains(probe, users, present, trees),
                ]
            )
        both = score(gains)
        upper_cell, value_cell = both[: len(centre)], both[len(centre) :]
        if airspace is not None:  # --- issue 9: forbidden cells and candidates
            upper_cell = np.where(airspace.cells_forbidden(centre, half), -np.inf, upper_cell)
            value_cell = np.where(airspace.points_allowed(probe), value_cell, -np.inf)
        if lens is not None and _jit.enabled():
            keep = _cert_kernels.shared_step(
                np.ascontiguousarray(centre),
                np.ascontiguousarray(half),
                np.ascontiguousarray(upper_cell),
                np.ascontiguousarray(value_cell),
                lens.centres_c,
                lens.radii_sq_c,
                state.lower,
                state.best,
                state.dropped,
                state.remaining,
                state.open,
                float(state.rel_gap),
                float(state.abs_gap),
            )
        elif lens is not None:
            keep = _shared_step(state, lens, centre, half, upper_cell, value_cell)
        else:
            keep = _paired_step(
                state, disks, cell_tree, centre, half, probe, upper_cell, value_cell
            )
        if DEBUG:
            print(depth, len(centre), int(keep.sum()))
        if not keep.any():
            break
        if keep.sum() * split * split > max_cells:
            # Over budget: keep the cells with the largest bounds; the rest's bounds still count.
            idx = np.flatnonzero(keep)
            order = idx[np.argsort(-upper_cell[idx], kind="stable")]
            lost = order[max_cells // (split * split) :]
            keep[lost] = False
            state.drop_cells(lens, cell_tree[lost], centre[lost], half[lost], upper_cell[lost])
        centre, half, cell_tree = centre[keep], half[keep], cell_tree[keep]
        child = half / split
        centre = (centre[:, None, :] + offsets[None] * child[:, None, :]).reshape(-1, 2)
        half = np.repeat(child, split * split, axis=0)
        cell_tree = np.repeat(cell_tree, split * split)
    upper = np.maximum(np.maximum(state.lower, state.dropped), state.remaining)
    return BnBResult(point_m=state.best, value=state.lower, upper=upper)


class _Search:
    """Per-problem bookkeeping of :func:`maximise`: best value and point, discarded bounds."""

    def __init__(self, n_problems: int, rel_gap: float, abs_gap: float) -> None:
        self.lower = np.full(n_problems, -np.inf)
        self.best = np.full((n_problems, 2), np.nan)
        self.dropped = np.full(n_problems, -np.inf)  # bounds of cells no longer searched
        self.remaining = np.full(n_problems, -np.inf)  # bounds of cells still searched
        self.open = np.ones(n_problems, dtype=bool)  # gap not closed yet
        self.rel_gap, self.abs_gap = rel_gap, abs_gap

    def offer(self, problem: np.ndarray, value: FloatArray, point: FloatArray) -> None:
        """Candidates ``value`` at ``point`` for ``problem`` (indices may repeat)."""
        if not len(problem):
            return
        order = np.lexsort((-value, problem))
        first = np.ones(len(order), dtype=bool)
        first[1:] = problem[order][1:] != problem[order][:-1]
        top = order[first]
        better = value[top] > self.lower[problem[top]]
        self.lower[problem[top][better]] = value[top][better]
        self.best[problem[top][better]] = point[top][better]

    def tolerance(self) -> FloatArray:
        finite = np.where(np.isfinite(self.lower), self.lower, 0.0)
        return np.maximum(self.abs_gap, self.rel_gap * np.abs(finite))

    def drop_cells(
        self,
        lens: _SharedDisks | None,
        cell_tree: np.ndarray,
        centre: FloatArray,
        half: FloatArray,
        upper: FloatArray,
    ) -> None:
        if lens is not None:
            cols = np.flatnonzero(self.open)
            meets = lens.meets(centre, half, cols)
            gone = np.where(meets, upper[:, None], -np.inf).max(axis=0, initial=-np.inf)
            self.dropped[cols] = np.maximum(self.dropped[cols], gone)
        else:
            np.maximum.at(self.dropped, cell_tree, upper)


class _SharedDisks:
    """The problems' disks in the shared layout (one tree, every problem tested per cell).

    When every problem has the same disk centres (the per-slot lens of
    :mod:`planner.certificate.bounds`: the start and the end, with radii per slot) a cell's
    distance to a centre is computed once and compared with every problem's
    radius; otherwise per (cell, problem) pair.  Both are the same operations
    on the same operands, so the comparisons are the same bits either way
    (``tests/planner/certificate/test_bnb_shared.py``).
    """

    def __init__(self, disks: Disks, *, common: bool | None = None) -> None:
        if common is None:
            common = bool(np.all(disks.centres == disks.centres[:1]))
        self.common = common
        self.centres = disks.centres[:1] if common else disks.centres  # (1 or B, D, 2)
        self.radii_sq = disks.radii**2  # (B, D)
        # Contiguous float64 copies for the compiled step (certificate._kernels.shared_step).
        self.centres_c = np.ascontiguousarray(self.centres, dtype=np.float64)
        self.radii_sq_c = np.ascontiguousarray(self.radii_sq, dtype=np.float64)

    def _centres(self, cols: np.ndarray) -> FloatArray:
        return self.centres if self.common else self.centres[cols]

    def meets(self, centre: FloatArray, half: FloatArray, cols: np.ndarray) -> BoolArray:
        """``(C, len(cols))``: the cell meets every disk of problem ``cols[b]``."""
        centres = self._centres(cols)
        out = np.ones((len(centre), len(cols)), dtype=bool)
        for d in range(centres.shape[1]):
            gap = np.maximum(
                np.abs(centres[None, :, d, :] - centre[:, None, :]) - half[:, None, :], 0.0
            )
            out &= np.einsum("cbk,cbk->cb", gap, gap) <= self.radii_sq[None, cols, d]
        return out

    def holds(self, centre: FloatArray, cols: np.ndarray) -> BoolArray:
        """``(C, len(cols))``: the cell's centre is inside every disk of problem ``cols[b]``."""
        centres = self._centres(cols)
        out = np.ones((len(centre), len(cols)), dtype=bool)
        for d in range(centres.shape[1]):
            off = centres[None, :, d, :] - centre[:, None, :]
            out &= np.einsum("cbk,cbk->cb", off, off) <= self.radii_sq[None, cols, d]
        return out


def _shared_step(
    state: _Search,
    lens: _SharedDisks,
    centre: FloatArray,
    half: FloatArray,
    upper: FloatArray,
    value: FloatArray,
) -> BoolArray:
    # Only problems whose gap is still open need looking at.
    cols = np.flatnonzero(state.open)
    meets = lens.meets(centre, half, cols)
    holds = lens.holds(centre, cols)
    cand = np.where(holds, value[:, None], -np.inf)
    pick = cand.argmax(axis=0)
    state.offer(cols, cand[pick, np.arange(len(cols))], centre[pick])
    active = meets & (upper[:, None] > (state.lower + state.tolerance())[None, cols])
    gone = np.where(meets & ~active, upper[:, None], -np.inf).max(axis=0, initial=-np.inf)
    state.dropped[cols] = np.maximum(state.dropped[cols], gone)
    state.remaining[cols] = np.where(active, upper[:, None], -np.inf).max(axis=0, initial=-np.inf)
    state.open[cols] = active.any(axis=0)
    return np.asarray(active.any(axis=1))


def _paired_step(
    state: _Search,
    disks: Disks,
    cell_tree: np.ndarray,
    centre: FloatArray,
    half: FloatArray,
    probe: FloatArray,
    upper: FloatArray,
    value: FloatArray,
) -> BoolArray:
    c, r = disks.centres[cell_tree], disks.radii[cell_tree]
    meets = _box_meets_disks(centre, half, c, r)
    holds = _inside(probe, c, r)
    state.offer(cell_tree[holds & meets], value[holds & meets], probe[holds & meets])
    active = meets & (upper > state.lower[cell_tree] + state.tolerance()[cell_tree])
    np.maximum.at(state.dropped, cell_tree[meets & ~active], upper[meets & ~active])
    state.remaining = np.full(len(disks.tree), -np.inf)
    np.maximum.at(state.remaining, cell_tree[active], upper[active])
    return np.asarray(active)


def polish(
    trees: Trees,
    disks: Disks,
    score: Score,
    point_m: FloatArray,
    step_m: FloatArray,
    *,
    iterations: int = 24,
) -> tuple[FloatArray, FloatArray]:
    """Zoom search from feasible ``point_m (B, 2)``: never leaves the region, never worsens.

    Each iteration evaluates a 5 x 5 stencil of half-width ``step`` around the
    current point, moves to the best feasible one and halves ``step``.
    Returns the polished points and their values.
    """
    ticks = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
    offsets = np.stack(np.meshgrid(ticks, ticks, indexing="ij"), axis=-1).reshape(-1, 2)
    n_problems, n_off = len(point_m), len(offsets)
    owner = np.repeat(np.arange(n_problems), n_off)
    users = trees.users_m[disks.tree][owner]
    present = trees.present[disks.tree][owner]
    centres, radii = disks.centres[owner], disks.radii[owner]
    rows = np.arange(n_problems)
    point = point_m.copy()
    step = step_m.astype(np.float64).copy()
    value = np.full(n_problems, -np.inf)
    for _ in range(iterations):
        cand = (point[:, None, :] + step[:, None, None] * offsets[None]).reshape(-1, 2)
        vals = score(_gains(cand, users, present, trees))
        vals = np.where(_inside(cand, centres, radii), vals, -np.inf).reshape(n_problems, n_off)
        pick = vals.argmax(axis=1)
        better = vals[rows, pick] > value
        point = np.where(better[:, None], cand.reshape(n_problems, n_off, 2)[rows, pick], point)
        value = np.where(better, vals[rows, pick], value)
        step = step * 0.5
    return point, value
