r"""The exact per-slot power allocation, in closed form.

For a fixed breaking point the slot problem (eq. ``optmiationproblempowermain``
restricted to one slot) is

.. math:: \max_{p \ge 0} \sum_g C_g \quad \text{s.t.}\quad C_g \ge c_g,\;
          \sum_g p_g \le P_{\max}.

Sort the groups by normalised gain, strongest first
(:math:`a_{(1)} \ge a_{(2)} \ge \dots`), and write :math:`S_k` for the power of
the ``k`` strongest groups.  Group ``(k)`` hears only the stronger groups, so
:math:`C_{(k)} = \log_2\frac{1 + a_{(k)} S_k}{1 + a_{(k)} S_{k-1}}` and the sum
telescopes into :math:`\log_2(1 + a_{(G)} S_G) + \sum_{k<G}\log_2
\frac{1 + a_{(k)} S_k}{1 + a_{(k+1)} S_k}`, every term increasing in its
:math:`S_k`.  Hence the optimum uses full power, gives every group but the
strongest exactly its minimum rate and the strongest the rest:

.. math:: S_G = P_{\max},\qquad
          S_{k-1} = 2^{-c_{(k)}} S_k - \frac{1 - 2^{-c_{(k)}}}{a_{(k)}},

feasible iff the recursion leaves the strongest group
:math:`p_{(1)} = S_1 \ge (2^{c_{(1)}} - 1)/a_{(1)}`.  This is the result of
J. Zhu, J. Wang, Y. Huang, S. He, X. You, L. Yang, "On optimal power
allocation for downlink non-orthogonal multiple access systems", IEEE JSAC
35(12), 2017, applied to multicast groups represented by their worst user.

The value :math:`V(a) = \sum_{k \ge 2} c_{(k)} + \log_2(1 + a_{(1)} S_1)` is
continuous across ties of the order and non-decreasing in every gain, which
is what makes the bounds in :mod:`planner.search` valid.  On an exact tie the
sort is stable (lower group index counts as stronger), the SIC order of
:func:`planner.model.interference`, so the true rates (computed by
:func:`planner.model.rates_bps_hz`) are exactly the ones assumed here and a bound
built on :math:`V` covers ties too.

Groups with no user (gain 0) get no power, no rate and no requirement.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from planner import _jit
from planner._slot_kernels import scorer_parts
from planner.model import BoolArray, FloatArray, IntArray

#: Extra rate (bit/s/Hz) the closed form gives to each group held at its
#: minimum, so that rounding never reports a rate a hair below the minimum.
QOS_MARGIN_BPS_HZ = 1e-10


@dataclass(frozen=True)
class PowerAllocation:
    """Closed-form allocation for a batch of slots (leading axes ``...``)."""

    power_w: FloatArray  # (..., G), 0 where infeasible
    feasible: BoolArray  # (...)
    value_bps_hz: FloatArray  # (...), -inf where infeasible


def _sorted(gains: FloatArray, min_rate: FloatArray) -> tuple[FloatArray, FloatArray, IntArray]:
    """Gains and requirements sorted strongest first; also the sorting indices."""
    order = np.argsort(-gains, axis=-1, kind="stable")
    if gains.ndim == 2 and min_rate.shape == gains.shape[-1:]:
        # A trajectory's slots with one rate per group, the common case: the same gathers
        # as take_along_axis's, without its index set-up (numpy calls dominate at this size).
        a = gains[_row_index(len(gains)), order]
        c = min_rate[order]
    else:
        a = np.take_along_axis(gains, order, axis=-1)
        c = np.take_along_axis(np.broadcast_to(min_rate, gains.shape), order, axis=-1)
    # An empty group (gain 0) has nobody to serve: no requirement.
    c = np.where(a > 0.0, c, 0.0)
    return a, c, order


@functools.lru_cache(maxsize=64)
def _row_index(rows: int) -> IntArray:
    """``arange(rows)[:, None]``, the row index of a gather along the last axis (read-only)."""
    index = np.arange(rows)[:, None]
    index.setflags(write=False)
    return index


def _put_sorted(sorted_values: FloatArray, order: IntArray) -> FloatArray:
    """``sorted_values`` put back in group order: ``np.put_along_axis(out, order, ...)``."""
    out = np.empty_like(sorted_values)
    if sorted_values.ndim == 2:
        out[_row_index(len(out)), order] = sorted_values
    else:
        np.put_along_axis(out, order, sorted_values, axis=-1)
    return out


def _safe_inverse(a: FloatArray) -> FloatArray:
    """``1/a`` where ``a > 0``, else 0 (an empty group)."""
    return np.reciprocal(a, out=np.zeros_like(a), where=a > 0.0)


def optimal_power(
    gains: FloatArray, min_rate_bps_hz: FloatArray, max_power_w: float
) -> PowerAllocation:
    """Closed-form optimal power of every slot in a batch.

    Parameters
    ----------
    gains : (..., G) normalised gains (:func:`planner.model.normalised_gains`).
    min_rate_bps_hz : (G,) or (..., G) minimum rates.
    max_power_w : total power budget per slot.
    """
    a, c, order = _sorted(gains, np.asarray(min_rate_bps_hz, dtype=np.float64))
    c = np.where(c > 0.0, c + QOS_MARGIN_BPS_HZ, 0.0)
    inv_a = _safe_inverse(a)
    n_groups = a.shape[-1]
    shrink = 2.0 ** (-c)
    cumulative = np.empty_like(a)  # cumulative[..., k] = S_{k+1}
    cumulative[..., n_groups - 1] = max_power_w
    for k in range(n_groups - 1, 0, -1):
        cumulative[..., k - 1] = (
            shrink[..., k] * cumulative[..., k] - (1.0 - shrink[..., k]) * inv_a[..., k]
        )
    strongest_needs = (2.0 ** c[..., 0] - 1.0) * inv_a[..., 0]
    feasible = (cumulative[..., 0] >= strongest_needs) & (cumulative[..., 0] >= 0.0)
    # np.diff(cumulative, prepend=0.0), whose first difference is cumulative[..., 0] - 0.0
    sorted_power = np.empty_like(cumulative)
    sorted_power[..., 0] = cumulative[..., 0]
    np.subtract(cumulative[..., 1:], cumulative[..., :-1], out=sorted_power[..., 1:])
    sorted_power = np.where(a > 0.0, np.maximum(sorted_power, 0.0), 0.0)
    # Telescoping differences can round a hair above the budget; take it from the strongest.
    excess = np.maximum(sorted_power.sum(axis=-1) - max_power_w, 0.0)
    sorted_power[..., 0] = np.maximum(sorted_power[..., 0] - excess, 0.0)
    power = np.where(feasible[..., None], _put_sorted(sorted_power, order), 0.0)
    with np.errstate(invalid="ignore"):
        value = c[..., 1:].sum(axis=-1) + np.log2(
            1.0 + a[..., 0] * np.maximum(cumulative[..., 0], 0.0)
        )
    value = np.where(feasible, value, -np.inf)
    return PowerAllocation(power_w=power, feasible=feasible, value_bps_hz=value)


def point_power(
    gains: FloatArray, min_rate_bps_hz: FloatArray, max_power_w: float
) -> tuple[FloatArray, bool]:
    """:func:`optimal_power` of one point's gains ``(G,)``: ``(power_w, feasible)``, the same
    power to the bit (tested) in plain floats (an online decision's last step; numpy calls on
    a handful of groups cost more than the arithmetic).  The powers of 2 and the sum stay
    numpy's, as there; more than :data:`NETWORK_GROUPS` groups take :func:`optimal_power`.
    """
    gains = np.asarray(gains, dtype=np.float64)
    n_groups = len(gains)
    if gains.ndim != 1 or not 1 <= n_groups <= NETWORK_GROUPS:
        allocation = optimal_power(gains, min_rate_bps_hz, max_power_w)
        return allocation.power_w, bool(allocation.feasible)
    order = np.argsort(-gains, kind="stable")
    a_arr = gains[order]
    rates = np.broadcast_to(np.asarray(min_rate_bps_hz, dtype=np.float64), gains.shape)[order]
    c_arr = np.where(a_arr > 0.0, rates, 0.0)
    c_arr = np.where(c_arr > 0.0, c_arr + QOS_MARGIN_BPS_HZ, 0.0)
    a: list[float] = a_arr.tolist()
    shrink: list[float] = (2.0 ** (-c_arr)).tolist()
    inv_a = [1.0 / x if x > 0.0 else 0.0 for x in a]
    budget = float(max_power_w)
    cumulative = [0.0] * n_groups
    cumulative[-1] = budget
    for k in range(n_groups - 1, 0, -1):
        cumulative[k - 1] = shrink[k] * cumulative[k] - (1.0 - shrink[k]) * inv_a[k]
    strongest_needs = float(2.0 ** c_arr[0] - 1.0) * inv_a[0]
    feasible = cumulative[0] >= strongest_needs and cumulative[0] >= 0.0
    if not feasible:
        return np.zeros(n_groups), False
    steps = [cumulative[0] - 0.0] + [cumulative[k] - cumulative[k - 1] for k in range(1, n_groups)]
    kept = [_at_least_zero(x) if g > 0.0 else 0.0 for x, g in zip(steps, a, strict=True)]
    excess = _at_least_zero(float(np.sum(np.array(kept))) - budget)
    kept[0] = _at_least_zero(kept[0] - excess)
    power = np.empty(n_groups)
    power[order] = kept
    return power, True


def _at_least_zero(x: float) -> float:
    """``np.maximum(x, 0.0)`` of a float: ``x`` when ``x >= 0`` (a signed zero too) or NaN."""
    return x if x >= 0.0 or math.isnan(x) else 0.0


def slot_value(gains: FloatArray, min_rate_bps_hz: FloatArray, max_power_w: float) -> FloatArray:
    """Optimal sum rate of each slot (``-inf`` where the minimum rates cannot be met)."""
    return slot_scorer(min_rate_bps_hz, max_power_w)(gains)


def slot_scorer(
    min_rate_bps_hz: FloatArray, max_power_w: float
) -> Callable[[FloatArray], FloatArray]:
    """``gains (..., G) -> optimal sum rate (...)``: :func:`optimal_power`'s value only.

    This is the hot path of the searches: the constants are prepared once and
    each call keeps numpy calls few.
    """
    rates = np.asarray(min_rate_bps_hz, dtype=np.float64)
    budget = float(max_power_w)
    if rates.ndim == 1 and np.all(rates == rates[0]):
        # Equal requirements need no permutation along with the gains.
        rate = float(rates[0]) + QOS_MARGIN_BPS_HZ if rates[0] > 0.0 else 0.0
        keep, grow = 2.0 ** (-rate), 2.0**rate - 1.0
        constants = np.array([1.0, rate, keep, grow, budget, QOS_MARGIN_BPS_HZ])

        def uniform(gains: FloatArray) -> FloatArray:
            if _jit.enabled() and gains.ndim and gains.shape[-1]:
                return compiled_uniform(gains, constants)
            a = np.sort(gains, axis=-1)[..., ::-1]
            if a.size and a[..., -1].min() > 0.0:
                return every_group_present(a)
            inv_a = np.reciprocal(a, out=np.zeros_like(a), where=a > 0.0)
            # An empty group (gain 0, inverse 0) keeps the power and needs none.
            shrink = np.where(a > 0.0, keep, 1.0)
            total = np.full(a.shape[:-1], budget)
            for k in range(a.shape[-1] - 1, 0, -1):
                total = shrink[..., k] * (total + inv_a[..., k]) - inv_a[..., k]
            feasible = (total >= grow * inv_a[..., 0]) & (total >= 0.0)
            served = (a[..., 1:] > 0.0).sum(axis=-1) * rate
            value = served + np.log2(1.0 + a[..., 0] * np.maximum(total, 0.0))
            return np.where(feasible, value, -np.inf)

        def every_group_present(a: FloatArray) -> FloatArray:
            inv_a = 1.0 / a
            total = np.full(a.shape[:-1], budget)
            for k in range(a.shape[-1] - 1, 0, -1):
                total += inv_a[..., k]
                total *= keep
                total -= inv_a[..., k]
            value = np.log2(1.0 + a[..., 0] * np.maximum(total, 0.0))
            value += rate * (a.shape[-1] - 1)
            return np.where((total < grow * inv_a[..., 0]) | (total < 0.0), -np.inf, value)

        return uniform

    def general(gains: FloatArray) -> FloatArray:
        a, c, _ = _sorted(gains, rates)
        c = np.where(c > 0.0, c + QOS_MARGIN_BPS_HZ, 0.0)
        inv_a = _safe_inverse(a)
        shrink = np.exp2(-c)
        total = np.full(a.shape[:-1], budget)
        for k in range(a.shape[-1] - 1, 0, -1):
            total = shrink[..., k] * (total + inv_a[..., k]) - inv_a[..., k]
        feasible = (total >= (np.exp2(c[..., 0]) - 1.0) * inv_a[..., 0]) & (total >= 0.0)
        value = c[..., 1:].sum(axis=-1) + np.log2(1.0 + a[..., 0] * np.maximum(total, 0.0))
        return np.where(feasible, value, -np.inf)

    return general


def compiled_uniform(gains: FloatArray, constants: FloatArray) -> FloatArray:
    """:func:`slot_scorer`'s equal-rate values by :func:`planner._slot_kernels.scorer_parts`
    and numpy's ``log2``: the twin's values to the bit (tested)."""
    flat = np.ascontiguousarray(gains, dtype=np.float64).reshape(-1, gains.shape[-1])
    if not flat.flags.writeable:  # numba compiles a read-only array separately
        flat = flat.copy()
    arg, base, feasible = scorer_parts(flat, constants)
    values = np.log2(arg)
    values += base
    values[~feasible] = -np.inf
    return values.reshape(gains.shape[:-1])


def slot_scorer_columns(
    min_rate_bps_hz: FloatArray, max_power_w: float
) -> Callable[[FloatArray], FloatArray]:
    """:func:`slot_scorer` for gains laid out ``(G, P)``, one column per point.

    The layout of :mod:`planner.online.slot_search`: numpy reduces and sorts along a
    short last axis many times slower than it combines whole rows, so here the
    groups are sorted by a network of row-wise maxima and minima.  With equal
    minimum rates the arithmetic is the row layout's, in the same order (the
    same values to the last bit); otherwise the gains are handed to
    :func:`slot_scorer` transposed.  The result is a :class:`ColumnScorer`, whose
    constants the compiled searches of :mod:`planner._slot_kernels` read.
    """
    return ColumnScorer(min_rate_bps_hz, max_power_w)


class ColumnScorer:
    """The callable of :func:`slot_scorer_columns`, with its constants for compiled kernels.

    ``uniform``: every minimum rate equal, ``rate`` (with :data:`QOS_MARGIN_BPS_HZ`, 0 when
    none), ``keep`` :math:`= 2^{-c}` and ``grow`` :math:`= 2^c - 1`; ``rates`` and
    ``budget_w`` as given (``rates`` a writable contiguous float64 copy).
    """

    def __init__(self, min_rate_bps_hz: FloatArray, max_power_w: float) -> None:
        # A writable copy: numba compiles a read-only array (np.frombuffer's) separately.
        rates = np.array(min_rate_bps_hz, dtype=np.float64)
        self.rates = rates
        self.budget_w = float(max_power_w)
        self.uniform = bool(rates.ndim == 1 and len(rates) and np.all(rates == rates[0]))
        self.rate = float(rates[0]) + QOS_MARGIN_BPS_HZ if self.uniform and rates[0] > 0.0 else 0.0
        self.keep, self.grow = 2.0 ** (-self.rate), 2.0**self.rate - 1.0
        self._score = _columns(rates, self.budget_w)

    def __call__(self, gains: FloatArray) -> FloatArray:
        return self._score(gains)


def _columns(rates: FloatArray, budget: float) -> Callable[[FloatArray], FloatArray]:
    """The numpy body of :class:`ColumnScorer`."""
    by_rows = slot_scorer(rates, budget)
    if not (rates.ndim == 1 and len(rates) and np.all(rates == rates[0])):
        return lambda gains: by_rows(gains.T)
    rate = float(rates[0]) + QOS_MARGIN_BPS_HZ if rates[0] > 0.0 else 0.0
    keep, grow = 2.0 ** (-rate), 2.0**rate - 1.0

    def columns(gains: FloatArray) -> FloatArray:
        a = _sorted_rows_descending(gains)
        if a[-1].size and a[-1].min() > 0.0:
            inv_a = [1.0 / row for row in a]
            total = np.full(a[0].shape, budget)
            for k in range(len(a) - 1, 0, -1):
                total += inv_a[k]
                total *= keep
                total -= inv_a[k]
            value = np.log2(1.0 + a[0] * np.maximum(total, 0.0))
            value += rate * (len(a) - 1)
            # grow / a >= 0, so this also rejects total < 0 (the row layout's second test).
            return np.where(total < grow * inv_a[0], -np.inf, value)
        # Some group is empty somewhere: the row layout's general case, row by row.
        return by_rows(np.stack(a, axis=-1))

    return columns


#: Most groups sorted by the network of :func:`_sorted_rows_descending` (more: ``np.sort``).
NETWORK_GROUPS = 8


def _sorted_rows_descending(gains: FloatArray) -> list[FloatArray]:
    """The rows of ``gains (G, P)`` sorted column-wise, largest first (odd-even transposition)."""
    if len(gains) > NETWORK_GROUPS:
        return list(np.sort(gains, axis=0)[::-1])
    rows = list(gains)
    for r in range(len(rows)):
        for i in range(r % 2, len(rows) - 1, 2):
            rows[i], rows[i + 1] = (
                np.maximum(rows[i], rows[i + 1]),
                np.minimum(rows[i], rows[i + 1]),
            )
    return rows


def min_total_power(gains: FloatArray, min_rate_bps_hz: FloatArray) -> FloatArray:
    r"""Least total power that meets every minimum rate, shape ``(...)``.

    Strongest first: :math:`S_k = 2^{c_{(k)}} S_{k-1} + (2^{c_{(k)}} - 1)/a_{(k)}`.
    Non-increasing in every gain; ``inf`` where a group with a requirement has
    gain 0 (cannot happen for present groups).
    """
    a, c, _ = _sorted(gains, np.asarray(min_rate_bps_hz, dtype=np.float64))
    grow = 2.0**c
    total = np.zeros(a.shape[:-1])
    for k in range(a.shape[-1]):
        total = grow[..., k] * total + (grow[..., k] - 1.0) * _safe_inverse(a[..., k])
    return total


def groups_short_of_power(
    gains: FloatArray, min_rate_bps_hz: FloatArray, max_power_w: float
) -> BoolArray:
    """Groups (``(..., G)`` mask) left below their minimum when power is given strongest first.

    Used to name the groups in an infeasibility report: serving groups in SIC
    order with their minimum power, these are the ones the budget no longer covers.
    """
    a, c, order = _sorted(gains, np.asarray(min_rate_bps_hz, dtype=np.float64))
    grow = 2.0**c
    total = np.zeros(a.shape[:-1])
    short_sorted = np.zeros(a.shape, dtype=bool)
    for k in range(a.shape[-1]):
        total = grow[..., k] * total + (grow[..., k] - 1.0) * _safe_inverse(a[..., k])
        short_sorted[..., k] = (total > max_power_w) & (c[..., k] > 0.0)
    short = np.empty_like(short_sorted)
    np.put_along_axis(short, order, short_sorted, axis=-1)
    return short


def max_common_rate(gains: FloatArray, max_power_w: float, iterations: int = 60) -> FloatArray:
    """Largest rate ``c`` that every present group can get at once, shape ``(...)``.

    Bisection on ``c`` of :func:`min_total_power` (monotone in ``c``).
    """
    present = gains > 0.0
    lo = np.zeros(gains.shape[:-1])
    # An upper end: the strongest group alone with all the power.
    hi = np.log2(1.0 + max_power_w * gains.max(axis=-1, initial=0.0)) + 1.0
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        rates = np.where(present, mid[..., None], 0.0)
        ok = min_total_power(gains, rates) <= max_power_w
        lo = np.where(ok, mid, lo)
        hi = np.where(ok, hi, mid)
    return lo
