r"""Issue 25: every UAV's power over its own groups, for fixed paths and association.

Orthogonal bands: UAV k's slot problem is today's over k's groups only, so its exact
closed form (:func:`planner.power.optimal_power`, eq. ``optmiationproblempowermain`` per
slot) applies as is, the other groups' gains set to 0 (no power, no requirement: the
recursion passes over them unchanged, so the powers are those of k's sub-problem).

Shared band: :func:`planner.fleet._shared_sca.shared_power` (the SCA of fleet-asm) when it
is there; until then :func:`full_power_shared`, a feasible allocation that is exact about
its own rates: every UAV that serves a present group transmits at full power (as the
closed form does), so the interference each user hears, :math:`\sum_{l\ne k} P_{\max,l}
h_{lu}`, is known before the powers are; it divides the user's gain,
:math:`h'_u = h_{ku} / (1 + \sum_{l \ne k} P_l h_{lu})`, and the closed-form recursion
along k's SIC order (by the gains without interference, as the model's :math:`O_g^k`) with
the least :math:`h'` of each group gives every group but the first exactly its minimum.
Not optimal (a UAV could lower its power to help the others' users); never wrong.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

import numpy as np

from planner.evaluation import trajectory_gains
from planner.fleet.evaluate import shared_rates, user_gains
from planner.model import BoolArray, FloatArray, IntArray
from planner.power import QOS_MARGIN_BPS_HZ, optimal_power

if TYPE_CHECKING:
    from planner.fleet.problem import FleetProblem


def orthogonal_power(
    fp: FleetProblem, q_m: FloatArray, assoc: IntArray
) -> tuple[FloatArray, BoolArray]:
    """``(power_w (K, N, G), feasible (N,))`` with orthogonal bands (module docstring)."""
    power = np.zeros((fp.n_uavs, *assoc.shape))
    feasible = np.ones(assoc.shape[0], dtype=bool)
    for k, problem in enumerate(fp.uavs):
        served = assoc == k
        if not served.any():
            continue
        gains = np.where(served, trajectory_gains(problem, q_m[k]), 0.0)
        allocation = optimal_power(gains, problem.min_rate_bps_hz, problem.max_power_w)
        power[k] = allocation.power_w
        feasible &= allocation.feasible
    return power, feasible


def _ordered_recursion(
    order_gain: FloatArray, eff_gain: FloatArray, min_rate: FloatArray, budget_w: float
) -> tuple[FloatArray, BoolArray]:
    """The closed-form recursion of :mod:`planner.power` along the order of ``order_gain``
    (strongest first) with the gains ``eff_gain`` in the rates; shapes ``(N, G)``.

    Group (j) hears the groups before it: :math:`C_{(j)} = \\log_2 \\frac{1 + a'_{(j)} S_j}
    {1 + a'_{(j)} S_{j-1}}`; all but the first get their minimum, the first the rest."""
    order = np.argsort(-order_gain, axis=-1, kind="stable")
    a = np.take_along_axis(eff_gain, order, axis=-1)
    c = np.take_along_axis(np.broadcast_to(min_rate, eff_gain.shape), order, axis=-1)
    c = np.where(a > 0.0, c, 0.0)
    c = np.where(c > 0.0, c + QOS_MARGIN_BPS_HZ, 0.0)
    inv_a = np.reciprocal(a, out=np.zeros_like(a), where=a > 0.0)
    shrink = 2.0 ** (-c)
    n_groups = a.shape[-1]
    cumulative = np.empty_like(a)
    cumulative[..., -1] = budget_w
    for j in range(n_groups - 1, 0, -1):
        cumulative[..., j - 1] = (
            shrink[..., j] * cumulative[..., j] - (1.0 - shrink[..., j]) * (inv_a[..., j])
        )
    # the first group with users: the recursion passes over the empty ones unchanged
    feasible = (cumulative[..., 0] >= (2.0 ** c[..., 0] - 1.0) * inv_a[..., 0]) & (
        cumulative[..., 0] >= 0.0
    )
    sorted_power = np.diff(cumulative, axis=-1, prepend=0.0)
    sorted_power = np.where(a > 0.0, np.maximum(sorted_power, 0.0), 0.0)
    excess = np.maximum(sorted_power.sum(axis=-1) - budget_w, 0.0)
    sorted_power[..., 0] = np.maximum(sorted_power[..., 0] - excess, 0.0)
    power = np.empty_like(sorted_power)
    np.put_along_axis(power, order, sorted_power, axis=-1)
    return np.where(feasible[..., None], power, 0.0), feasible


def full_power_shared(
    fp: FleetProblem, q_m: FloatArray, assoc: IntArray
) -> tuple[FloatArray, BoolArray]:
    """``(power_w (K, N, G), feasible (N,))`` in the shared band, every active UAV at full
    power (module docstring)."""
    present = fp.uavs[0].present
    h = np.stack([user_gains(p, q_m[k]) for k, p in enumerate(fp.uavs)])  # (K, N, G, U)
    budgets = np.array([p.max_power_w for p in fp.uavs])
    active = np.stack([((assoc == k) & present).any(axis=-1) for k in range(fp.n_uavs)])  # (K, N)
    transmitted = np.where(active, budgets[:, None], 0.0)
    heard = np.einsum("kn,kngu->ngu", transmitted, h)
    power = np.zeros((fp.n_uavs, *assoc.shape))
    feasible = np.ones(assoc.shape[0], dtype=bool)
    for k, problem in enumerate(fp.uavs):
        served = (assoc == k) & present
        if not served.any():
            continue
        others = np.maximum(heard - transmitted[k][:, None, None] * h[k], 0.0)
        order_gain = np.where(served, h[k].min(axis=-1), 0.0)
        eff_gain = np.where(served, (h[k] / (1.0 + others)).min(axis=-1), 0.0)
        power[k], ok = _ordered_recursion(
            order_gain, eff_gain, problem.min_rate_bps_hz, problem.max_power_w
        )
        feasible &= ok | ~active[k]
    return power, feasible


def _shared_sca() -> Any:
    """fleet-asm's ``planner.fleet._shared_sca`` module, or None before it lands."""
    try:
        return importlib.import_module("planner.fleet._shared_sca")
    except ModuleNotFoundError:
        return None


def shared_power(
    fp: FleetProblem, q_m: FloatArray, assoc: IntArray
) -> tuple[FloatArray, BoolArray]:
    """``(power_w, feasible)`` in the shared band: the SCA when it is there (kept only where
    it is feasible and not below the full-power allocation's total), else full power."""
    power, feasible = full_power_shared(fp, q_m, assoc)
    module = _shared_sca()
    if module is None:
        return power, feasible
    h = np.stack([user_gains(p, q_m[k]) for k, p in enumerate(fp.uavs)])
    sca_power, sca_ok = module.shared_power(
        h,
        fp.uavs[0].present,
        assoc,
        fp.uavs[0].min_rate_bps_hz,
        np.array([p.max_power_w for p in fp.uavs]),
        power,
    )
    sca_power = np.asarray(sca_power, dtype=np.float64)
    sca_ok = np.asarray(sca_ok, dtype=bool)
    required = np.where(fp.uavs[0].present, fp.uavs[0].min_rate_bps_hz, 0.0)
    budgets = np.array([p.max_power_w for p in fp.uavs])[:, None]
    sca_ok &= np.all(sca_power >= 0.0, axis=(0, 2))
    sca_ok &= np.all(sca_power.sum(axis=-1) <= budgets * (1.0 + 1e-12), axis=0)
    sca_ok &= np.all(shared_rates(fp, q_m, assoc, sca_power) >= required - 1e-12, axis=-1)
    better = sca_ok & (
        shared_rates(fp, q_m, assoc, sca_power).sum(axis=-1)
        >= shared_rates(fp, q_m, assoc, power).sum(axis=-1)
    )
    take = better | (sca_ok & ~feasible)
    return np.where(take[None, :, None], sca_power, power), feasible | take


def fleet_power(fp: FleetProblem, q_m: FloatArray, assoc: IntArray) -> tuple[FloatArray, BoolArray]:
    """Every UAV's power ``(K, N, G)`` for paths ``q_m`` (K, N+1, 2) and association
    ``assoc`` (N, G), and whether each slot meets every minimum rate, in the fleet's bands."""
    assoc = np.asarray(assoc, dtype=np.intp)
    if fp.bands == "shared":
        return shared_power(fp, q_m, assoc)
    return orthogonal_power(fp, q_m, assoc)


__all__ = ["fleet_power", "full_power_shared", "orthogonal_power", "shared_power"]
