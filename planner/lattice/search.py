r"""Global trajectory search: a dynamic programme over a lattice, then tube refinement.

With the exact per-slot power (:mod:`planner.power`) the objective of eq.
``optimizationproblemmain`` is a sum of slot values :math:`R_n(q[n])` linked
only by the speed limit :math:`\lVert q[n] - q[n-1] \rVert \le S_{\max}`, so

.. math:: V_n(q) = R_n(q) + \max_{\lVert q' - q \rVert \le S_{\max}} V_{n-1}(q')

solved over a lattice of candidate positions finds a near-global trajectory.

* The lattice covers the bounding box of the users, the start and the end
  (a path outside it is never better, see :mod:`planner.certificate.bnb`), with a spacing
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

import numpy as np

from planner import _jit
from planner.evaluation import straight_line, values_at
from planner.lattice._kernels import tube_round_many, worst_sq_distance
from planner.lattice.airspace import (
    _lattice_search_airspace,
    _tube_airspace,
    _tube_round_compiled,
)
from planner.lattice.grid import (
    MOVE_SHRINK,
    _footprint,
    _interpolate,
    _stage_values,
    disk_max,
    plan_lattice,
    search_box,
)
from planner.model import BoolArray, FloatArray, IntArray, planar_norm
from planner.power import slot_scorer
from planner.problem import Problem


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
    energy budget, :mod:`planner.research.budget`): the flat dilation becomes a non-flat
    one whose structuring element is minus the energy of each move.

    With ``relax_cells > 0`` every move may exceed its limit by that many
    lattice cells: a lattice path then keeps up with a UAV flying at full
    speed (which a strict lattice cannot: its moves fall short of ``S_max`` by
    up to a cell), at the price of a path that must be projected back onto
    the speed limit (:func:`planner.alternation._socp.project_to_speed_limit`).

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
    d_start = planar_norm(grid - problem.start_m)
    d_end = planar_norm(grid - problem.end_m)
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
        if cost.active:  # an energy budget only: scipy loads lazily (issue 22)
            from scipy import ndimage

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
    i_last, j_last = np.unravel_index(int(np.argmax(last)), last.shape)
    picks: list[tuple[int, int]] = [(int(i_last), int(j_last))]
    for s in range(len(inner) - 1, 0, -1):
        i, j = picks[-1]
        carried = carry(s)
        r = math.floor(reach[s] / h)
        lo_i, lo_j = max(0, i - r), max(0, j - r)
        window = carried[lo_i : i + r + 1, lo_j : j + r + 1]
        near = planar_norm(grid[lo_i : i + r + 1, lo_j : j + r + 1] - grid[i, j])
        window = np.where(near <= reach[s], window - cost.of(s, near), -np.inf)
        k = np.unravel_index(int(np.argmax(window)), window.shape)
        picks.append((lo_i + int(k[0]), lo_j + int(k[1])))
    stage_points = np.vstack([problem.start_m, *[grid[p] for p in reversed(picks)], problem.end_m])
    return _interpolate(stage_points, ends)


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
    geom = None
    if problem.airspace is not None:  # the airspace stack loads lazily (issue 22)
        from planner.airspace.zones import geometry

        geom = geometry(problem.airspace, step)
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
    :func:`planner.lattice._kernels.worst_sq_distance`: the same operands, the same floats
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


@functools.cache
def _patch_offsets() -> tuple[FloatArray, int]:
    """The 81 offsets of a 9 x 9 patch (in patch units) and the index of ``(0, 0)``
    (made once: read-only)."""
    ticks = np.arange(-4, 5) / 4.0
    offsets = np.stack(np.meshgrid(ticks, ticks, indexing="ij"), axis=-1).reshape(-1, 2)
    offsets.setflags(write=False)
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
    is finite (the numpy twin of :func:`planner.lattice._kernels.tube_round_many`)."""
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
