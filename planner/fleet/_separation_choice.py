r"""The separation layer of a fleet slot decision (issue 25): the least distance of two
constant-speed chords in closed form, and the joint choice of separated candidates
(:func:`planner.fleet.online.decide_fleet` builds the candidates)."""

from __future__ import annotations

import itertools

import numpy as np

from planner.errors import SeparationInfeasible
from planner.fleet.session import FleetSessionConfig
from planner.model import FloatArray

#: Partial combinations the joint choice carries from one UAV to the next (exact below).
MAX_PARTIAL = 1 << 16


def chord_min_distance_m(
    a0: FloatArray, a1: FloatArray, b0: FloatArray, b1: FloatArray
) -> FloatArray:
    r"""The least distance over a slot between two constant-speed chords ``a0 -> a1`` and
    ``b0 -> b1`` (arrays ``(..., 2)``, broadcast): the relative position
    :math:`r(t) = r_0 + t v`, :math:`t \in [0, 1]`, is linear, so the minimum is at
    :math:`t^* = \mathrm{clip}(-r_0 \cdot v / \lVert v \rVert^2, 0, 1)`."""
    r0 = np.asarray(a0, dtype=np.float64) - b0
    v = (np.asarray(a1, dtype=np.float64) - a0) - (np.asarray(b1, dtype=np.float64) - b0)
    vv = np.einsum("...i,...i->...", v, v)
    t = np.clip(-np.einsum("...i,...i->...", r0, v) / np.where(vv > 0.0, vv, 1.0), 0.0, 1.0)
    closest = r0 + t[..., None] * v
    return np.asarray(np.hypot(closest[..., 0], closest[..., 1]))


def pair_distances(
    previous_m: FloatArray, points_m: FloatArray, ends_m: FloatArray | None
) -> FloatArray:
    """``(K, K)``: least distance of every pair along the slot's chords (and, with
    ``ends_m``, along the next slot's chords to the ends); the diagonal is inf."""
    a0, a1 = previous_m[:, None], points_m[:, None]
    dist = chord_min_distance_m(a0, a1, previous_m[None], points_m[None])
    if ends_m is not None:
        dist = np.minimum(
            dist, chord_min_distance_m(a1, ends_m[:, None], points_m[None], ends_m[None])
        )
    np.fill_diagonal(dist, np.inf)
    return dist


def apart(
    config: FleetSessionConfig, slot: int, i: int, j: int, gap_m: float
) -> SeparationInfeasible:
    a, b = config.names[min(i, j)], config.names[max(i, j)]
    return SeparationInfeasible(
        slots=[],
        max_common_min_rate_bps_hz=0.0,
        detail=(
            f"slot {slot}: no reachable breaking points keep UAVs {a!r} and {b!r} "
            f"{config.min_separation_m:g} m apart (closest {gap_m:.6g} m)"
        ),
    )


def joint_choice(
    config: FleetSessionConfig,
    slot: int,
    previous_m: FloatArray,
    ends_m: FloatArray | None,
    cands: list[tuple[FloatArray, FloatArray]],
) -> list[int]:
    """The separated combination of candidates with the largest total value (ties: the
    earlier candidates, the UAVs' own points first), by pairwise separation tables."""
    d = config.min_separation_m
    k_uavs = len(cands)
    ok: dict[tuple[int, int], np.ndarray] = {}
    for i, j in itertools.combinations(range(k_uavs), 2):
        pi, pj = cands[i][0], cands[j][0]
        dist = chord_min_distance_m(
            previous_m[i][None, None], pi[:, None], previous_m[j][None, None], pj[None]
        )
        if ends_m is not None:
            dist = np.minimum(
                dist, chord_min_distance_m(pi[:, None], ends_m[i], pj[None], ends_m[j])
            )
        ok[(i, j)] = dist >= d
    values = [v for _, v in cands]
    # Combinations grown one UAV at a time, only the separated ones kept: exact while there
    # are at most MAX_PARTIAL of them (always for 3 UAVs of MAX_CANDIDATES), else the best
    # MAX_PARTIAL partial ones go on (said in the docs).
    combos = np.arange(len(values[0]))[:, None]
    total = values[0]
    for k in range(1, k_uavs):
        feasible = np.ones((len(combos), len(values[k])), dtype=bool)
        for i in range(k):
            feasible &= ok[(i, k)][combos[:, i]]
        rows, cols = np.nonzero(feasible)
        total = total[rows] + values[k][cols]
        combos = np.column_stack([combos[rows], cols])
        if len(combos) > MAX_PARTIAL:
            keep = np.sort(np.argsort(-total, kind="stable")[:MAX_PARTIAL])
            combos, total = combos[keep], total[keep]
    best_pick = [int(c) for c in combos[int(np.argmax(total))]] if len(combos) else None
    if best_pick is None:
        own = np.stack([c[0][0] for c in cands])
        dist = pair_distances(previous_m, own, ends_m)
        a, b = np.unravel_index(int(np.argmin(dist)), dist.shape)
        raise apart(config, slot, int(a), int(b), float(dist[a, b]))
    return best_pick
