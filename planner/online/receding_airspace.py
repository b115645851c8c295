r"""The receding-horizon decision with an airspace: the lattice and its allowed moves
prepared once per session.

The offline search (:func:`planner.lattice.search.lattice_search`) lays its lattice over each
problem's own box and tests every move against the zones anew (or from a one-entry
cache).  A receding decision poses a new problem every slot, from a new start, so that
work was repeated every slot.  Here the lattice is anchored at the origin, with a fixed
spacing :math:`h = S_{\max} / 8` (:data:`planner.online.receding.CELLS_PER_STEP`), over the
session's whole ellipse :math:`|q - q_0| + |q - q_N| \le N S_{\max}` (every breaking
point of the session lies in it), and its allowed moves are tested once per session
configuration and process (:func:`session_lattice`, cached on the immutable airspace,
step and ends).  Each decision then takes the cells of its horizon's lens, values them
once (the users are fixed over the horizon), and runs the dynamic programme with the
dilation restricted to the allowed moves; only the moves from the UAV's position and to
the end, off the lattice, are tested per decision.  The plan is refined as before
(:func:`planner.lattice.search.tube_refine` with its separating lines).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from planner.lattice.airspace import move_mask
from planner.lattice.dilation import disk_dilation
from planner.lattice.grid import MOVE_SHRINK
from planner.model import BoolArray, FloatArray, IntArray

if TYPE_CHECKING:  # the airspace stack (shapely, scipy) loads with an airspace only (issue 22)
    from planner.airspace.zones import Airspace, AirspaceGeometry


@dataclass(frozen=True)
class SessionLattice:
    """The lattice of a session and its allowed one-slot moves (read-only arrays)."""

    spacing_m: float
    xs: FloatArray  # (nx,)
    ys: FloatArray  # (ny,)
    usable: BoolArray  # (nx, ny): allowed points in the session's ellipse
    offsets: IntArray  # (O, 2): moves of at most one slot, in cells
    ok: BoolArray  # (O, nx, ny): the move by offsets[o] into cell (i, j) is allowed
    all_ok: BoolArray  # (nx, ny): every move into the cell is allowed
    #: ``(nx, ny)``: the row of :attr:`sources` of a usable cell with a disallowed move, else -1
    partial_row: IntArray
    #: ``(R, O)``: flat source cell ``i * ny + j`` of each allowed move into a partial cell,
    #: ``nx * ny`` (the ``-inf`` sentinel of :func:`_partial_moves_max`) where it is not
    sources: IntArray


def _ellipse_box(start: FloatArray, end: FloatArray, span_m: float) -> FloatArray:
    """Bounding box of :math:`|q - start| + |q - end| \\le span`."""
    centre = 0.5 * (start + end)
    a = 0.5 * span_m
    c = 0.5 * float(np.linalg.norm(end - start))
    b = math.sqrt(max(a * a - c * c, 0.0))
    theta = math.atan2(end[1] - start[1], end[0] - start[0])
    half = np.array(
        [
            math.hypot(a * math.cos(theta), b * math.sin(theta)),
            math.hypot(a * math.sin(theta), b * math.cos(theta)),
        ]
    )
    return np.concatenate([centre - half, centre + half])


@functools.lru_cache(maxsize=32)
def session_lattice(
    airspace: Airspace,
    step_m: float,
    start: tuple[float, float],
    end: tuple[float, float],
    span_m: float,
    cells_per_step: float,
) -> SessionLattice:
    """The lattice of a session from ``start`` to ``end`` within ``span_m = N S_max``."""
    from planner.airspace.zones import geometry

    geom = geometry(airspace, step_m)
    h = step_m / cells_per_step
    q0, qn = np.array(start), np.array(end)
    box = _ellipse_box(q0, qn, span_m * (1 + 1e-9))
    if geom.hull is not None:
        lo, hi = np.array(geom.hull.bounds[:2]), np.array(geom.hull.bounds[2:])
        box = np.concatenate([np.maximum(box[:2], lo), np.minimum(box[2:], hi)])
    first = np.floor(box[:2] / h).astype(int)
    last = np.ceil(box[2:] / h).astype(int)
    xs = h * np.arange(first[0], last[0] + 1)
    ys = h * np.arange(first[1], last[1] + 1)
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)
    flat = grid.reshape(-1, 2)
    in_ellipse = np.linalg.norm(flat - q0, axis=1) + np.linalg.norm(flat - qn, axis=1) <= span_m
    usable = (in_ellipse & geom.points_allowed(flat)).reshape(grid.shape[:2])
    reach = step_m * MOVE_SHRINK / h
    r = math.floor(reach)
    ii, jj = np.mgrid[-r : r + 1, -r : r + 1]
    keep = ii**2 + jj**2 <= reach**2
    offsets = np.stack([ii[keep], jj[keep]], axis=1).astype(np.intp)
    ok = move_mask(geom, grid, offsets, h, usable)
    all_ok = np.all(ok, axis=0)
    partial_row, sources = _move_sources(usable & ~all_ok, offsets, ok)
    for a in (xs, ys, usable, offsets, ok, all_ok, partial_row, sources):
        a.flags.writeable = False
    return SessionLattice(h, xs, ys, usable, offsets, ok, all_ok, partial_row, sources)


def _move_sources(
    partial: BoolArray, offsets: IntArray, ok: BoolArray
) -> tuple[IntArray, IntArray]:
    """The move table of the partial cells (see :class:`SessionLattice`)."""
    nx, ny = partial.shape
    ci, cj = np.nonzero(partial)
    row = np.full((nx, ny), -1, dtype=np.intp)
    row[ci, cj] = np.arange(len(ci))
    si = ci[:, None] - offsets[None, :, 0]
    sj = cj[:, None] - offsets[None, :, 1]
    allowed = ok[:, ci, cj].T & (si >= 0) & (si < nx) & (sj >= 0) & (sj < ny)
    return row, np.where(allowed, si * ny + sj, nx * ny).astype(np.intp)


def _partial_moves_max(
    lat: SessionLattice, carried: FloatArray, i0: int, j0: int, pi: IntArray, pj: IntArray
) -> FloatArray:
    """``(C,)``: the best of ``carried`` (the window at ``(i0, j0)`` of the session grid)
    over the allowed moves into the partial cells ``(pi, pj)`` of the window (``-inf``
    where none): :func:`_gather`'s maximum, by the session's move table."""
    nx, ny = lat.usable.shape
    flat = np.full(nx * ny + 1, -np.inf)
    flat[:-1].reshape(nx, ny)[i0 : i0 + carried.shape[0], j0 : j0 + carried.shape[1]] = carried
    rows = lat.partial_row[pi + i0, pj + j0]
    return np.asarray(flat[lat.sources[rows]].max(axis=1))


def airspace_lattice_plan(
    values: Callable[[FloatArray, FloatArray], FloatArray],
    geom: AirspaceGeometry,
    lat: SessionLattice,
    ends_m: FloatArray,
    slots: int,
    step_m: float,
    box: FloatArray,
) -> FloatArray | None:
    """Dynamic programme over the session lattice's allowed moves, from ``ends_m[0]`` to
    ``ends_m[1]`` in ``slots`` slots, within ``box``; None when the lattice holds no path."""
    start_m, end_m = ends_m
    m, move = slots, step_m * MOVE_SHRINK
    reach = (m - 1) * step_m
    corner = np.array([lat.xs[0], lat.ys[0]]), np.array([lat.xs[-1], lat.ys[-1]])
    lo = np.maximum(np.maximum(np.maximum(start_m, end_m) - reach, box[:2]), corner[0])
    hi = np.minimum(np.minimum(np.minimum(start_m, end_m) + reach, box[2:]), corner[1])
    i0, i1 = (int(v) for v in np.searchsorted(lat.xs, [lo[0], hi[0]], side="left"))
    j0, j1 = (int(v) for v in np.searchsorted(lat.ys, [lo[1], hi[1]], side="left"))
    i1 += int(i1 < len(lat.xs) and lat.xs[i1] <= hi[0])
    j1 += int(j1 < len(lat.ys) and lat.ys[j1] <= hi[1])
    if i1 - i0 < 1 or j1 - j0 < 1:
        return None
    gx, gy = np.meshgrid(lat.xs[i0:i1], lat.ys[j0:j1], indexing="ij")
    usable = lat.usable[i0:i1, j0:j1]
    ok = lat.ok[:, i0:i1, j0:j1]
    partial = usable & ~lat.all_ok[i0:i1, j0:j1]
    value = values(gx.ravel(), gy.ravel()).reshape(gx.shape)
    d_start = np.hypot(gx - start_m[0], gy - start_m[1])
    d_end = np.hypot(gx - end_m[0], gy - end_m[1])
    first = usable & (d_start <= move) & (d_end <= (m - 1) * move)
    ci, cj = np.nonzero(first)
    first[ci, cj] = geom.segments_allowed(
        np.broadcast_to(start_m, (len(ci), 2)), np.stack([gx[ci, cj], gy[ci, cj]], axis=1)
    )
    best = [np.where(first, value, -np.inf)]
    reach_cells = move / lat.spacing_m
    for k in range(2, m):
        lens = usable & (d_start <= k * move) & (d_end <= (m - k) * move)
        dilated = disk_dilation(best[-1], reach_cells)
        pi, pj = np.nonzero(partial & lens)
        if len(pi):
            dilated[pi, pj] = _partial_moves_max(lat, best[-1], i0, j0, pi, pj)
        best.append(np.where(lens, dilated + value, -np.inf))
    final = np.isfinite(best[-1]) & (d_end <= move)
    ci, cj = np.nonzero(final)
    final[ci, cj] = geom.segments_allowed(
        np.stack([gx[ci, cj], gy[ci, cj]], axis=1), np.broadcast_to(end_m, (len(ci), 2))
    )
    last = np.where(final, best[-1], -np.inf)
    if not np.isfinite(last.max()):
        return None
    top = np.unravel_index(int(np.argmax(last)), last.shape)
    picks: list[tuple[int, int]] = [(int(top[0]), int(top[1]))]
    for k in range(m - 3, -1, -1):
        i, j = picks[-1]
        moves = _gather(best[k], lat.offsets, ok, np.array([i]), np.array([j]))[:, 0]
        o = int(np.argmax(moves))
        picks.append((i - int(lat.offsets[o, 0]), j - int(lat.offsets[o, 1])))
    inner = np.array([[gx[p], gy[p]] for p in reversed(picks)])
    return np.vstack([start_m, inner, end_m])


def _gather(
    carried: FloatArray, offsets: IntArray, ok: BoolArray, ci: IntArray, cj: IntArray
) -> FloatArray:
    """``(O, C)``: ``carried`` at the source of each move into cells ``(ci, cj)``, ``-inf``
    where the move is not allowed or its source is off the grid."""
    r = int(np.abs(offsets).max()) if len(offsets) else 0
    pad = np.full((carried.shape[0] + 2 * r, carried.shape[1] + 2 * r), -np.inf)
    pad[r : r + carried.shape[0], r : r + carried.shape[1]] = carried
    vals = pad[r - offsets[:, 0, None] + ci[None], r - offsets[:, 1, None] + cj[None]]
    return np.where(ok[:, ci, cj], vals, -np.inf)
