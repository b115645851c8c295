r"""Global trajectory search: a dynamic programme over a lattice, then tube refinement.

With the exact per-slot power (:mod:`planner.power`) the objective of eq.
``optimizationproblemmain`` is a sum of slot values :math:`R_n(q[n])` linked
only by the speed limit :math:`\lVert q[n] - q[n-1] \rVert \le S_{\max}`, so

.. math:: V_n(q) = R_n(q) + \max_{\lVert q' - q \rVert \le S_{\max}} V_{n-1}(q')

solved over a lattice of candidate positions finds a near-global trajectory.

* The lattice covers the bounding box of the users, the start and the end
  (a path outside it is never better, see :mod:`planner.bnb`), with a spacing
  chosen from ``S_max`` so that one move spans a few cells.  When ``S_max`` is
  small against the area (many short slots), consecutive slots are grouped
  into *stages* flown in a straight line, and the stage reward is estimated
  from its end points; the tube refinement then works slot by slot.
* The max over the disk of reachable predecessors is a grey-scale dilation
  (``scipy.ndimage.maximum_filter`` with a disk footprint).
* Tube refinement: around the current path, each slot gets a 9 x 9 patch of
  candidates, the exact values are computed and the DP is solved again on
  the patches (the current path is a candidate, so it never gets worse);
  the patch starts at four lattice cells and shrinks 2.5-fold per round.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from planner import _jit
from planner._lattice_kernels import (
    best_move,
    fill_move_mask,
    halfplane_sides,
    masked_stage,
    move_pairs,
    pairs_to_test,
    row_dilation,
    tube_round_many,
    tube_round_masked,
    worst_sq_distance,
)
from planner.airspace import AirspaceGeometry, geometry
from planner.evaluation import lattice_values, straight_line, values_at
from planner.model import BoolArray, FloatArray, IntArray
from planner.power import slot_scorer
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
    users = problem.users_m[np.broadcast_to(problem.present[..., None], problem.users_m.shape[:-1])]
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


def lattice_search(
    problem: Problem,
    relax_cells: float = 0.0,
    energy_weight: float = 0.0,
    *,
    memo: dict[bytes, FloatArray] | None = None,
) -> FloatArray | None:
    r"""Near-global trajectory ``(N+1, 2)`` from the lattice DP; None if no lattice path is found.

    With ``energy_weight`` :math:`\lambda > 0` (issue 12) every stage also pays
    :math:`\lambda` times its propulsion energy (a Lagrangian relaxation of the
    energy budget, :mod:`planner.budget`): the flat dilation becomes a non-flat
    one whose structuring element is minus the energy of each move.

    With ``relax_cells > 0`` every move may exceed its limit by that many
    lattice cells: a lattice path then keeps up with a UAV flying at full
    speed (which a strict lattice cannot: its moves fall short of ``S_max`` by
    up to a cell), at the price of a path that must be projected back onto
    the speed limit (:func:`planner._socp.project_to_speed_limit`).

    ``memo`` (a dict the caller keeps for one problem) holds the lattice's slot
    values, so that searches of the same problem with other ``relax_cells``
    value the grid once (the grid depends on the problem only).
    """
    if problem.airspace is not None:
        return _lattice_search_airspace(problem, relax_cells, memo)
    n = problem.slots
    if n == 1:
        return straight_line(problem)
    box = search_box(problem)
    plan = plan_lattice(problem, box)
    h = plan.spacing_m
    xs = np.arange(box[0], box[2] + 0.5 * h, h)
    ys = np.arange(box[1], box[3] + 0.5 * h, h)
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)  # (nx, ny, 2)
    ends = plan.stage_ends
    lengths = np.diff(ends)  # slots per stage
    if len(ends) == 2:
        return straight_line(problem)
    inner = ends[1:-1]  # slots at interior stage ends
    values = _stage_values(problem, inner, grid, box, memo)
    step = problem.max_step_m
    d_start = np.linalg.norm(grid - problem.start_m, axis=-1)
    d_end = np.linalg.norm(grid - problem.end_m, axis=-1)
    # Stage s (1-based) goes from ends[s-1] to ends[s]; interior point value
    # weights: the slots of stage s are shared between its two end points.
    head = (lengths + 1) / 2.0  # weight of the stage's end point
    tail = (lengths - 1) / 2.0  # weight of its start point
    extra = relax_cells * h
    reach = lengths * step * MOVE_SHRINK + extra  # longest move of each stage
    stages = len(lengths)
    lens = [
        (d_start <= ends[s] * step * MOVE_SHRINK + s * extra)
        & (d_end <= (n - ends[s]) * step * MOVE_SHRINK + (stages - s) * extra)
        for s in range(1, len(ends) - 1)
    ]
    best: list[np.ndarray] = []
    first = d_start <= reach[0]
    # --- issue 12: energy penalty of each stage's move (0 without a budget: unchanged DP)
    cost = _StageCost(problem, lengths, h, energy_weight)
    best.append(np.where(first & lens[0], head[0] * values[0] - cost.of(0, d_start), -np.inf))

    def carry(s: int) -> np.ndarray:
        # Value at stage s-1 plus its share of stage s (no share when a stage is one slot).
        return best[s - 1] + tail[s] * values[s - 1] if tail[s] > 0 else best[s - 1]

    for s in range(1, len(inner)):
        carried = carry(s)
        if cost.active:
            dilated = ndimage.grey_dilation(
                carried,
                footprint=_footprint(reach[s] / h),
                structure=cost.structure(s, reach[s] / h),
                mode="constant",
                cval=-np.inf,
            )
        else:
            dilated = disk_max(carried, reach[s] / h)
        best.append(np.where(lens[s], dilated + head[s] * values[s], -np.inf))
    last = carry(len(inner))
    last = np.where(d_end <= reach[-1], last - cost.of(stages - 1, d_end), -np.inf)
    if not np.isfinite(last.max()):
        return None
    # Backtrack through the stages.
    picks = [np.unravel_index(int(np.argmax(last)), last.shape)]
    for s in range(len(inner) - 1, 0, -1):
        i, j = picks[-1]
        carried = carry(s)
        r = math.floor(reach[s] / h)
        lo_i, lo_j = max(0, i - r), max(0, j - r)
        window = carried[lo_i : i + r + 1, lo_j : j + r + 1]
        near = np.linalg.norm(grid[lo_i : i + r + 1, lo_j : j + r + 1] - grid[i, j], axis=-1)
        window = np.where(near <= reach[s], window - cost.of(s, near), -np.inf)
        k = np.unravel_index(int(np.argmax(window)), window.shape)
        picks.append((lo_i + int(k[0]), lo_j + int(k[1])))
    stage_points = np.vstack([problem.start_m, *[grid[p] for p in reversed(picks)], problem.end_m])
    return _interpolate(stage_points, ends)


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


class _StageCost:
    r"""Issue 12: :math:`\lambda` times the propulsion energy of a stage's straight move."""

    def __init__(
        self, problem: Problem, lengths: np.ndarray, spacing_m: float, weight: float
    ) -> None:
        self.active = weight > 0.0
        self.problem, self.lengths, self.spacing_m, self.weight = (
            problem,
            lengths,
            spacing_m,
            weight,
        )

    def of(self, stage: int, distance_m: FloatArray | float) -> FloatArray | float:
        if not self.active:
            return 0.0
        slots = int(self.lengths[stage])
        tau = self.problem.slot_duration_s
        speed = np.asarray(distance_m) / (slots * tau)
        return np.asarray(self.weight * slots * tau * self.problem.propulsion.power_w(speed))

    def structure(self, stage: int, reach_cells: float) -> np.ndarray:
        r = math.floor(reach_cells)
        ii, jj = np.mgrid[-r : r + 1, -r : r + 1]
        return -np.asarray(self.of(stage, np.hypot(ii, jj) * self.spacing_m))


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


def tube_refine(
    problem: Problem,
    q: FloatArray,
    patch_m: float,
    rounds: int = 10,
    shrink: float = 2.5,
    energy_weight: float = 0.0,
) -> FloatArray:
    """Refine a feasible path by DP over 9 x 9 patches around it (never worse, stays feasible).

    ``energy_weight`` (issue 12): every move also pays that multiple of its energy.
    """
    if problem.airspace is None and energy_weight == 0.0:
        return np.asarray(tube_refine_many(problem, q[None], patch_m, rounds, shrink)[0])
    return _tube_refine_sequential(problem, q, patch_m, rounds, shrink, energy_weight)


def _tube_refine_sequential(
    problem: Problem,
    q: FloatArray,
    patch_m: float,
    rounds: int,
    shrink: float,
    energy_weight: float,
) -> FloatArray:
    """:func:`tube_refine` one path at a time, with an airspace and energy penalties too."""
    tau = problem.slot_duration_s

    def penalty(distance_m: FloatArray) -> FloatArray:
        return np.asarray(energy_weight * tau * problem.propulsion.power_w(distance_m / tau))

    n, step = problem.slots, problem.max_step_m
    offsets, centre = _patch_offsets()  # centre: offset (0, 0), the current path
    inner = np.arange(1, n)
    geom = None if problem.airspace is None else geometry(problem.airspace, step)
    for _ in range(rounds):
        if n < 2:
            break
        cand = q[inner][:, None, :] + patch_m * offsets[None]  # (N-1, 81, 2)
        cand[:, centre] = q[inner]
        vals = _tube_values(problem, inner, cand)
        first_move = np.linalg.norm(cand[0] - problem.start_m, axis=-1)
        score = np.where(first_move <= step, vals[0], -np.inf)
        if energy_weight > 0.0:
            score = score - penalty(first_move)
        if geom is not None and energy_weight == 0.0 and _jit.enabled():
            ends = (problem.end_m, float(step))
            moved = _tube_round_compiled(geom, q, cand, vals, score, patch_m, centre, ends)
            if moved is None:
                break  # cannot happen from a feasible path; keep it unchanged
            q = moved
            patch_m /= shrink
            continue
        linked = _links(cand, step)  # linked[k-1, i, j]: cand[k, i] within reach of cand[k-1, j]
        if geom is not None:  # airspace: only allowed points and segments (the path is one)
            vals, score, first_last = _tube_airspace(
                geom, q, cand, vals, score, linked, patch_m * math.sqrt(2.0), centre
            )
        back = np.zeros((n - 1, len(offsets)), dtype=np.intp)
        rows = np.arange(len(offsets))
        for k in range(1, n - 1):
            total = np.where(linked[k - 1], score[None, :], -np.inf)
            if energy_weight > 0.0:
                total = total - penalty(
                    np.linalg.norm(cand[k][:, None] - cand[k - 1][None], axis=-1)
                )
            back[k] = total.argmax(axis=1)
            score = total[rows, back[k]] + vals[k]
        last_move = np.linalg.norm(cand[-1] - problem.end_m, axis=-1)
        score = np.where(last_move <= step, score, -np.inf)
        if energy_weight > 0.0:
            score = score - penalty(last_move)
        if geom is not None:
            score = np.where(first_last, score, -np.inf)
        pick = int(score.argmax())
        if not np.isfinite(score[pick]):
            break  # cannot happen from a feasible path; keep it unchanged
        path = np.empty((n - 1, 2))
        for k in range(n - 2, -1, -1):
            path[k] = cand[k, pick]
            pick = int(back[k, pick])
        q = q.copy()
        q[inner] = path
        patch_m /= shrink
    return q


#: Elements of the distance arrays of one block of slots in the tube (cache-sized blocks:
#: long horizons were slowed down by arrays of tens of MB, for the same arithmetic).
TUBE_BLOCK_ELEMENTS = 1 << 17


def _tube_values(problem: Problem, inner: IntArray, cand: FloatArray) -> FloatArray:
    """``values_at(problem, inner - 1, cand)``, block by block of slots (the same values)."""
    per_slot = cand.shape[1] * problem.users_m[0].size
    block = max(1, TUBE_BLOCK_ELEMENTS // max(1, per_slot))
    values = _compiled_values if _jit.enabled() else values_at
    if block >= len(inner):
        return values(problem, inner - 1, cand)
    out = np.empty(cand.shape[:2])
    for lo in range(0, len(inner), block):
        out[lo : lo + block] = values(problem, inner[lo : lo + block] - 1, cand[lo : lo + block])
    return out


def _compiled_values(problem: Problem, rows: IntArray, points_m: FloatArray) -> FloatArray:
    """:func:`planner.evaluation.values_at` with the worst users' squared distances from
    :func:`planner._lattice_kernels.worst_sq_distance`: the same operands, the same floats
    (the altitude, the gains and the scorer as :func:`planner.model.normalised_gains` and
    ``values_at`` apply them)."""
    altitude = (
        problem.altitude_m
        if problem.slot_altitudes_m is None
        else problem.slot_altitudes_m[rows][:, None, None]
    )
    far = worst_sq_distance(
        np.ascontiguousarray(points_m, dtype=np.float64),
        np.ascontiguousarray(problem.users_m[rows], dtype=np.float64),
    )
    sq = altitude**2 + far
    channel = problem.channel_model
    if channel is not None and not channel.free_space:
        gains = channel.gains(problem.gamma0, altitude, sq)
    else:
        gains = problem.gamma0 / sq
    present = problem.present[rows][:, None]
    if not present.all():
        gains = np.where(present, gains, 0.0)
    return slot_scorer(problem.min_rate_bps_hz, problem.max_power_w)(gains)


def _patch_offsets() -> tuple[FloatArray, int]:
    """The 81 offsets of a 9 x 9 patch (in patch units) and the index of ``(0, 0)``."""
    ticks = np.arange(-4, 5) / 4.0
    offsets = np.stack(np.meshgrid(ticks, ticks, indexing="ij"), axis=-1).reshape(-1, 2)
    return offsets, len(offsets) // 2


def tube_refine_many(
    problem: Problem, paths: FloatArray, patch_m: float, rounds: int = 10, shrink: float = 2.5
) -> FloatArray:
    """:func:`tube_refine` of several paths ``(B, N+1, 2)`` at once (no airspace, no energy).

    Each path gets exactly the rounds :func:`tube_refine` would give it alone
    (the same arithmetic, element by element), the numpy calls being shared
    by the batch: on short horizons they, not the arithmetic, take the time.
    """
    n, step = problem.slots, problem.max_step_m
    offsets, centre = _patch_offsets()
    inner = np.arange(1, n)
    q = np.array(paths, dtype=np.float64)
    batch, m = len(q), len(offsets)
    active = np.ones(batch, dtype=bool)  # a path whose round finds nothing stops (as alone)
    for _ in range(rounds):
        if n < 2 or not active.any():
            break
        cand = q[:, inner][:, :, None, :] + patch_m * offsets[None, None]  # (B, N-1, 81, 2)
        cand[:, :, centre] = q[:, inner]
        vals = _tube_values(problem, inner, cand.transpose(1, 0, 2, 3).reshape(n - 1, -1, 2))
        vals = vals.reshape(n - 1, batch, m).transpose(1, 0, 2)
        args = (
            np.ascontiguousarray(cand),
            np.ascontiguousarray(vals),
            np.ascontiguousarray(problem.start_m, dtype=np.float64),
            np.ascontiguousarray(problem.end_m, dtype=np.float64),
            float(step),
        )
        path, found = tube_round_many(*args) if _jit.enabled() else _tube_round_many(*args)
        # Cannot happen from a feasible path; such a path is kept unchanged, as alone.
        active &= found
        q[:, inner] = np.where(active[:, None, None], path, q[:, inner])
        patch_m /= shrink
    return q


def _tube_round_many(
    cand: FloatArray, vals: FloatArray, start_m: FloatArray, end_m: FloatArray, step: float
) -> tuple[FloatArray, BoolArray]:
    """The DP of one round of :func:`tube_refine_many` over candidates ``(B, K, M, 2)`` of
    values ``(B, K, M)``: the best path ``(B, K, 2)`` of each batch entry, and whether it
    is finite (the numpy twin of :func:`planner._lattice_kernels.tube_round_many`)."""
    batch, k_slots, m = vals.shape
    seeds = np.arange(batch)
    first_move = np.linalg.norm(cand[:, 0] - start_m, axis=-1)
    score = np.where(first_move <= step, vals[:, 0], -np.inf)  # (B, M)
    linked = _links_many(cand, step)
    back = np.zeros((batch, k_slots, m), dtype=np.intp)
    for k in range(1, k_slots):
        total = np.where(linked[:, k - 1], score[:, None, :], -np.inf)
        back[:, k] = total.argmax(axis=2)
        score = total.max(axis=2) + vals[:, k]  # the value at the argmax
    last_move = np.linalg.norm(cand[:, -1] - end_m, axis=-1)
    score = np.where(last_move <= step, score, -np.inf)
    pick = score.argmax(axis=1)
    found = np.isfinite(score[seeds, pick])
    path = np.empty((batch, k_slots, 2))
    for k in range(k_slots - 1, -1, -1):
        path[:, k] = cand[seeds, k, pick]
        pick = back[seeds, k, pick]
    return path, found


def _links_many(cand: FloatArray, step: float) -> np.ndarray:
    """:func:`_links` of every path of a batch ``(B, K, M, 2)``: ``(B, K-1, M, M)``.

    The paths are laid end to end and linked in one pass; the links between one
    path's last slot and the next path's first are dropped.
    """
    b, k_slots, m, _ = cand.shape
    flat = cand.reshape(b * k_slots, m, 2)
    if math.isqrt(m) ** 2 != m or b * k_slots < 2:
        every = np.concatenate([_links(flat, step), np.empty((1, m, m), dtype=bool)])
    else:
        every = _links_patches(flat, step)  # (B K, M, M), the last row unset
    return every.reshape(b, k_slots, m, m)[:, :-1]


def _links(cand: FloatArray, step: float) -> np.ndarray:
    """``(K-1, M, M)`` booleans: ``||cand[k, i] - cand[k-1, j]|| <= step``, memory-bounded.

    Computed in place in cache-sized blocks of slots (the same arithmetic as
    ``dx * dx + dy * dy <= step * step``, so the same booleans).
    """
    k_slots, m, _ = cand.shape
    out = np.empty((k_slots - 1, m, m), dtype=bool)
    chunk = max(1, min(k_slots - 1, TUBE_BLOCK_ELEMENTS // max(1, m * m)))
    bx, by = np.empty((chunk, m, m)), np.empty((chunk, m, m))
    limit = step * step
    for lo in range(1, k_slots, chunk):
        hi = min(lo + chunk, k_slots)
        x, y = bx[: hi - lo], by[: hi - lo]
        np.subtract(cand[lo:hi, :, None, 0], cand[lo - 1 : hi - 1, None, :, 0], out=x)
        np.subtract(cand[lo:hi, :, None, 1], cand[lo - 1 : hi - 1, None, :, 1], out=y)
        np.multiply(x, x, out=x)
        np.multiply(y, y, out=y)
        np.add(x, y, out=x)
        np.less_equal(x, limit, out=out[lo - 1 : hi - 1])
    return out


def _links_patches(cand: FloatArray, step: float) -> np.ndarray:
    """:func:`_links` of candidates on the 9 x 9 patches of :func:`_patch_offsets`.

    A candidate's x depends only on its patch row and its y only on its column
    (``cand[k, 9 a + b] = q[k] + patch (t_a, t_b)``, the centre being ``q[k]``
    itself), so the squared differences are taken per (row, row) and
    (column, column) pair, 9 x 9 each, and only their sum and the comparison
    per candidate pair: the same operands and operations as :func:`_links`,
    hence the same booleans (tested).  Returns ``(K, M, M)``, ``_links``'s rows
    and one more, not set: the room that lets :func:`_links_many` reshape the
    batch without a copy.  ``M`` must be a square and ``K >= 2``.
    """
    k_slots, m, _ = cand.shape
    side = math.isqrt(m)
    x, y = cand[:, ::side, 0], cand[:, :side, 1]  # (K, 9): patch rows' x, columns' y
    dx = x[1:, :, None] - x[:-1, None, :]  # (K-1, a, c): cand[k] row a, cand[k-1] row c
    dx *= dx
    dy = y[1:, :, None] - y[:-1, None, :]  # (K-1, b, d)
    dy *= dy
    out = np.empty((k_slots, side, side, side, side), dtype=bool)  # (k, a, b, c, d)
    chunk = max(1, min(k_slots - 1, TUBE_BLOCK_ELEMENTS // max(1, m * m)))
    buf = np.empty((chunk, side, side, side, side))
    limit = step * step
    for lo in range(0, k_slots - 1, chunk):
        hi = min(lo + chunk, k_slots - 1)
        total = buf[: hi - lo]
        np.add(dx[lo:hi, :, None, :, None], dy[lo:hi, None, :, None, :], out=total)
        np.less_equal(total, limit, out=out[lo:hi])
    return out.reshape(k_slots, m, m)


# --------------------------------------------------------------------------- airspace


def _airspace_box(problem: Problem, geom: AirspaceGeometry) -> FloatArray:
    r"""The search box, grown to hold every visibility-graph vertex a path could use.

    A path in the horizon stays in the ellipse :math:`|q - q_0| + |q - q_N| \le N
    S_{\max}`; the allowed paths around the zones bend only at graph vertices,
    so the box of the users, the ends and those vertices in the ellipse holds one.
    """
    box = search_box(problem)
    nodes = geom.graph_vertices_m
    if not len(nodes):
        return box
    span = problem.slots * problem.max_step_m * (1 + 1e-9)
    near = nodes[
        np.linalg.norm(nodes - problem.start_m, axis=1)
        + np.linalg.norm(nodes - problem.end_m, axis=1)
        <= span
    ]
    if not len(near):
        return box
    return np.concatenate([np.minimum(box[:2], near.min(0)), np.maximum(box[2:], near.max(0))])


def _move_mask(
    geom: AirspaceGeometry, grid: FloatArray, offsets: IntArray, h: float, usable: BoolArray
) -> BoolArray:
    """``(O, nx, ny)``: the move by ``offsets[o]`` cells *into* cell ``(i, j)`` is allowed.

    Both cells must be usable (allowed points in the lens, hence in the hull of
    the boundary, which is convex).  Disks and polygon blockers are then tested
    apart: a move whose two ends' clearances to them cover its length is clear
    of them, the others are tested exactly (disks with numpy, polygons with
    shapely), each segment once (a move and its reverse are the same segment).
    """
    nx, ny = usable.shape
    o_count = len(offsets)
    r = int(np.abs(offsets).max()) if o_count else 0
    flat = grid.reshape(-1, 2)
    sel = usable.ravel()
    c_disk = np.zeros(nx * ny)
    c_poly = np.zeros(nx * ny)
    c_disk[sel] = geom.disk_clearance_m(flat[sel])
    c_poly[sel] = geom.blocker_clearance_m(flat[sel])
    if _jit.enabled():
        return _move_mask_compiled(geom, flat, offsets, h, usable, c_disk, c_poly)
    pad_usable = np.pad(usable, r, constant_values=False)
    ii, jj = np.nonzero(usable)  # destinations
    si = ii[None, :] - offsets[:, 0, None]  # (O, C) sources
    sj = jj[None, :] - offsets[:, 1, None]
    both = pad_usable[si + r, sj + r]
    # Each segment once: keep offsets pointing into the upper half plane (and +x on the axis).
    upper = (offsets[:, 1] > 0) | ((offsets[:, 1] == 0) & (offsets[:, 0] > 0))
    both &= upper[:, None]
    oo, cc = np.nonzero(both)
    dst = ii[cc] * ny + jj[cc]
    src = si[oo, cc] * ny + sj[oo, cc]
    length = np.hypot(offsets[oo, 0], offsets[oo, 1]) * h
    good = np.ones(len(oo), dtype=bool)
    need = c_disk[dst] + c_disk[src] < length
    good[need] = geom.segments_clear_of_disks(flat[src[need]], flat[dst[need]])
    need = good & (c_poly[dst] + c_poly[src] < length)
    good[need] = geom.segments_clear_of_blockers(flat[src[need]], flat[dst[need]])
    ok = np.zeros((o_count, nx, ny), dtype=bool)
    ok[oo, ii[cc], jj[cc]] = good
    # The reverse move (offset -o, into the source cell) is the same segment.
    reverse = {tuple(o): k for k, o in enumerate(offsets.tolist())}
    back = np.array([reverse[(-int(a), -int(b))] for a, b in offsets], dtype=np.intp)
    ok[back[oo], si[oo, cc], sj[oo, cc]] = good
    if o_count and (zero := np.flatnonzero((offsets[:, 0] == 0) & (offsets[:, 1] == 0))).size:
        ok[zero[0]] = usable  # staying put
    return ok


def _move_mask_compiled(
    geom: AirspaceGeometry,
    flat: FloatArray,
    offsets: IntArray,
    h: float,
    usable: BoolArray,
    c_disk: FloatArray,
    c_poly: FloatArray,
) -> BoolArray:
    """:func:`_move_mask` with its bookkeeping in kernels: the same pairs tested against
    the same geometry, so the same mask."""
    offsets = np.ascontiguousarray(offsets, dtype=np.intp)
    usable = np.ascontiguousarray(usable, dtype=np.bool_)
    upper = (offsets[:, 1] > 0) | ((offsets[:, 1] == 0) & (offsets[:, 0] > 0))
    pair, dst, src = move_pairs(usable, offsets, upper)
    length = np.hypot(offsets[:, 0], offsets[:, 1]) * h
    good = np.ones(len(pair), dtype=bool)
    points = np.ascontiguousarray(flat, dtype=np.float64)
    need = pairs_to_test(pair, dst, src, length, c_disk, good)
    if len(need):
        good[need] = geom.segments_clear_of_disks(points[src[need]], points[dst[need]])
    need = pairs_to_test(pair, dst, src, length, c_poly, good)
    if len(need):
        good[need] = geom.segments_clear_of_blockers(points[src[need]], points[dst[need]])
    back = _reverse_offsets(offsets)
    zero = np.flatnonzero((offsets[:, 0] == 0) & (offsets[:, 1] == 0))
    return fill_move_mask(
        usable, offsets, back, int(zero[0]) if zero.size else -1, pair, dst, src, good
    )


def _reverse_offsets(offsets: IntArray) -> IntArray:
    """``back[k]``: the index of ``-offsets[k]`` in ``offsets`` (a symmetric set)."""
    r = int(np.abs(offsets).max()) if len(offsets) else 0
    side = 2 * r + 1
    index = np.full(side * side, -1, dtype=np.intp)
    index[(offsets[:, 0] + r) * side + offsets[:, 1] + r] = np.arange(len(offsets))
    back: IntArray = np.asarray(index[(r - offsets[:, 0]) * side + r - offsets[:, 1]])
    if np.any(back < 0):
        raise ValueError("the move offsets are not symmetric")
    return back


_MASKS: dict[tuple[object, ...], tuple[IntArray, BoolArray, BoolArray]] = {}


def _cached_move_mask(
    geom: AirspaceGeometry, grid: FloatArray, offsets: IntArray, h: float, usable: BoolArray
) -> BoolArray:
    """:func:`_move_mask`, reused across the relaxed and strict searches of one problem.

    A mask over more cells and a larger footprint on the same grid serves a
    smaller one (cells outside the smaller set are never reached: their values
    are ``-inf``).  One entry is kept (the last problem's).
    """
    key = (id(geom), grid.shape, float(grid[0, 0, 0]), float(grid[0, 0, 1]), h)
    found = _MASKS.get(key)
    if found is not None:
        have, cells, mask = found
        index = {tuple(o): k for k, o in enumerate(have.tolist())}
        if np.all(cells >= usable) and all(tuple(o) in index for o in offsets.tolist()):
            return mask[[index[tuple(o)] for o in offsets.tolist()]]
    mask = _move_mask(geom, grid, offsets, h, usable)
    _MASKS.clear()
    _MASKS[key] = (offsets, usable, mask)
    return mask


#: Per reach, the partial cells of :func:`_masked_dilate`, their moves' sources and the pad.
_DilationMemo = dict[float, tuple[IntArray, IntArray, IntArray, int]]


def _masked_dilate(
    carried: FloatArray,
    offsets: IntArray,
    ok: BoolArray,
    reach_cells: float,
    usable: BoolArray,
    memo: _DilationMemo | None = None,
) -> FloatArray:
    """Max of ``carried`` over the allowed moves of length <= ``reach_cells`` into each cell.

    Where every such move is allowed this is the plain dilation (a maximum filter);
    only the usable cells with a forbidden move are gathered move by move.  The
    cells and the sources of their moves depend on the reach only, so ``memo``
    keeps them for the next stage of the same search (the same values).
    """
    out = disk_max(carried, reach_cells)
    found = None if memo is None else memo.get(reach_cells)
    if found is None:
        sel = np.flatnonzero(np.hypot(offsets[:, 0], offsets[:, 1]) <= reach_cells)
        ci, cj = np.nonzero(usable & ~np.all(ok[sel], axis=0))
        r = int(np.abs(offsets[sel]).max()) if len(sel) else 0
        width = carried.shape[1] + 2 * r
        source = (r - offsets[sel, 0, None] + ci[None]) * width + (
            r - offsets[sel, 1, None] + cj[None]
        )
        # A forbidden move reads the sentinel past the padded grid: -inf.
        source = np.where(ok[sel][:, ci, cj], source, (carried.shape[0] + 2 * r) * width)
        found = (ci, cj, source, r)
        if memo is not None:
            memo[reach_cells] = found
    ci, cj, source, r = found
    if len(ci):
        pad = np.pad(carried, r, constant_values=-np.inf).ravel()
        out[ci, cj] = np.append(pad, -np.inf)[source].max(axis=0)
    return out


def _cell_major(
    offsets: IntArray,
    ok: BoolArray,
    reach_cells: float,
    memo: dict[float, tuple[IntArray, BoolArray]],
) -> tuple[IntArray, BoolArray]:
    """The moves of length <= ``reach_cells`` and their mask cell-major ``(nx, ny, O')``
    (the argument of :func:`planner._lattice_kernels.masked_stage`), made once per reach."""
    found = memo.get(reach_cells)
    if found is None:
        sel = np.flatnonzero(np.hypot(offsets[:, 0], offsets[:, 1]) <= reach_cells)
        found = (
            np.ascontiguousarray(offsets[sel], dtype=np.intp),
            np.ascontiguousarray(ok[sel].transpose(1, 2, 0), dtype=np.bool_),
        )
        memo[reach_cells] = found
    return found


def _gather(
    carried: FloatArray, offsets: IntArray, ok: BoolArray, ci: IntArray, cj: IntArray
) -> FloatArray:
    """``(O, C)``: ``carried`` at the source of each move into cells ``(ci, cj)``, ``-inf`` where
    the move is not allowed or leaves the grid."""
    r = int(np.abs(offsets).max()) if len(offsets) else 0
    pad = np.pad(carried, r, constant_values=-np.inf)
    vals = pad[r - offsets[:, 0, None] + ci[None], r - offsets[:, 1, None] + cj[None]]
    return np.where(ok[:, ci, cj], vals, -np.inf)


def _lattice_search_airspace(
    problem: Problem, relax_cells: float, values_memo: dict[bytes, FloatArray] | None = None
) -> FloatArray | None:
    """:func:`lattice_search` with an airspace: cells and moves outside it are excluded.

    The same stages and lenses as without zones; the dilation becomes a max over
    the allowed moves of each cell (a move of a stage flown in several slots is
    one straight line, tested whole).
    """
    assert problem.airspace is not None
    step = problem.max_step_m
    geom = geometry(problem.airspace, step)
    n = problem.slots
    if n == 1:
        line = straight_line(problem)
        return line if geom.path_allowed(line) else None
    box = _airspace_box(problem, geom)
    plan = plan_lattice(problem, box)
    h = plan.spacing_m
    xs = np.arange(box[0], box[2] + 0.5 * h, h)
    ys = np.arange(box[1], box[3] + 0.5 * h, h)
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)
    flat = grid.reshape(-1, 2)
    ends = plan.stage_ends
    lengths = np.diff(ends)
    if len(ends) == 2:
        line = straight_line(problem)
        return line if geom.path_allowed(line) else None
    inner = ends[1:-1]
    values = _stage_values(problem, inner, grid, box, values_memo)
    d_start = np.linalg.norm(grid - problem.start_m, axis=-1)
    d_end = np.linalg.norm(grid - problem.end_m, axis=-1)
    head = (lengths + 1) / 2.0
    tail = (lengths - 1) / 2.0
    extra = relax_cells * h
    reach = lengths * step * MOVE_SHRINK + extra
    stages = len(lengths)
    lens = [
        (d_start <= ends[s] * step * MOVE_SHRINK + s * extra)
        & (d_end <= (n - ends[s]) * step * MOVE_SHRINK + (stages - s) * extra)
        for s in range(1, len(ends) - 1)
    ]
    usable = np.logical_or.reduce(lens) & geom.points_allowed(flat).reshape(grid.shape[:2])
    lens = [m & usable for m in lens]
    top = float(reach[1:-1].max()) / h if len(reach) > 2 else 0.0
    r = math.floor(top)
    ii, jj = np.mgrid[-r : r + 1, -r : r + 1]
    keep = ii**2 + jj**2 <= top**2
    offsets = np.stack([ii[keep], jj[keep]], axis=1).astype(np.intp)
    ok = _cached_move_mask(geom, grid, offsets, h, usable)
    cells = np.flatnonzero(usable.ravel())
    first = np.zeros(flat.shape[0], dtype=bool)
    near = cells[d_start.ravel()[cells] <= reach[0]]
    from_start = np.broadcast_to(problem.start_m, (len(near), 2))
    first[near] = geom.segments_allowed(from_start, flat[near])
    final = np.zeros(flat.shape[0], dtype=bool)
    near = cells[d_end.ravel()[cells] <= reach[-1]]
    final[near] = geom.segments_allowed(flat[near], np.broadcast_to(problem.end_m, (len(near), 2)))
    best: list[np.ndarray] = [
        np.where(first.reshape(usable.shape) & lens[0], head[0] * values[0], -np.inf)
    ]

    def carry(s: int) -> np.ndarray:
        return best[s - 1] + tail[s] * values[s - 1] if tail[s] > 0 else best[s - 1]

    compiled = _jit.enabled()
    memo: _DilationMemo = {}
    cell_major: dict[float, tuple[IntArray, BoolArray]] = {}  # per reach, for the kernel
    for s in range(1, len(inner)):
        if compiled:
            stage_moves, ok_cells = _cell_major(offsets, ok, reach[s] / h, cell_major)
            best.append(
                masked_stage(
                    np.ascontiguousarray(carry(s), dtype=np.float64),
                    stage_moves,
                    ok_cells,
                    np.ascontiguousarray(lens[s], dtype=np.bool_),
                    np.ascontiguousarray(values[s], dtype=np.float64),
                    float(head[s]),
                )
            )
            continue
        dilated = _masked_dilate(carry(s), offsets, ok, reach[s] / h, usable, memo)
        best.append(np.where(lens[s], dilated + head[s] * values[s], -np.inf))
    last = np.where(final.reshape(usable.shape), carry(len(inner)), -np.inf)
    if not np.isfinite(last.max()):
        return None
    picks = [tuple(int(v) for v in np.unravel_index(int(np.argmax(last)), last.shape))]
    for s in range(len(inner) - 1, 0, -1):
        i, j = picks[-1]
        sel = np.flatnonzero(np.hypot(offsets[:, 0], offsets[:, 1]) <= reach[s] / h)
        if compiled:
            carried = np.ascontiguousarray(carry(s), dtype=np.float64)
            o = int(sel[best_move(carried, offsets, ok, sel, i, j)])
        else:
            moves = _gather(carry(s), offsets[sel], ok[sel], np.array([i]), np.array([j]))[:, 0]
            o = int(sel[int(np.argmax(moves))])
        picks.append((i - int(offsets[o, 0]), j - int(offsets[o, 1])))
    stage_points = np.vstack([problem.start_m, *[grid[p] for p in reversed(picks)], problem.end_m])
    return _interpolate(stage_points, ends)


def _tube_round_compiled(
    geom: AirspaceGeometry,
    q: FloatArray,
    cand: FloatArray,
    vals: FloatArray,
    score: FloatArray,
    patch_m: float,
    centre: int,
    end_step: tuple[FloatArray, float],
) -> FloatArray | None:
    """One airspace round of :func:`_tube_refine_sequential` (no energy) by
    :func:`planner._lattice_kernels.tube_round_masked`: the links formed and masked
    inside the kernel as :func:`_links` and :func:`_tube_airspace` form them, the same
    DP; ``end_step`` is the end point and ``S_max``.  Returns the new path, or None if the
    round found none."""
    masks = _tube_masks(geom, q, cand, patch_m * math.sqrt(2.0), centre)
    vals, score, last, head_ok, tail_ok = _masked_round(vals, score, masks, centre)
    path, found = tube_round_masked(
        np.ascontiguousarray(cand, dtype=np.float64),
        np.ascontiguousarray(vals, dtype=np.float64),
        np.ascontiguousarray(score, dtype=np.float64),
        head_ok,
        tail_ok,
        last,
        np.ascontiguousarray(end_step[0], dtype=np.float64),
        end_step[1],
        centre,
    )
    if not found:
        return None
    out = q.copy()
    out[1:-1] = path
    return out


def _tube_masks(
    geom: AirspaceGeometry, q: FloatArray, cand: FloatArray, moved_m: float, centre: int
) -> tuple[BoolArray, BoolArray, BoolArray]:
    """``(allowed, ok_head, ok_tail)`` of :func:`_tube_airspace`: ``allowed (K, M)`` the
    candidates that may move (the centre always), ``ok_tail[s, i]`` a candidate for ``q[s]``
    on the free side of segment ``s``'s lines, ``ok_head[s, i]`` one for ``q[s+1]``."""
    k_slots, m, _ = cand.shape
    segment, normal, offset, frozen = geom.separating_halfplanes(q, moved_m * (1 + 1e-9), 0.0)
    ok_tail = np.ones((k_slots + 1, m), dtype=bool)
    ok_head = np.ones((k_slots + 1, m), dtype=bool)
    if _jit.enabled():
        halfplane_sides(
            np.ascontiguousarray(cand, dtype=np.float64),
            np.ascontiguousarray(segment, dtype=np.intp),
            np.ascontiguousarray(normal, dtype=np.float64).reshape(-1, 2),
            np.ascontiguousarray(offset, dtype=np.float64),
            HALFPLANE_TOL,
            ok_tail,
            ok_head,
        )
    else:
        for s_id in np.unique(segment):
            rows = segment == s_id
            a, b = normal[rows], offset[rows]
            if s_id >= 1:
                ok_tail[s_id] = _free_side(cand[s_id - 1], a, b)
            if s_id <= k_slots - 1:
                ok_head[s_id] = _free_side(cand[s_id], a, b)
    allowed = np.ones((k_slots, m), dtype=bool)
    for f in frozen:
        if 1 <= f <= k_slots:
            allowed[f - 1] = False
    allowed[:, centre] = True
    return allowed, ok_head, ok_tail


#: Relative margin by which a tube candidate must clear a separating line (of the scale
#: ``1 + |x| + |b|``): far above the rounding of the dot product however it is formed, so a
#: candidate passed here passes the exact test too (fewer candidates, never more).
HALFPLANE_TOL = 1e-12


def _free_side(points: FloatArray, normal: FloatArray, offset: FloatArray) -> BoolArray:
    """``(M,)``: each point is on the free side of every line ``normal[r] . x >= offset[r]``
    by the margin of :data:`HALFPLANE_TOL` (the arithmetic of
    :func:`planner._lattice_kernels.halfplane_sides`)."""
    x0, x1 = points[:, 0, None], points[:, 1, None]
    margin = HALFPLANE_TOL * (1.0 + np.abs(x0) + np.abs(x1) + np.abs(offset[None, :]))
    side = x0 * normal[None, :, 0] + x1 * normal[None, :, 1] - offset[None, :]
    return np.asarray(np.all(side >= margin, axis=1))


def _masked_round(
    vals: FloatArray,
    score: FloatArray,
    masks: tuple[BoolArray, BoolArray, BoolArray],
    centre: int,
) -> tuple[FloatArray, FloatArray, BoolArray, BoolArray, BoolArray]:
    """The values, the first score and the last candidates of :func:`_tube_airspace`, and
    per slot ``k`` the candidates whose links in (``head_ok[k]``) and out
    (``tail_ok[k]``, of slot ``k - 1``) are kept: ``(K, M)`` each, row 0 unused."""
    allowed, ok_head, ok_tail = masks
    k_slots = len(allowed)
    vals = np.where(allowed, vals, -np.inf)
    first = allowed[0] & ok_head[0]
    first[centre] = True
    score = np.where(first, score, -np.inf)
    head_ok = ok_head[:k_slots] & allowed
    tail_ok = np.ones_like(head_ok)
    tail_ok[1:] = ok_tail[1:k_slots] & allowed[:-1]
    last = allowed[-1] & ok_tail[k_slots]
    last[centre] = True
    return vals, score, last, head_ok, tail_ok


def _tube_airspace(
    geom: AirspaceGeometry,
    q: FloatArray,
    cand: FloatArray,
    vals: FloatArray,
    score: FloatArray,
    linked: BoolArray,
    moved_m: float,
    centre: int,
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Restrict one tube round to the airspace (``linked`` is updated in place).

    A candidate moves at most ``moved_m`` from the current path, so a candidate
    segment stays within ``moved_m`` of the current one and can only meet the
    zone pieces that are that close to it.  For each of them the current
    segment's separating line (:meth:`AirspaceGeometry.separating_halfplanes`)
    is kept: a candidate segment whose two ends are on the free side of every
    such line is allowed (the other candidates are dropped, soundly).  Returns
    the values and the first slot's score with the dropped candidates at
    ``-inf``, and which last candidates may fly to the end.
    """
    masks = _tube_masks(geom, q, cand, moved_m, centre)
    vals, score, last, head_ok, tail_ok = _masked_round(vals, score, masks, centre)
    for k in range(1, len(vals)):
        # Link from cand[k-1] (q[k]) to cand[k] (q[k+1]): segment k.
        pairs = linked[k - 1] & head_ok[k][:, None] & tail_ok[k][None, :]
        pairs[centre, centre] = True
        linked[k - 1] = pairs
    return vals, score, last
