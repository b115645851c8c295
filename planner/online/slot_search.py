r"""One slot's certified maximisation, lean: the online greedy decision's hot path.

The online greedy policy (:mod:`planner.online.decision`) maximises one slot's value
:math:`V(a(q))` over the intersection of a few disks (the speed limit and the
reachability constraint, eq. ``qmobile``) and a box.  :func:`planner.certificate.bnb.maximise`
solves that, and many problems at once; with a single problem most of its time
is numpy's per-call overhead, not arithmetic.  :func:`maximise_one` runs the
same branch and bound (the same cells, probes, bounds, pruning and budget, so
the same point, value and bound to the last bit, see
``tests/planner/online/test_slot_search.py``; only a thin box starts from near-square
cells, :func:`_grid_counts`) with the per-problem constants prepared once and
every depth in a few calls:

* every cell of a depth has the same half-width, so the cell bound

  .. math:: \bar a_g(B) = \frac{\gamma_0}{H^2 + \max_u \operatorname{dist}^2(B, r_{g,u})}

  and the gains at the cells' probes are computed together, as one array of
  points with a per-row half-width (0 for a probe: the distance to a point);
* points are held as coordinate rows and the users as ``(U, G, 1)``, so the
  worst user of each group is a maximum over the leading axis: the gains come
  out ``(G, P)``, one column per point, and ``score`` takes them so
  (:func:`planner.power.slot_scorer_columns`).

:func:`polish_one` is :func:`planner.certificate.bnb.polish` for one problem.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from planner import _jit
from planner._slot_kernels import grid_parts, maximise_kernel, polish_kernel
from planner.channel import ChannelModel
from planner.model import BoolArray, FloatArray
from planner.power import QOS_MARGIN_BPS_HZ, ColumnScorer

#: ``gains (G, P) -> values (P,)``: non-decreasing in every gain.
Score = Callable[[FloatArray], FloatArray]


@dataclass(frozen=True)
class SlotRegion:
    """One slot problem: users ``(G, U, 2)`` (padded), the disks and the search box."""

    users_m: FloatArray  # (G, U, 2)
    present: BoolArray  # (G,)
    altitude_m: float
    gamma0: float
    centres_m: FloatArray  # (D, 2)
    radii_m: FloatArray  # (D,)
    box: FloatArray  # (4,): xmin, ymin, xmax, ymax
    channel: ChannelModel | None = None


@dataclass(frozen=True)
class SlotOptimum:
    point_m: FloatArray  # (2,) best point found (NaN when none is feasible)
    value: float  # its value (-inf when none)
    upper: float  # certified upper bound over the region


@lru_cache(maxsize=16)
def _stencil(ticks: tuple[float, ...]) -> FloatArray:
    """Offsets ``(2, K*K)`` of a square stencil over ``ticks`` (read-only, shared)."""
    t = np.array(ticks)
    out = np.stack([a.ravel() for a in np.meshgrid(t, t, indexing="ij")])
    out.flags.writeable = False
    return out


@lru_cache(maxsize=16)
def _split_stencil(split: int) -> FloatArray:
    """Children's centres ``(2, 1, split**2)`` in half-widths of the child."""
    ticks = tuple(float(v) for v in 2.0 * np.arange(split) - (split - 1))
    out = _stencil(ticks)[:, None, :]
    out.flags.writeable = False
    return out


@lru_cache(maxsize=64)
def _grid_stencil(nx: int, ny: int) -> FloatArray:
    """Centres ``(2, nx*ny)`` of an ``nx x ny`` grid over the unit square (read-only)."""
    ticks_x, ticks_y = (np.arange(nx) + 0.5) / nx, (np.arange(ny) + 0.5) / ny
    out = np.stack([a.ravel() for a in np.meshgrid(ticks_x, ticks_y, indexing="ij")])
    out.flags.writeable = False
    return out


#: Boxes more elongated than this (a lens between nearly touching disks, which took 3.5 ms
#: split evenly) get an elongated initial grid of near-square cells.
SQUARE_ASPECT = 8.0


def _grid_counts(span: FloatArray, initial_grid: int) -> tuple[int, int]:
    """Initial cells per axis: ``initial_grid`` each, unless the box is thin.

    A thin box (a lens between two nearly touching disks) split evenly gives thin
    cells whose bounds stay loose along their long side for many depths; its cells
    are made near-square instead, at most ``4 initial_grid**2`` of them.
    """
    long, short = float(span.max()), float(span.min())
    if long <= SQUARE_ASPECT * short or long <= 0.0:
        return initial_grid, initial_grid
    most = 4 * initial_grid**2
    aspect = long / short if short > long / most else float(most)
    few = max(1, round(initial_grid / math.sqrt(aspect)))
    many = min(math.ceil(aspect * few), most // few)
    return (many, few) if span[0] >= span[1] else (few, many)


#: The stencil of :func:`polish_one`.
POLISH_TICKS = (-1.0, -0.5, 0.0, 0.5, 1.0)
#: A 9 x 9 stencil: with the step quartered, the resolution of :data:`POLISH_TICKS`
#: halved, in half the iterations (numpy's per-call cost, not the points, dominates).
FINE_POLISH_TICKS = tuple(k / 4.0 for k in range(-4, 5))


def _binding_disks(region: SlotRegion, grow_m: float, projects: bool) -> BoolArray:
    """The disks that can change a test or a projection of a search; the others are dropped.

    Disk ``d`` is dropped when it holds, with a margin against rounding, either
    another kept disk ``e`` (before it when the search ``projects``: a point
    projected onto ``e`` or tested inside ``e`` is then inside ``d``, and a cell
    that meets ``e`` meets ``d``), or the box grown by ``grow_m`` together with
    the centres of the disks before it (every point a search tests or projects
    lies in that hull).  Either way its test always passes and its projection
    never moves a point: dropping it changes no result.
    """
    # Plain floats: a handful of disks and corners, numpy calls would dominate.
    centres: list[tuple[float, float]] = [
        (x, y) for x, y in np.asarray(region.centres_m, dtype=np.float64).reshape(-1, 2).tolist()
    ]
    radii: list[float] = np.asarray(region.radii_m, dtype=np.float64).reshape(-1).tolist()
    x0, y0, x1, y1 = np.asarray(region.box, dtype=np.float64).tolist()
    corners = [(x, y) for x in (x0 - grow_m, x1 + grow_m) for y in (y0 - grow_m, y1 + grow_m)]
    keep = np.ones(len(radii), dtype=bool)
    for d, ((cx, cy), radius) in enumerate(zip(centres, radii, strict=True)):
        inner = radius * (1.0 - 1e-9)
        held = corners + centres[:d]
        if all((x - cx) ** 2 + (y - cy) ** 2 <= inner**2 for x, y in held):
            keep[d] = False
            continue
        for e, ((ex, ey), other) in enumerate(zip(centres, radii, strict=True)):
            if e == d or not keep[e] or (projects and e > d):
                continue
            if math.hypot(ex - cx, ey - cy) + other <= inner:
                keep[d] = False
                break
    return keep


class _Prepared:
    """Constants of one region, laid out for the vectorised steps.

    Points are ``(2, P)`` arrays (a row per coordinate) and the users ``(2, U, G, 1)``,
    so that both coordinates go through one call, the worst user is a maximum over a
    leading axis (whole rows, no short-axis reduction) and the gains come out ``(G, P)``.
    """

    def __init__(self, region: SlotRegion, grow_m: float = 0.0, projects: bool = True) -> None:
        users = np.asarray(region.users_m, dtype=np.float64)  # (G, U, 2)
        self.users = np.ascontiguousarray(users.transpose(2, 1, 0))[..., None]  # (2, U, G, 1)
        self.all_present = bool(region.present.all())
        self.present = np.asarray(region.present)[:, None]
        self.h2 = float(region.altitude_m) ** 2
        self.altitude_m = float(region.altitude_m)
        self.gamma0 = float(region.gamma0)
        channel = region.channel
        self.channel = None if channel is None or channel.free_space else channel
        keep = _binding_disks(region, grow_m, projects)
        centres = np.asarray(region.centres_m, dtype=np.float64)[keep]  # (D, 2)
        self.radii = np.asarray(region.radii_m, dtype=np.float64)[keep]  # (D,)
        self.disk_centres = [c[:, None] for c in centres]  # D x (2, 1)
        self.centres = np.ascontiguousarray(centres.T)[..., None]  # (2, D, 1)
        self.r2 = (self.radii**2)[:, None]  # (D, 1)

    def gains(self, pts: FloatArray, half: FloatArray | None = None) -> FloatArray:
        """Gain bounds ``(G, P)`` over boxes of half-widths ``half (2, P)`` around the points
        ``pts (2, P)``; without ``half`` (or where it is 0) the gains at the points."""
        # In place: a large temporary is a fresh mapping (page faults) every time.
        g = self.users - pts[:, None, None, :]  # (2, U, G, P)
        if half is not None:
            np.abs(g, out=g)
            g -= half[:, None, None, :]
            np.maximum(g, 0.0, out=g)
        g *= g  # |d|^2 = d^2 to the bit: no absolute value without half-widths
        dist = g[0]
        dist += g[1]
        sq = self.h2 + dist.max(axis=0)
        if self.channel is not None:
            gains = self.channel.gains(self.gamma0, self.altitude_m, sq)
        else:
            gains = self.gamma0 / sq
        return gains if self.all_present else np.where(self.present, gains, 0.0)

    def holds_box(self, lo: FloatArray, hi: FloatArray) -> bool:
        """The box ``[lo, hi]`` lies inside every disk, with a margin against rounding: then
        every point in it passes :meth:`inside`, every cell in it :meth:`meets`, and
        :meth:`project` leaves it unmoved."""
        (x0, y0), (x1, y1) = lo.tolist(), hi.tolist()
        for (cx, cy), r2 in zip(
            self.centres[:, :, 0].T.tolist(), self.r2[:, 0].tolist(), strict=True
        ):
            dx, dy = max(cx - x0, x1 - cx), max(cy - y0, y1 - cy)
            if dx * dx + dy * dy > r2 * (1.0 - 1e-9):
                return False
        return True

    def project(self, pts: FloatArray) -> FloatArray:
        """One pass of radial projections onto the disks (as
        :func:`planner.certificate.bnb._project`)."""
        for centre, radius in zip(self.disk_centres, self.radii, strict=True):
            off = pts - centre
            sq = off * off
            dist = np.sqrt(sq[0] + sq[1])
            scale = radius * (1.0 - 1e-12) / np.maximum(dist, 1e-300)
            pts = np.where(dist > radius, centre + off * scale, pts)
        return pts

    def inside(self, pts: FloatArray) -> BoolArray:
        """``(P,)``: the points are in every disk."""
        d = pts[:, None, :] - self.centres  # (2, D, P)
        d *= d
        return np.asarray(np.all(d[0] + d[1] <= self.r2, axis=0))

    def meets(self, pts: FloatArray, half: FloatArray) -> BoolArray:
        """``(P,)``: the boxes of half-widths ``half (2,)`` around the points meet every disk."""
        gap = np.abs(self.centres - pts[:, None, :])
        gap -= half[:, None, None]
        np.maximum(gap, 0.0, out=gap)
        gap *= gap
        return np.asarray(np.all(gap[0] + gap[1] <= self.r2, axis=0))


def maximise_one(
    region: SlotRegion,
    score: Score,
    *,
    rel_gap: float = 1e-4,
    abs_gap: float = 1e-9,
    max_depth: int = 40,
    initial_grid: int = 8,
    max_cells: int = 8192,
    split: int = 2,
) -> SlotOptimum:
    """:func:`planner.certificate.bnb.maximise` for one problem (one tree, one set of disks).

    The returned ``upper`` bounds ``score(a(q))`` over the region whatever the
    budget (cells dropped by ``max_cells`` keep counting with their bounds).
    With the compiled kernels on, a free-space region scored by a
    :class:`~planner.power.ColumnScorer` is searched by
    :func:`planner._slot_kernels.maximise_kernel` (the same search as loops).
    """
    if (compiled := _compiled(region, score)) is not None:
        box = np.array(region.box, dtype=np.float64)  # writable: one signature
        out = maximise_kernel(
            *compiled,
            *_kernel_disks(region),
            box,
            np.array(_grid_counts(box[2:] - box[:2], initial_grid), dtype=np.int64),
            np.array([rel_gap, abs_gap], dtype=np.float64),
            np.array([max_depth, max_cells, split], dtype=np.int64),
        )
        return SlotOptimum(point_m=out[:2].copy(), value=float(out[2]), upper=float(out[3]))
    prep = _Prepared(region)
    box = np.asarray(region.box, dtype=np.float64)
    offsets = _split_stencil(split)  # (2, 1, split**2)
    span = box[2:] - box[:2]
    counts = _grid_counts(span, initial_grid)
    pts = box[:2, None] + _grid_stencil(*counts) * span[:, None]  # (2, C)
    half = span / (2 * np.array(counts))
    lower, dropped, remaining = -np.inf, -np.inf, -np.inf
    best = np.full(2, np.nan)
    for _ in range(max_depth):
        count = pts.shape[1]
        # Cells all inside the disks (the search has closed in on an interior maximiser):
        # every test passes and the probes are the centres.
        interior = prep.holds_box(pts.min(axis=1) - half, pts.max(axis=1) + half)
        probe = pts if interior else prep.project(pts)
        widths = np.zeros((2, 2 * count))
        widths[:, :count] = half[:, None]
        both = score(prep.gains(np.concatenate([pts, probe], axis=1), widths))
        upper, value = both[:count], both[count:]
        meets = np.ones(count, dtype=bool) if interior else prep.meets(pts, half)
        ok = meets if interior else prep.inside(probe) & meets
        if ok.any():
            cand = np.where(ok, value, -np.inf)
            k = int(cand.argmax())
            if cand[k] > lower:
                lower, best = float(cand[k]), probe[:, k].copy()
        tolerance = max(abs_gap, rel_gap * abs(lower if np.isfinite(lower) else 0.0))
        active = meets & (upper > lower + tolerance)
        gone = meets & ~active
        if gone.any():
            dropped = max(dropped, float(upper[gone].max()))
        live = int(np.count_nonzero(active))
        if not live:
            remaining = -np.inf
            break
        remaining = float(upper[active].max())
        if live * split * split > max_cells:
            idx = np.flatnonzero(active)
            order = idx[np.argsort(-upper[idx], kind="stable")]
            lost = order[max_cells // (split * split) :]
            active[lost] = False
            dropped = max(dropped, float(upper[lost].max()))
        half = half / split
        pts = (pts[:, active, None] + offsets * half[:, None, None]).reshape(2, -1)
    return SlotOptimum(point_m=best, value=lower, upper=max(lower, dropped, remaining))


def polish_one(
    region: SlotRegion,
    score: Score,
    point_m: FloatArray,
    step_m: float,
    *,
    iterations: int = 24,
    ticks: tuple[float, ...] = POLISH_TICKS,
    shrink: float = 0.5,
) -> tuple[FloatArray, float]:
    """:func:`planner.certificate.bnb.polish` for one problem: a zoom search that never leaves the
    region and never worsens (by default a 5 x 5 stencil, the step halved each iteration;
    ``ticks`` and ``shrink`` give another stencil, e.g. :data:`FINE_POLISH_TICKS` with
    ``shrink=0.25``: the same final resolution in half the iterations)."""
    # The points move at most ``step / (1 - shrink)`` from the start, and look ``step``
    # further (``max(ticks) <= 1``).
    assert 0.0 < shrink <= 0.5 and max(abs(t) for t in ticks) <= 1.0
    if (compiled := _compiled(region, score)) is not None:
        out = polish_kernel(
            *compiled,
            np.array(point_m, dtype=np.float64),
            np.array(ticks, dtype=np.float64),
            np.array([step_m, shrink], dtype=np.float64),
            *_kernel_disks(region),
            int(iterations),
        )
        return out[:2].copy(), float(out[2])
    moved = replace(region, box=np.tile(np.asarray(point_m, dtype=np.float64), 2))
    prep = _Prepared(moved, grow_m=3.0 * float(step_m))
    offsets = _stencil(ticks)  # (2, K*K)
    point = np.asarray(point_m, dtype=np.float64).copy()
    value = -np.inf
    step = float(step_m)
    for _ in range(iterations):
        cand = point[:, None] + step * offsets
        vals = score(prep.gains(cand))
        if not prep.holds_box(point - step, point + step):
            vals = np.where(prep.inside(cand), vals, -np.inf)
        k = int(vals.argmax())
        if vals[k] > value:
            point, value = cand[:, k].copy(), float(vals[k])
        step *= shrink
    return point, value


def _compiled(
    region: SlotRegion, score: Score
) -> tuple[FloatArray, BoolArray, FloatArray, FloatArray, FloatArray] | None:
    """The kernels' first inputs when they apply (kernels on, free space, a
    :class:`~planner.power.ColumnScorer` of as many rates as groups): users ``(2, G, U)``,
    ``present (G,)``, ``[H^2, gamma0]``, the rates and the scorer's constants
    (:data:`planner._slot_kernels.SCORER`); else None (the numpy path).  Every array is a
    fresh writable one: numba compiles a read-only array separately."""
    channel = region.channel
    if not _jit.enabled() or not isinstance(score, ColumnScorer):
        return None
    if channel is not None and not channel.free_space:
        return None
    users = np.asarray(region.users_m, dtype=np.float64)
    if score.rates.shape != (users.shape[0],):
        return None
    constants = [float(score.uniform), score.rate, score.keep, score.grow, score.budget_w]
    return (
        np.array(users.transpose(2, 0, 1), order="C"),
        np.array(region.present, dtype=np.bool_),
        np.array([float(region.altitude_m) ** 2, float(region.gamma0)]),
        score.rates,
        np.array([*constants, QOS_MARGIN_BPS_HZ]),
    )


def _kernel_disks(region: SlotRegion) -> tuple[FloatArray, FloatArray]:
    """The disks as the kernels take them, centres ``(D, 2)`` and radii ``(D,)`` (fresh
    writable arrays); the kernels drop the ones that cannot bind (:func:`_binding_disks`)."""
    centres = np.array(region.centres_m, dtype=np.float64, order="C").reshape(-1, 2)
    return centres, np.array(region.radii_m, dtype=np.float64).reshape(-1)


class SlotValues:
    """``(x, y) -> score(a(q))`` at points given as coordinate rows ``(P,)`` (no region),
    and :meth:`grid` for the points of per-row grids (the same floats, fewer operations)."""

    def __init__(self, region: SlotRegion, score: Score) -> None:
        self._region, self._score = region, score
        self._prepared: _Prepared | None = None
        compiled = _compiled(region, score)
        #: The inputs of :func:`planner._slot_kernels.grid_parts` when it applies (equal
        #: minimum rates; :func:`_compiled`); fixed when made (the switch included).
        self._kernel = compiled if compiled is not None and compiled[4][0] else None

    def __call__(self, x: FloatArray, y: FloatArray) -> FloatArray:
        return self._score(self._prep().gains(np.stack([x, y])))

    def _prep(self) -> _Prepared:
        """The numpy path's layout, made on first use (the compiled grid does without)."""
        if self._prepared is None:
            self._prepared = _Prepared(self._region)
        return self._prepared

    def grid(self, xs: FloatArray, ys: FloatArray) -> FloatArray:
        """Values ``(K, A, B)`` at the points ``(xs[k, a], ys[k, b])``: equal, to the bit,
        to ``self(x, y)`` at those points flattened (the squared offsets per axis are
        the same floats, only computed once per coordinate; then summed x first).  With the
        kernels on and equal minimum rates, all but numpy's ``log2`` compiled (the same
        floats: :func:`planner._slot_kernels.grid_parts`)."""
        if self._kernel is not None and _jit.enabled():
            users, present, channel, _, scorer = self._kernel
            rows = np.array(xs, dtype=np.float64, order="C", ndmin=2)
            cols = np.array(ys, dtype=np.float64, order="C", ndmin=2)
            arg, base, feasible = grid_parts(users, present, channel, rows, cols, scorer)
            values = np.log2(arg)
            values += base
            values[~feasible] = -np.inf
            return values.reshape(rows.shape[0], rows.shape[1], cols.shape[1])
        prep = self._prep()
        dx = prep.users[0][..., None] - xs  # (U, G, K, A)
        dx *= dx
        dy = prep.users[1][..., None] - ys  # (U, G, K, B)
        dy *= dy
        dist = dx[..., :, None] + dy[..., None, :]  # (U, G, K, A, B)
        sq = prep.h2 + dist.max(axis=0)
        shape = sq.shape[1:]
        sq = sq.reshape(len(sq), -1)
        if prep.channel is not None:
            gains = prep.channel.gains(prep.gamma0, prep.altitude_m, sq)
        else:
            gains = prep.gamma0 / sq
        if not prep.all_present:
            gains = np.where(prep.present, gains, 0.0)
        return self._score(gains).reshape(shape)


def slot_values(
    users_m: FloatArray,
    present: BoolArray,
    altitude_m: float,
    gamma0: float,
    score: Score,
    channel: ChannelModel | None = None,
) -> SlotValues:
    """``(x, y) -> score(a(q))`` at points given as coordinate rows ``(P,)`` (no region)."""
    none, box = np.zeros((0, 2)), np.zeros(4)
    region = SlotRegion(users_m, present, altitude_m, gamma0, none, none[:, 0], box, channel)
    return SlotValues(region, score)
