r"""Shared-band fleet power by successive convex approximation (issue 25, ``bands: shared``).

In slot n user u of group g, served by UAV :math:`k = a[n, g]`, sees

.. math:: \mathrm{SINR}_u = \frac{p_g h_{ku}}{h_{ku} \sum_{j \in O^k_g} p_j
          + \sum_{l \ne k} P_l h_{lu} + 1}, \qquad P_l = \sum_{j : a[n,j] = l} p_j,

(normalised gains :math:`h = \text{gain} / \sigma^2`; :math:`O^k_g` the groups of k with a
larger group gain :math:`\min_u h_{ku}`), and the group's rate is the least of its users'
:math:`\log_2(1 + \mathrm{SINR}_u)`.  Every denominator is affine in the powers of the slot,
:math:`D_u(p) = 1 + b_u^\top p`, and so is the numerator plus it,
:math:`E_u(p) = D_u(p) + h_{ku} p_g`, so each user's rate is a difference of concave functions

.. math:: R_u(p) = \log_2 E_u(p) - \log_2 D_u(p).

The SCA step replaces :math:`\log_2 D_u` by its tangent at the current point
:math:`p^0` (an upper bound: it is concave), which gives a concave minorant of every
:math:`R_u` that is tight at :math:`p^0`, and solves the convex programme

.. math:: \max_{p \ge 0, r} \sum_g r_g \quad\text{s.t.}\quad
          r_g \le \log_2 E_u(p) - \log_2 D_u(p^0) - \frac{b_u^\top (p - p^0)}{D_u(p^0)\ln 2}
          \;\forall u \in g,\quad r_g \ge c_g,\quad \sum_{g : a[n,g] = k} p_g \le P^{\max}_k

(exponential cones, one Clarabel programme for every slot and start at once).  The
minorant makes every solution at least as good as :math:`p^0` on the true model; each slot's
step is nevertheless checked on the true rates (and shortened towards :math:`p^0` when the
solver's tolerances cost a hair), so the true total of a slot never falls.

Start points: the least powers that meet every minimum rate (the smallest fixed point of
the standard interference function :math:`p_g = \max_u (2^{c_g} - 1) D_u(p) / h_{ku}`,
reached monotonically from 0; a slot where it leaves a budget is infeasible), the given
``start_w`` where feasible, and for each UAV the least powers with its groups' minimum rates
raised as far as the others allow (so that a slot where one UAV should dominate is found).
The best point of every slot is returned.
"""

from __future__ import annotations

import math
from typing import Any

import clarabel
import numpy as np

from planner.alternation._socp import Triplets, _diagonal_csc, _new_solver, _stack_csc
from planner.model import BoolArray, FloatArray, IntArray, sic_stronger

#: The minimum rates the programmes aim at are raised by this much (bit/s/Hz), so that the
#: solver's tolerances never leave a true rate below its minimum.
TARGET_MARGIN_BPS_HZ = 1e-7
_BACKTRACKS = 6
_LN2 = math.log(2.0)
_EXP = clarabel.ExponentialConeT()


def _server_gains(gains_knu: FloatArray, assoc: IntArray) -> FloatArray:
    """``h[n, g, u]`` from the UAV serving group g in slot n, shape (N, G, U)."""
    n_slots, n_groups = assoc.shape
    return gains_knu[assoc, np.arange(n_slots)[:, None], np.arange(n_groups)[None, :]]


def coefficients(
    gains_knu: FloatArray, present: BoolArray, assoc: IntArray
) -> tuple[FloatArray, FloatArray]:
    r"""The affine denominators: ``(b, h)`` with :math:`D_u = 1 + b[n,g,u,:] \cdot p[n]`.

    ``b`` has shape (N, G, U, G) (zero columns for absent groups), ``h`` (N, G, U) is the
    serving gain (the numerator adds :math:`h p_g`).
    """
    n_slots, n_groups = assoc.shape
    h = _server_gains(gains_knu, assoc)
    group_gain = np.where(present, h.min(axis=-1), 0.0)
    same = assoc[:, :, None] == assoc[:, None, :]  # [n, g, j]
    stronger = same & sic_stronger(group_gain) & present[:, None, :]  # planner.model's order
    # gains of j's server at g's users: gains_knu[assoc[n, j], n, g, u] -> [n, g, u, j]
    cross = gains_knu[
        assoc[:, None, None, :],
        np.arange(n_slots)[:, None, None, None],
        np.arange(n_groups)[None, :, None, None],
        np.arange(gains_knu.shape[-1])[None, None, :, None],
    ]
    other = ~same & present[:, None, :]
    b = h[..., None] * stronger[:, :, None, :] + cross * other[:, :, None, :]
    return b, h


def shared_rates(
    gains_knu: FloatArray, present: BoolArray, assoc: IntArray, power_w: FloatArray
) -> FloatArray:
    """Group rates (N, G) in bit/s/Hz of ``power_w`` (K, N, G) under the shared-band model."""
    b, h = coefficients(gains_knu, present, assoc)
    p = _served_power(power_w, assoc)
    return _rates(b, h, present, p)


def _served_power(power_w: FloatArray, assoc: IntArray) -> FloatArray:
    """Each group's power from its server, (N, G)."""
    n_slots, n_groups = assoc.shape
    return np.asarray(power_w[assoc, np.arange(n_slots)[:, None], np.arange(n_groups)[None, :]])


def _rates(b: FloatArray, h: FloatArray, present: BoolArray, p: FloatArray) -> FloatArray:
    denominator = 1.0 + np.einsum("...guj,...j->...gu", b, p)
    user = np.log2(1.0 + h * p[..., :, None] / denominator)
    return np.where(present, user.min(axis=-1), 0.0)


def _loads(p: FloatArray, assoc: IntArray, n_uavs: int) -> FloatArray:
    """Each UAV's total power per slot, (..., K)."""
    onehot = (assoc[..., None] == np.arange(n_uavs)).astype(np.float64)
    return np.asarray(np.einsum("...g,...gk->...k", p, onehot))


def least_power(
    b: FloatArray,
    h: FloatArray,
    present: BoolArray,
    assoc: IntArray,
    target_bps_hz: FloatArray,
    max_power_w: FloatArray,
) -> tuple[FloatArray, BoolArray]:
    r"""The least powers meeting ``target`` (S, G) in every slot, and whether they fit.

    The least fixed point of :math:`T(p)_g = \max_u (2^{c_g} - 1) D_u(p) / h_u`, a maximum
    of monotone affine maps, by policy iteration: fix each group's binding user, solve the
    linear system, rebind at the solution, until the binding users settle (each solution
    is at least the one before, so this ends).  A slot without a non-negative solution
    (the minimum rates cannot be met together at any power) or whose solution leaves a
    budget is infeasible.
    """
    n_slots, n_groups, n_users = h.shape
    need = np.where(present & (target_bps_hz > 0.0), np.expm1(target_bps_hz * _LN2), 0.0)
    inv_h = np.reciprocal(h, out=np.zeros_like(h), where=h > 0.0)
    p = np.zeros((n_slots, n_groups))
    ok = np.ones(n_slots, dtype=bool)
    eye = np.eye(n_groups)
    slot_i = np.arange(n_slots)[:, None]
    group_i = np.arange(n_groups)[None, :]
    binding = None
    for _ in range(4 * n_users * n_groups + 8):
        d = 1.0 + np.einsum("sguj,sj->sgu", b, p)
        new_binding = np.argmax(d * inv_h, axis=-1)
        if binding is not None and np.array_equal(new_binding, binding):
            break
        binding = new_binding
        scale = need * inv_h[slot_i, group_i, binding]  # (S, G)
        matrix = eye - scale[..., None] * b[slot_i, group_i, binding]  # (S, G, G)
        with np.errstate(all="ignore"):
            try:
                solved = np.linalg.solve(matrix, scale[..., None])[..., 0]
            except np.linalg.LinAlgError:
                solved = np.stack(
                    [_solve_or_inf(mt, sc) for mt, sc in zip(matrix, scale, strict=False)]
                )
        good = np.all(np.isfinite(solved), axis=-1) & np.all(solved >= -1e-12, axis=-1)
        ok &= good
        p = np.where(ok[:, None], np.maximum(solved, 0.0), 0.0)
    # Rounding: the linear solve may leave a rate a hair short; step up by one application.
    d = 1.0 + np.einsum("sguj,sj->sgu", b, p)
    p = np.maximum(p, need * np.max(d * inv_h, axis=-1))
    ok &= np.all(_loads(p, assoc, len(max_power_w)) <= max_power_w, axis=-1)
    return np.where(ok[:, None], p, 0.0), ok


def _solve_or_inf(matrix: FloatArray, rhs: FloatArray) -> FloatArray:
    try:
        return np.asarray(np.linalg.solve(matrix, rhs))[:, 0]
    except np.linalg.LinAlgError:
        return np.full(len(rhs), np.inf)


def shared_power(
    gains_knu: FloatArray,
    present: BoolArray,
    assoc: IntArray,
    min_rate_bps_hz: FloatArray,
    max_power_w: FloatArray,
    start_w: FloatArray | None = None,
    *,
    max_iterations: int = 8,
    tol_bps_hz: float = 1e-6,
) -> tuple[FloatArray, BoolArray]:
    """Shared-band powers (K, N, G) maximising the total rate, and the feasible slots (N,).

    See the module docstring: the least-power point decides feasibility, the search over
    the UAVs' totals (:func:`totals_search`) gives the start, ``start_w`` (K, N, G) replaces
    it in a slot where it is feasible and better, then at most ``max_iterations`` SCA steps
    (each slot stops once a step gains less than ``tol_bps_hz``).  Infeasible slots get
    power 0 and ``feasible`` False.
    """
    gains_knu = np.asarray(gains_knu, dtype=np.float64)
    assoc = np.asarray(assoc, dtype=np.intp)
    present = np.asarray(present, dtype=bool)
    budgets = np.asarray(max_power_w, dtype=np.float64)
    n_uavs, n_slots, n_groups, _ = gains_knu.shape
    rates = np.broadcast_to(np.asarray(min_rate_bps_hz, dtype=np.float64), (n_slots, n_groups))
    rates = np.where(present, rates, 0.0)
    b, h = coefficients(gains_knu, present, assoc)
    target = np.where(rates > 0.0, rates + TARGET_MARGIN_BPS_HZ, 0.0)
    p_min, feasible = least_power(b, h, present, assoc, target, budgets)
    p = p_min
    total = _rates(b, h, present, p).sum(axis=-1)
    candidates = [totals_search(gains_knu, present, assoc, target, budgets, p_min)]
    if start_w is not None:
        candidates.append(_served_power(np.asarray(start_w, dtype=np.float64), assoc) * present)
    for candidate in candidates:
        value = _rates(b, h, present, candidate).sum(axis=-1)
        better = _meets(b, h, present, assoc, rates, budgets, candidate) & (value > total)
        p = np.where(better[:, None], candidate, p)
        total = np.where(better, value, total)
    active = feasible.copy()
    for _ in range(max_iterations):
        if not active.any():
            break
        proposal = _sca_step(b, h, present, assoc, target, budgets, p, active)
        if proposal is None:
            break
        p, gained = _accept(b, h, present, assoc, rates, budgets, p, proposal, total, active)
        total = np.where(active, total + gained, total)
        active &= gained > tol_bps_hz
    p = np.where(feasible[:, None], p * present, 0.0)
    power = np.zeros((n_uavs, n_slots, n_groups))
    power[assoc, np.arange(n_slots)[:, None], np.arange(n_groups)[None, :]] = p
    return power, feasible


#: Levels of each UAV's total power (fractions of its budget) in the grid of
#: :func:`totals_search`, and the coordinate-search rounds that refine the best.
GRID_LEVELS = (0.0, 0.02, 0.06, 0.15, 0.3, 0.5, 0.75, 1.0)
REFINE_ROUNDS = 16
#: How many families' best points (by value) the coordinate search starts from, per slot.
REFINE_STARTS = 7
#: Most grid points per slot (more UAVs: a coarser grid, then the coordinate search).
GRID_POINTS = 512


def totals_search(
    gains_knu: FloatArray,
    present: BoolArray,
    assoc: IntArray,
    target_bps_hz: FloatArray,
    budgets: FloatArray,
    p_min: FloatArray,
) -> FloatArray:
    r"""The best powers (N, G) over the UAVs' totals :math:`P_k \in [0, P^{\max}_k]`.

    With every total fixed the other UAVs' interference at each user is fixed, and UAV k's
    groups see the effective gains :math:`e_u = h_{ku} / (1 + \sum_{l \ne k} P_l h_{lu})`:
    the single-UAV model, whose closed form (all groups but the first in SIC order at their
    minimum, the first the rest; :mod:`planner.power`) is exact when the SIC order by
    :math:`h_k` agrees with the order by :math:`e` and feasible always.  A grid over the
    totals, the least-power point's own totals among them, then a coordinate search.
    Slots where no total is feasible keep ``p_min``.
    """
    n_uavs, n_slots, _n_groups, _ = gains_knu.shape
    # A UAV that serves nobody transmits nothing: only the others' totals are searched.
    active = np.flatnonzero([np.any(present & (assoc == k)) for k in range(n_uavs)])
    if not len(active):
        return p_min
    per_axis = max(2, min(len(GRID_LEVELS), int(GRID_POINTS ** (1.0 / len(active)))))
    levels = np.asarray(GRID_LEVELS)[np.linspace(0, len(GRID_LEVELS) - 1, per_axis).astype(int)]
    axes = [levels if k in active else np.zeros(1) for k in range(n_uavs)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, n_uavs)
    fractions = np.broadcast_to(grid[:, None, :], (len(grid), n_slots, n_uavs))
    own = _loads(p_min, assoc, n_uavs) / budgets  # (N, K)
    fractions = np.concatenate([fractions, own[None]], axis=0)
    # The optimum usually holds some UAVs at the least total their groups' minimum rates
    # allow (given the others'): each grid point also with one, then two UAVs there.
    forms = _ClosedForms(gains_knu, present, assoc, target_bps_hz, budgets)
    values, powers, least = forms(fractions)
    sets = [(fractions, values, powers)]
    frontier = [(fractions, least, -1)]
    for _ in range(min(2, len(active) - 1)):
        grown = []
        for base, base_least, after in frontier:
            for k in active[active > after]:
                moved = base.copy()
                moved[..., k] = np.minimum(base_least[..., k] * (1.0 + 1e-10), 1.0)
                v, p, lst = forms(moved)
                sets.append((moved, v, p))
                grown.append((moved, lst, k))
        frontier = grown
    # Every family of candidates (the grid, one UAV at its least, two) has its own basin:
    # the best point of each family per slot, and the best few of those are refined.
    slot = np.arange(n_slots)
    tops = [np.argmax(v, axis=0) for _, v, _ in sets]
    fractions = np.stack([f[i, slot] for (f, _, _), i in zip(sets, tops, strict=True)])
    values = np.stack([v[i, slot] for (_, v, _), i in zip(sets, tops, strict=True)])
    powers = np.stack([p[i, slot] for (_, _, p), i in zip(sets, tops, strict=True)])
    order = np.argsort(-values, axis=0, kind="stable")
    picks = order[: min(REFINE_STARTS, len(values))]  # (S, N): the starts of every slot
    v, p = _refine(forms, active, fractions[picks, slot], values[picks, slot], powers[picks, slot])
    # The first start of the largest value (as one start after the other, strictly better).
    best = np.argmax(v, axis=0)
    value, power = v[best, slot], p[best, slot]
    return np.where(np.isfinite(value)[:, None], power, p_min)


def _refine(
    forms: _ClosedForms,
    active: IntArray,
    frac: FloatArray,
    value: FloatArray,
    power: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Coordinate search of :func:`totals_search` from every start at once: ``frac``
    (S, N, K), ``value`` (S, N), ``power`` (S, N, G); each start's own search (the same
    moves as alone), values and powers (S, N), (S, N, G) at its end."""
    n_starts, n_slots, n_uavs = frac.shape
    start_i = np.arange(n_starts)[:, None]
    slot_i = np.arange(n_slots)[None, :]
    step = np.full((n_starts, n_slots, n_uavs), 0.05)
    n_moves = 2 * len(active)
    for _ in range(REFINE_ROUNDS):
        t_frac = np.repeat(frac[:, None], n_moves, axis=1)  # (S, T, N, K)
        for i, k in enumerate(active):
            t_frac[:, 2 * i, :, k] = np.clip(frac[..., k] + step[..., k], 0.0, 1.0)
            t_frac[:, 2 * i + 1, :, k] = np.clip(frac[..., k] - step[..., k], 0.0, 1.0)
        flat = t_frac.reshape(n_starts * n_moves, n_slots, n_uavs)
        t_val, t_pow, t_least = forms(flat)
        # The same moves with every other UAV at its least total for them (a move along
        # the ridge where their groups sit at their minimum rates).
        snapped = np.minimum(t_least * (1.0 + 1e-10), 1.0).reshape(t_frac.shape)
        for i, k in enumerate(active):
            snapped[:, 2 * i : 2 * i + 2, :, k] = t_frac[:, 2 * i : 2 * i + 2, :, k]
        s_val, s_pow, _ = forms(snapped.reshape(flat.shape))
        shape = (n_starts, n_moves, n_slots)
        t_frac = np.concatenate([t_frac, snapped], axis=1)
        t_val = np.concatenate([t_val.reshape(shape), s_val.reshape(shape)], axis=1)
        t_pow = np.concatenate([t_pow.reshape(*shape, -1), s_pow.reshape(*shape, -1)], axis=1)
        pick = np.argmax(t_val, axis=1)  # (S, N)
        best = t_val[start_i, pick, slot_i]
        improved = best > value
        frac = np.where(improved[..., None], t_frac[start_i, pick, slot_i], frac)
        power = np.where(improved[..., None], t_pow[start_i, pick, slot_i], power)
        value = np.where(improved, best, value)
        step = np.where(improved[..., None], step, 0.5 * step)
    return value, power


class _ClosedForms:
    """Values, powers and least totals of the closed form at given totals (see
    :func:`totals_search`), with what does not depend on the totals prepared once."""

    def __init__(
        self,
        gains_knu: FloatArray,
        present: BoolArray,
        assoc: IntArray,
        target_bps_hz: FloatArray,
        budgets: FloatArray,
    ) -> None:
        n_uavs, n_slots, n_groups, _ = gains_knu.shape
        self.gains_knu, self.present, self.assoc, self.budgets = gains_knu, present, assoc, budgets
        self.shape = (n_uavs, n_slots, n_groups)
        slot_i = np.arange(n_slots)[:, None]
        group_i = np.arange(n_groups)[None, :]
        self.h = gains_knu[assoc, slot_i, group_i]  # (N, G, U)
        group_gain = np.where(present, self.h.min(axis=-1), 0.0)
        # Every (slot, UAV) chain at once, padded: a pad has c = 0 and no inverse gain, so
        # it moves neither the climb nor the descent, and never takes the rest.
        self.chains = _chains(present, assoc, group_gain, n_uavs)  # (P, m), -1 pads
        self.pad = self.chains < 0
        self.pair_n = np.repeat(np.arange(n_slots), n_uavs)
        self.pair_k = np.tile(np.arange(n_uavs), n_slots)
        self.safe = np.maximum(self.chains, 0)
        self.c = np.where(self.pad, 0.0, target_bps_hz[self.pair_n[:, None], self.safe])
        self.rows, self.cols = np.nonzero(~self.pad)

    def __call__(self, fractions: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Values (C, N) and powers (C, N, G) of the closed form at the totals ``fractions``
        (C, N, K) of the budgets (``-inf`` where infeasible), and each UAV's least total
        (C, N, K, a fraction) given the others'."""
        n_uavs, n_slots, n_groups = self.shape
        totals = fractions * self.budgets  # (C, N, K)
        # every UAV's power at every user
        heard = np.einsum("cnk,kngu->cngu", totals, self.gains_knu)
        assoc = self.assoc
        own = np.take_along_axis(totals, np.broadcast_to(assoc, totals.shape[:1] + assoc.shape), 2)
        interference = heard - own[..., None] * self.h  # the other UAVs only
        effective = np.where(self.present, (self.h / (1.0 + interference)).min(axis=-1), 0.0)
        e = effective[:, self.pair_n[:, None], self.safe]  # (C, P, m)
        value, power, least = _chain_best(e, self.c, ~self.pad, totals[:, self.pair_n, self.pair_k])
        values = value.reshape(len(totals), n_slots, n_uavs).sum(axis=-1)
        least_fraction = least.reshape(len(totals), n_slots, n_uavs) / self.budgets
        powers = np.zeros((len(totals), n_slots, n_groups))
        powers[:, self.pair_n[self.rows], self.chains[self.rows, self.cols]] = power[
            :, self.rows, self.cols
        ]
        return values, np.maximum(powers, 0.0), least_fraction


def _chains(present: BoolArray, assoc: IntArray, group_gain: FloatArray, n_uavs: int) -> IntArray:
    """Each (slot, UAV)'s present groups in SIC order (strongest first), padded with -1."""
    n_slots, n_groups = present.shape
    key = np.where(present, group_gain, -np.inf)
    out = np.full((n_slots * n_uavs, n_groups), -1, dtype=np.intp)
    for k in range(n_uavs):
        mine = present & (assoc == k)
        order = np.argsort(np.where(mine, -key, np.inf), axis=1, kind="stable")
        taken = np.take_along_axis(mine, order, axis=1)
        out[k::n_uavs] = np.where(taken, order, -1)
    width = max(1, int((out >= 0).sum(axis=1).max(initial=0)))
    return out[:, :width]


def _chain_best(
    e: FloatArray, c: FloatArray, real: BoolArray, total_w: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    r"""Each UAV's best vertex: every group of its SIC chain (``e`` (C, P, m) strongest by
    :math:`h` first, minimum rates ``c`` (P, m), ``real`` False on pads) at its minimum but
    one, which gets the rest of ``total_w`` (C, P).  Values (C, P) (``-inf`` where none is
    feasible, 0 for an empty chain), powers (C, P, m) and the least total (C, P) that meets
    every minimum of the chain.

    With :math:`S_i` the power of the first i groups, the first groups at their minimum
    climb :math:`F_i = 2^{c_i} F_{i-1} + (2^{c_i} - 1)/e_i` from 0 and the last ones descend
    :math:`B_{i-1} = 2^{-c_i} B_i - (1 - 2^{-c_i})/e_i` from the total; group j takes the
    rest when :math:`B_j \ge F_j`.  When the order by ``e`` is the chain's, j = 1 is the
    single-UAV closed form; otherwise a later j can be better (a weak group that hears less
    of the other UAVs).
    """
    m = e.shape[-1]
    grow = np.exp2(c)
    inv_e = np.where(real, 1.0 / np.where(real, e, 1.0), 0.0)
    forward = np.zeros((*e.shape[:-1], m + 1))
    for i in range(m):
        forward[..., i + 1] = grow[:, i] * forward[..., i] + (grow[:, i] - 1.0) * inv_e[..., i]
    backward = np.empty_like(forward)
    backward[..., m] = total_w
    for i in range(m - 1, -1, -1):
        backward[..., i] = (
            backward[..., i + 1] / grow[:, i] - (1.0 - 1.0 / grow[:, i]) * inv_e[..., i]
        )
    best = np.where(real.any(axis=-1), -np.inf, 0.0) * np.ones(e.shape[:-1])
    power = np.zeros(e.shape)
    total_c = c.sum(axis=-1)
    for j in range(m):
        ok = (backward[..., j + 1] >= forward[..., j + 1] * (1.0 - 1e-12)) & real[:, j]
        with np.errstate(invalid="ignore", divide="ignore"):
            rate = np.log2(
                (1.0 + e[..., j] * backward[..., j + 1]) / (1.0 + e[..., j] * forward[..., j])
            )
        value = np.where(ok, total_c - c[:, j] + rate, -np.inf)
        take = value > best
        if not take.any():
            continue
        level = np.concatenate([forward[..., : j + 1], backward[..., j + 1 :]], axis=-1)
        power[take] = np.diff(level, axis=-1)[take]
        best = np.where(take, value, best)
    return best, power, forward[..., m]


def _meets(
    b: FloatArray,
    h: FloatArray,
    present: BoolArray,
    assoc: IntArray,
    rates: FloatArray,
    budgets: FloatArray,
    p: FloatArray,
) -> BoolArray:
    """Slots where ``p`` (N, G) meets every minimum rate and budget."""
    fits = np.all(_loads(p, assoc, len(budgets)) <= budgets, axis=-1) & np.all(p >= 0.0, axis=-1)
    return np.asarray(fits & np.all(_rates(b, h, present, p) >= rates, axis=-1))


def _accept(
    b: FloatArray,
    h: FloatArray,
    present: BoolArray,
    assoc: IntArray,
    rates: FloatArray,
    budgets: FloatArray,
    p0: FloatArray,
    p1: FloatArray,
    total0: FloatArray,
    active: BoolArray,
) -> tuple[FloatArray, FloatArray]:
    """Per slot the longest step towards ``p1`` (halving) that meets every rate and budget
    and does not lower the true total; ``p0`` where none does.  Returns the points and gains."""
    out = p0.copy()
    gained = np.zeros(len(p0))
    pending = active.copy()
    for i in range(_BACKTRACKS + 1):
        trial = p0 + 0.5**i * (p1 - p0)
        ok = _meets(b, h, present, assoc, rates, budgets, trial)
        value = _rates(b, h, present, trial).sum(axis=-1)
        take = pending & ok & (value >= total0)
        out[take] = trial[take]
        gained[take] = value[take] - total0[take]
        pending &= ~take
        if not pending.any():
            break
    return out, gained


def _sca_step(
    b: FloatArray,
    h: FloatArray,
    present: BoolArray,
    assoc: IntArray,
    target: FloatArray,
    budgets: FloatArray,
    p0: FloatArray,
    active: BoolArray,
) -> FloatArray | None:
    """One convex programme over every active slot (module docstring); None if it fails."""
    rows_s, rows_g = np.nonzero(present & active[:, None])
    m = len(rows_s)
    if m == 0:
        return None
    n_users = h.shape[-1]
    n_groups = present.shape[1]
    var = np.full(present.shape, -1)
    var[rows_s, rows_g] = np.arange(m)
    # Powers in units of their server's budget: x = p / P_k.
    scale = budgets[assoc[rows_s, rows_g]]
    n_x = 2 * m + m * n_users  # x (m), r (m), t (m U)
    r0, t0 = m, 2 * m
    b_rows = b[rows_s, rows_g]  # (m, U, G): coefficients over the slot's groups
    cols_of = var[rows_s]  # (m, G): variable of each group of the row's slot, -1 absent
    col_scale = np.where(cols_of >= 0, scale[np.maximum(cols_of, 0)], 0.0)
    d0 = 1.0 + np.einsum("muj,mj->mu", b_rows, p0[rows_s])
    e_rows = b_rows.copy()
    e_rows[np.arange(m), :, rows_g] += h[rows_s, rows_g]
    e_coef = e_rows * col_scale[:, None, :]  # per x variable
    lin_coef = b_rows * col_scale[:, None, :] / d0[..., None]

    rows: list[Any] = []
    cols: list[Any] = []
    vals: list[Any] = []
    rhs: list[Any] = []
    cones: list[Any] = []
    offset = 0

    def add(r: Any, c: Any, v: Any) -> None:
        rows.append(np.asarray(r) + offset)
        cols.append(np.asarray(c))
        vals.append(np.asarray(v, dtype=np.float64))

    # r_g ln2 - t_u + lin . x <= -ln D_u(p0) + b.p0 / D_u(p0)   (nonnegative cone)
    mu = m * n_users
    user_row = np.arange(mu)
    row_of = np.repeat(np.arange(m), n_users)
    add(user_row, r0 + row_of, np.full(mu, _LN2))
    add(user_row, t0 + user_row, -np.ones(mu))
    jj = np.broadcast_to(np.arange(n_groups), (m, n_users, n_groups))
    has = (cols_of[:, None, :] >= 0) & (lin_coef != 0.0)
    rr = np.broadcast_to(user_row.reshape(m, n_users)[..., None], has.shape)
    add(rr[has], cols_of[np.arange(m)[:, None, None], jj][has], lin_coef[has])
    rhs.append((-np.log(d0) + (d0 - 1.0) / d0).ravel())
    # -r_g <= -c_g
    add(mu + np.arange(m), r0 + np.arange(m), -np.ones(m))
    rhs.append(-target[rows_s, rows_g])
    # -x <= 0
    add(mu + m + np.arange(m), np.arange(m), -np.ones(m))
    rhs.append(np.zeros(m))
    # budgets: sum of x over a UAV's groups of the slot <= 1 (in watts: scaled back)
    uav_slot = assoc[rows_s, rows_g] + len(budgets) * rows_s
    keys, which = np.unique(uav_slot, return_inverse=True)
    add(mu + 2 * m + which, np.arange(m), np.ones(m))
    rhs.append(np.ones(len(keys)))
    n_lin = mu + 2 * m + len(keys)
    cones.append(clarabel.NonnegativeConeT(n_lin))
    offset = n_lin
    # (t_u, 1, E_u(x)) in the exponential cone: s = b - A x.
    base = 3 * user_row
    add(base, t0 + user_row, -np.ones(mu))
    hase = (cols_of[:, None, :] >= 0) & (e_coef != 0.0)
    re = np.broadcast_to((base + 2).reshape(m, n_users)[..., None], hase.shape)
    add(re[hase], cols_of[np.arange(m)[:, None, None], jj][hase], -e_coef[hase])
    exp_b = np.zeros(3 * mu)
    exp_b[1::3] = 1.0
    exp_b[2::3] = 1.0
    rhs.append(exp_b)
    cones.extend([_EXP] * mu)
    n_rows = n_lin + 3 * mu

    # Assembled as the trajectory step's programme is (no scipy: it costs a second to load).
    a = _stack_csc(
        [Triplets(np.concatenate(rows), np.concatenate(cols), np.concatenate(vals), n_rows)], n_x
    )
    q = np.zeros(n_x)
    q[r0 : r0 + m] = -1.0
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.max_iter = 100
    try:
        solution = _new_solver(
            _diagonal_csc(np.zeros(n_x)), q, a, np.concatenate(rhs), cones, settings
        ).solve()
    except Exception:  # Clarabel raises plain exceptions on bad data
        return None
    usable = (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)
    x = np.asarray(solution.x)
    if solution.status not in usable or not np.all(np.isfinite(x)):
        return None
    out = p0.copy()
    out[rows_s, rows_g] = np.maximum(x[:m], 0.0) * scale
    return out
