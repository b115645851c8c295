r"""The lattice itself: its box, its spacing and stages, its slot values, the disk dilation.

The pieces that the free-space search (:mod:`planner.lattice.search`) and the
search under an airspace (:mod:`planner.lattice.airspace`) share, at the
bottom of the lattice family so that both import them and neither imports the
other's caller: the search dispatches to the airspace variant, which builds on
this module.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from planner import _jit
from planner.evaluation import lattice_values
from planner.lattice._kernels import row_dilation
from planner.model import FloatArray, IntArray
from planner.problem import Problem

#: Lattice points over the search box (about).
TARGET_POINTS = 2000

#: Most lattice cells one stage may move (footprint radius).
MAX_CELLS_PER_STAGE = 8

#: Fewest lattice cells one stage must be able to move.
MIN_CELLS_PER_STAGE = 3

#: Most DP stages on the lattice.
MAX_STAGES = 150

#: Moves are kept this much inside the speed limit so rounding never breaks it.
MOVE_SHRINK = 1.0 - 1e-9


@dataclass(frozen=True)
class LatticePlan:
    spacing_m: float
    stage_ends: np.ndarray  # (K+1,) slot index of each stage's end, 0 .. N


def search_box(problem: Problem) -> FloatArray:
    """``[xmin, ymin, xmax, ymax]`` of users (all slots), start and end."""
    if problem.present.all():  # the mask would take every user, in this order
        users = problem.users_m.reshape(-1, 2)
    else:
        present = np.broadcast_to(problem.present[..., None], problem.users_m.shape[:-1])
        users = problem.users_m[present]
    pts = np.vstack([users.reshape(-1, 2), problem.start_m[None], problem.end_m[None]])
    return np.concatenate([pts.min(axis=0), pts.max(axis=0)])


def plan_lattice(problem: Problem, box: FloatArray) -> LatticePlan:
    """Choose the lattice spacing and the stages (see module docstring)."""
    n, step = problem.slots, problem.max_step_m
    width, height = box[2] - box[0], box[3] - box[1]
    area = max(width * height, (max(width, height, step) ** 2) / TARGET_POINTS * 4)
    spacing = math.sqrt(area / TARGET_POINTS)
    ratio = step / spacing
    if ratio >= MAX_CELLS_PER_STAGE:
        spacing, per_stage = step / MAX_CELLS_PER_STAGE, 1
    elif ratio >= MIN_CELLS_PER_STAGE:
        per_stage = 1
    else:
        per_stage = math.ceil(MIN_CELLS_PER_STAGE * spacing / step)
    stages = math.ceil(n / per_stage)
    if stages > MAX_STAGES:
        stages = MAX_STAGES
        per_stage = math.ceil(n / stages)
        spacing = max(spacing, per_stage * step / MAX_CELLS_PER_STAGE)
    stages = min(n, math.ceil(n / per_stage))
    ends = np.unique(np.round(np.linspace(0, n, stages + 1)).astype(int))
    return LatticePlan(spacing_m=spacing, stage_ends=ends)


def _footprint(reach_cells: float) -> np.ndarray:
    r = math.floor(reach_cells)
    ii, jj = np.mgrid[-r : r + 1, -r : r + 1]
    return np.asarray((ii**2 + jj**2) <= reach_cells**2)


@functools.lru_cache(maxsize=64)
def _row_widths(reach_cells: float) -> tuple[int, ...]:
    """Half-width of every row of :func:`_footprint` (row ``di + r``: ``|jj| <= width``)."""
    foot = _footprint(reach_cells)
    r = foot.shape[0] // 2
    return tuple(int(np.flatnonzero(row).max()) - r for row in foot)


@functools.lru_cache(maxsize=64)
def _widths(reach_cells: float) -> IntArray:
    """:func:`_row_widths` as a read-only array (the kernel's argument)."""
    widths = np.array(_row_widths(reach_cells), dtype=np.intp)
    widths.flags.writeable = False
    return widths


def disk_max(values: FloatArray, reach_cells: float) -> FloatArray:
    """Max of ``values`` over the disk :func:`_footprint` around every cell (``-inf`` outside).

    Equal to ``ndimage.maximum_filter(values, footprint=_footprint(reach_cells),
    mode="constant", cval=-inf)``, computed row by row of the disk: each row
    of the footprint is an interval, a one-dimensional running maximum
    (linear time in the grid whatever its width), shifted into place.  A max
    is exact, so the result is the same to the last bit.
    """
    if _jit.enabled():
        out = np.empty(values.shape)
        row_dilation(np.ascontiguousarray(values, dtype=np.float64), _widths(reach_cells), out)
        return out
    from scipy import ndimage  # the numpy twin only: scipy loads lazily (issue 22)

    widths = _row_widths(reach_cells)
    r = len(widths) // 2
    out = np.full(values.shape, -np.inf)
    rows: dict[int, FloatArray] = {}
    for di in range(-min(r, len(out) - 1), min(r, len(out) - 1) + 1):
        width = widths[di + r]
        if width not in rows:
            rows[width] = np.asarray(
                ndimage.maximum_filter1d(
                    values, 2 * width + 1, axis=1, mode="constant", cval=-np.inf
                )
            )
        row = rows[width]
        if di >= 0:  # out[i] sees values[i + di]
            np.maximum(out[: len(out) - di], row[di:], out=out[: len(out) - di])
        else:
            np.maximum(out[-di:], row[: len(row) + di], out=out[-di:])
    return out


def _stage_values(
    problem: Problem,
    inner: np.ndarray,
    grid: FloatArray,
    box: FloatArray,
    memo: dict[bytes, FloatArray] | None,
) -> FloatArray:
    """Slot values ``(stages, nx, ny)`` of the lattice ``grid`` at the interior stage ends."""
    key = np.concatenate([box, grid.shape, grid[:2, :2].ravel(), inner]).tobytes()
    values = None if memo is None else memo.get(key)
    if values is None:
        flat = grid.reshape(-1, 2)
        values = lattice_values(problem, inner - 1, flat).reshape(len(inner), *grid.shape[:2])
        if memo is not None:
            memo[key] = values
    return values


def _interpolate(stage_points: FloatArray, ends: np.ndarray) -> FloatArray:
    """Breaking points ``q[0..N]`` flying straight between consecutive stage points."""
    q = np.empty((ends[-1] + 1, 2))
    for s in range(len(ends) - 1):
        t = (np.arange(ends[s], ends[s + 1] + 1) - ends[s]) / (ends[s + 1] - ends[s])
        q[ends[s] : ends[s + 1] + 1] = stage_points[s] + t[:, None] * (
            stage_points[s + 1] - stage_points[s]
        )
    q[0], q[-1] = stage_points[0], stage_points[-1]
    return q
