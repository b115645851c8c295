r""":func:`planner.bnb.maximise` for many problems on one shared tree whose disks share centres.

The per-slot bound of :mod:`planner.bounds` poses one problem per slot over the
fixed users' tree, each the slot's reachable lens: two disks centred on the
start and the end, with radii that differ per slot.  :func:`planner.bnb.maximise`
tests every (cell, problem) pair against both disks, computing the distance
per pair; with common centres the distance of a cell to a disk centre is the
same for every problem, so :func:`maximise_shared` computes it once per cell
and compares it with every problem's radius.  The distances are computed by
the same operations on the same operands, so the comparisons, and with them
every candidate, pruning decision and bound, are the same bits as
:func:`planner.bnb.maximise`'s (tested on random instances).

Any other layout (one tree per problem, centres that differ) is handed to
:func:`planner.bnb.maximise` itself.
"""

from __future__ import annotations

import numpy as np

from planner.bnb import (
    AllowedRegion,
    BnBResult,
    Disks,
    Score,
    Trees,
    _gains,
    _inside,
    _project,
    _Search,
    cell_gain_bound,
    maximise,
)
from planner.model import BoolArray, FloatArray


def _common_centres(disks: Disks) -> bool:
    return bool(np.all(disks.centres == disks.centres[:1]))


def maximise_shared(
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
    """:func:`planner.bnb.maximise`'s result for the same arguments (see module docstring)."""
    n_problems = len(disks.tree)
    if len(trees.box) != 1 or n_problems <= 1 or not _common_centres(disks):
        return maximise(
            trees,
            disks,
            score,
            rel_gap=rel_gap,
            abs_gap=abs_gap,
            max_depth=max_depth,
            initial_grid=initial_grid,
            max_cells=max_cells,
            split=split,
            airspace=airspace,
        )
    state = _Search(n_problems, rel_gap, abs_gap)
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
    lens = _Lens(disks)

    ticks = 2.0 * np.arange(split) - (split - 1)
    offsets = np.stack(np.meshgrid(ticks, ticks, indexing="ij"), axis=-1).reshape(-1, 2)
    ticks = (np.arange(initial_grid) + 0.5) / initial_grid
    gx, gy = np.meshgrid(ticks, ticks, indexing="ij")
    unit = np.stack([gx.ravel(), gy.ravel()], axis=-1)
    span = trees.box[:, 2:] - trees.box[:, :2]
    centre = (trees.box[:, None, :2] + unit[None] * span[:, None, :]).reshape(-1, 2)
    half = np.repeat(span / (2 * initial_grid), len(unit), axis=0)
    users, present = trees.users_m[:1], trees.present[:1]
    for _ in range(max_depth):
        both = score(
            np.concatenate(
                [
                    cell_gain_bound(centre, half, users, present, trees),
                    _gains(centre, users, present, trees),
                ]
            )
        )
        upper_cell, value_cell = both[: len(centre)], both[len(centre) :]
        if airspace is not None:
            upper_cell = np.where(airspace.cells_forbidden(centre, half), -np.inf, upper_cell)
            value_cell = np.where(airspace.points_allowed(centre), value_cell, -np.inf)
        keep = _step(state, lens, centre, half, upper_cell, value_cell)
        if not keep.any():
            break
        if keep.sum() * split * split > max_cells:
            idx = np.flatnonzero(keep)
            order = idx[np.argsort(-upper_cell[idx], kind="stable")]
            lost = order[max_cells // (split * split) :]
            keep[lost] = False
            cols = np.flatnonzero(state.open)
            meets = lens.meets(centre[lost], half[lost], cols)
            gone = np.where(meets, upper_cell[lost][:, None], -np.inf).max(axis=0, initial=-np.inf)
            state.dropped[cols] = np.maximum(state.dropped[cols], gone)
        centre, half = centre[keep], half[keep]
        child = half / split
        centre = (centre[:, None, :] + offsets[None] * child[:, None, :]).reshape(-1, 2)
        half = np.repeat(child, split * split, axis=0)
    upper = np.maximum(np.maximum(state.lower, state.dropped), state.remaining)
    return BnBResult(point_m=state.best, value=state.lower, upper=upper)


class _Lens:
    """The problems' disks: one centre per disk for all problems, a radius per problem."""

    def __init__(self, disks: Disks) -> None:
        self.centres = disks.centres[0]  # (D, 2)
        self.radii_sq = disks.radii**2  # (B, D), as bnb squares them

    def meets(self, centre: FloatArray, half: FloatArray, cols: np.ndarray) -> BoolArray:
        """``(C, len(cols))``: the cell meets every disk of the problem (``bnb._meets_shared``)."""
        out = np.ones((len(centre), len(cols)), dtype=bool)
        for d in range(len(self.centres)):
            gap = np.maximum(
                np.abs(self.centres[None, None, d, :] - centre[:, None, :]) - half[:, None, :], 0.0
            )
            dist = np.einsum("cbk,cbk->cb", gap, gap)
            out &= dist <= self.radii_sq[None, cols, d]
        return out

    def holds(self, centre: FloatArray, cols: np.ndarray) -> BoolArray:
        """``(C, len(cols))``: the cell's centre is inside every disk of the problem."""
        out = np.ones((len(centre), len(cols)), dtype=bool)
        for d in range(len(self.centres)):
            off = self.centres[None, None, d, :] - centre[:, None, :]
            dist = np.einsum("cbk,cbk->cb", off, off)
            out &= dist <= self.radii_sq[None, cols, d]
        return out


def _step(
    state: _Search,
    lens: _Lens,
    centre: FloatArray,
    half: FloatArray,
    upper: FloatArray,
    value: FloatArray,
) -> BoolArray:
    """``bnb._shared_step`` with the distances computed once per cell."""
    cols = np.flatnonzero(state.open)
    meets = lens.meets(centre, half, cols)
    cand = np.where(lens.holds(centre, cols), value[:, None], -np.inf)
    pick = cand.argmax(axis=0)
    state.offer(cols, cand[pick, np.arange(len(cols))], centre[pick])
    active = meets & (upper[:, None] > (state.lower + state.tolerance())[None, cols])
    gone = np.where(meets & ~active, upper[:, None], -np.inf).max(axis=0, initial=-np.inf)
    state.dropped[cols] = np.maximum(state.dropped[cols], gone)
    state.remaining[cols] = np.where(active, upper[:, None], -np.inf).max(axis=0, initial=-np.inf)
    state.open[cols] = active.any(axis=0)
    return np.asarray(active.any(axis=1))
