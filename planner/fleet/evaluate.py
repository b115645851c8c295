r"""Issue 25: a fleet's rates in both band modes, and the separation along the chords.

Orthogonal bands: UAV k's groups hear UAV k alone, so group g's rate is today's
single-UAV NOMA rate (eq. ``achievable multicast capacity``) among k's groups only.

Shared band: user u of group g served by UAV k also hears every other UAV l at its
total power :math:`P_l[n] = \sum_j p_{l,j}[n]` (normalised gains :math:`h = \hat h/\sigma^2`):

.. math:: \mathrm{SINR}_u = \frac{p_{k,g} h_{ku}}
          {h_{ku} \sum_{j \in O^k_g} p_{k,j} + \sum_{l \ne k} P_l h_{lu} + 1},
          \qquad C_g = \min_u \log_2(1 + \mathrm{SINR}_u),

with :math:`O^k_g` the groups of k of larger group gain (the least gain of their users
from k) than g, as today.  Separation: two UAVs fly constant-speed chords over a slot,
so their difference is linear in time and its least norm over the slot is closed form.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from planner.evaluation import trajectory_gains
from planner.model import FloatArray, IntArray, rates_bps_hz, sic_stronger

if TYPE_CHECKING:
    from planner.fleet.problem import FleetProblem
    from planner.problem import Problem


def user_gains(problem: Problem, breaking_points_m: FloatArray) -> FloatArray:
    """Normalised gains ``(N, G, U)`` of every (padded) user from one UAV along ``q[0..N]``.

    Per user, where :func:`planner.evaluation.trajectory_gains` keeps each group's least.
    """
    users = problem.users_m
    q = breaking_points_m[1:]
    dx = users[..., 0] - q[:, None, None, 0]
    dy = users[..., 1] - q[:, None, None, 1]
    sq_range = problem.altitude_m**2 + dx * dx + dy * dy
    return problem.channel_model.gains(problem.gamma0, problem.altitude_m, sq_range)


def orthogonal_rates(
    fp: FleetProblem, q_m: FloatArray, assoc: IntArray, power_w: FloatArray
) -> FloatArray:
    """``(N, G)`` rates with orthogonal bands: each UAV's NOMA among its own groups."""
    out = np.zeros(assoc.shape)
    for k, problem in enumerate(fp.uavs):
        served = assoc == k
        if not served.any():
            continue
        gains = np.where(served, trajectory_gains(problem, q_m[k]), 0.0)
        rates = rates_bps_hz(gains, np.where(served, power_w[k], 0.0))
        out = np.where(served, rates, out)
    return out


def shared_rates(
    fp: FleetProblem, q_m: FloatArray, assoc: IntArray, power_w: FloatArray
) -> FloatArray:
    """``(N, G)`` rates with one shared band (module docstring)."""
    present = fp.uavs[0].present
    h = np.stack([user_gains(p, q_m[k]) for k, p in enumerate(fp.uavs)])  # (K, N, G, U)
    power = np.stack([np.where(assoc == k, power_w[k], 0.0) for k in range(fp.n_uavs)])
    total = power.sum(axis=-1)  # (K, N)
    # interference from every UAV at the user: sum_l P_l h_lu, minus the server's own below
    all_heard = np.einsum("kn,kngu->ngu", total, h)
    n_idx = np.arange(assoc.shape[0])[:, None]
    g_idx = np.arange(assoc.shape[1])[None, :]
    h_own = h[assoc, n_idx, g_idx]  # (N, G, U): the gain from each group's server
    others = all_heard - total[assoc, n_idx][..., None] * h_own
    others = np.maximum(others, 0.0)
    group_gain = np.where(present, h_own.min(axis=-1), 0.0)  # (N, G)
    own_power = power[assoc, n_idx, g_idx]  # (N, G)
    same_uav = assoc[:, :, None] == assoc[:, None, :]  # (N, g, j)
    stronger = same_uav & sic_stronger(group_gain)  # planner.model's SIC order
    intra = np.einsum("ngj,nj->ng", stronger.astype(np.float64), own_power)
    sinr = own_power[..., None] * h_own / (h_own * intra[..., None] + others + 1.0)
    rates = np.log2(1.0 + sinr).min(axis=-1)
    return np.where(present, rates, 0.0)


def fleet_rates(
    fp: FleetProblem, q_m: FloatArray, assoc: IntArray, power_w: FloatArray
) -> FloatArray:
    """Every group's rate ``(N, G)`` from its server, in the fleet's band mode.

    Parameters
    ----------
    q_m : (K, N+1, 2) breaking points of every UAV.
    assoc : (N, G) the serving UAV's index.
    power_w : (K, N, G) powers (entries of groups a UAV does not serve are ignored).
    """
    assoc = np.asarray(assoc, dtype=np.intp)
    if fp.bands == "shared":
        return shared_rates(fp, q_m, assoc, power_w)
    return orthogonal_rates(fp, q_m, assoc, power_w)


def pair_min_distance_m(a0: FloatArray, a1: FloatArray, b0: FloatArray, b1: FloatArray) -> float:
    r"""Least distance between UAVs flying ``a0 -> a1`` and ``b0 -> b1`` at constant speed
    over the same interval: :math:`\min_{t\in[0,1]} \lVert r_0 + t v \rVert` with
    :math:`r_0 = a_0 - b_0`, :math:`v = (a_1 - a_0) - (b_1 - b_0)`."""
    r0 = np.asarray(a0, dtype=np.float64) - np.asarray(b0, dtype=np.float64)
    v = (np.asarray(a1, dtype=np.float64) - a0) - (np.asarray(b1, dtype=np.float64) - b0)
    vv = float(v @ v)
    t = 0.0 if vv == 0.0 else min(1.0, max(0.0, -float(r0 @ v) / vv))
    return float(np.linalg.norm(r0 + t * v))


def chord_min_distances(q_m: FloatArray) -> FloatArray:
    """``(K, K, N)``: the least distance of every pair of UAVs over every slot's chords
    (``inf`` on the diagonal)."""
    q = np.asarray(q_m, dtype=np.float64)
    start = q[:, :-1]  # (K, N, 2)
    step = np.diff(q, axis=1)
    r0 = start[:, None] - start[None, :]  # (K, K, N, 2)
    v = step[:, None] - step[None, :]
    vv = np.einsum("...i,...i->...", v, v)
    rv = np.einsum("...i,...i->...", r0, v)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(vv > 0.0, np.clip(-rv / vv, 0.0, 1.0), 0.0)
    closest = r0 + t[..., None] * v
    dist = np.sqrt(np.einsum("...i,...i->...", closest, closest))
    k = np.arange(q.shape[0])
    dist[k, k] = np.inf
    return np.asarray(dist, dtype=np.float64)


def sampled_min_distances(points_m: FloatArray) -> FloatArray:
    """``(K, K)``: the least distance of every pair over common time samples ``(K, M, 2)``
    (kinematics: the result's ``trajectory`` samples; ``inf`` on the diagonal)."""
    p = np.asarray(points_m, dtype=np.float64)
    diff = p[:, None] - p[None, :]
    dist = np.sqrt(np.einsum("...i,...i->...", diff, diff)).min(axis=-1)
    k = np.arange(p.shape[0])
    dist[k, k] = np.inf
    return np.asarray(dist)


def chord_samples(q_m: FloatArray, per_slot: int) -> FloatArray:
    """A UAV flying the constant-speed chords of ``q_m`` (N+1, 2), sampled as a kinematic
    trajectory is (``per_slot`` samples a slot, every breaking point a sample): (N m + 1, 2)."""
    q = np.asarray(q_m, dtype=np.float64)
    t = np.arange((len(q) - 1) * per_slot + 1, dtype=np.float64) / per_slot
    slot = np.arange(len(q), dtype=np.float64)
    return np.column_stack([np.interp(t, slot, q[:, 0]), np.interp(t, slot, q[:, 1])])


def mixed_min_distances(
    q_m: FloatArray, samples_m: list[FloatArray | None], per_slot: int
) -> FloatArray:
    """``(K, K)``: the least distance of every pair, on the chords in closed form when
    neither UAV has kinematics, else on the common samples (``samples_m[k]``: UAV k's
    sampled trajectory, None for chords, sampled then by :func:`chord_samples`)."""
    q = np.asarray(q_m, dtype=np.float64)
    dist = chord_min_distances(q).min(axis=-1)
    if all(s is None for s in samples_m):
        return np.asarray(dist)
    points = np.stack(
        [chord_samples(q[k], per_slot) if s is None else s for k, s in enumerate(samples_m)]
    )
    sampled = sampled_min_distances(points)
    kin = np.array([s is not None for s in samples_m])
    either = kin[:, None] | kin[None, :]
    return np.asarray(np.where(either, sampled, dist))


__all__ = [
    "chord_min_distances",
    "chord_samples",
    "fleet_rates",
    "mixed_min_distances",
    "orthogonal_rates",
    "pair_min_distance_m",
    "sampled_min_distances",
    "shared_rates",
    "user_gains",
]
