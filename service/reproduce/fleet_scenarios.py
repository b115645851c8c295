r"""The fleet scenarios of issue 25: a wide scenario and Wu–Zeng–Zhang's setting.

*Wide* (:func:`wide_request`): four clusters of users at the corners of a square
of side :data:`WIDE_SIDE_M` = 300 m, one multicast group of five users per
cluster, each uniform in a 50 m disk (the paper's scale).  UAV k flies the
paper's chord over cluster k (start ``c_k - (40, 0)``, end ``c_k + (40, 0)``,
T = 10 s, N = 6, H = 25 m, V_max = 10 m/s, P_max = 2 W), so a single UAV reaches
at most 100 m and serves the far clusters from 300–424 m away.  The minimum rate
is low (:data:`WIDE_MIN_RATE_BPS_HZ`) so that one UAV stays feasible.

*Wu–Zeng–Zhang* (arXiv 1705.02723, :func:`wzz_request`): K = 6 ground users,
each its own group (multicast to one user is unicast), H = 100 m,
σ² = −110 dBm, ρ0 = −60 dB, P = 0.1 W, V_max = 50 m/s.  Their single-UAV TDMA
bound, the UAV hovering above each user in turn for T/K, is

.. math:: \bar R \le \frac{1}{K} \log_2\!\left(1 + \frac{P \rho_0}{H^2 \sigma^2}\right)
          = 1.6612 \text{ bit/s/Hz}.

What differs: skycast maximises the *sum* of the rates with a minimum rate per
group, by NOMA superposition (every group served in every slot, SIC), at
breaking points; they maximise the *least* user's rate with TDMA scheduling
(one user per UAV per slot) over a fine time grid.  A per-user rate above the
bound is possible under NOMA (all users share every slot), so the comparison is
of operating points, not a check of one against the other.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: Side of the wide scenario's square of clusters (m): groups are 300 m or more apart.
WIDE_SIDE_M = 300.0
WIDE_CENTRES_M = ((0.0, 0.0), (WIDE_SIDE_M, 0.0), (0.0, WIDE_SIDE_M), (WIDE_SIDE_M, WIDE_SIDE_M))
WIDE_MIN_RATE_BPS_HZ = 0.05
#: The most UAVs of the fleet sweep.
MAX_UAVS = len(WIDE_CENTRES_M)

WZZ_USERS = 6
WZZ_ALTITUDE_M = 100.0
WZZ_NOISE_DBM = -110.0
WZZ_REF_GAIN_DB = -60.0
WZZ_POWER_W = 0.1
WZZ_SPEED_MPS = 50.0
WZZ_RING_M = 400.0


#: The paper's horizon and channel (``planner/examples/paper.json``), every fleet scenario's.
PAPER_HORIZON: dict[str, Any] = {"duration_s": 10.0, "slots": 6}
PAPER_CHANNEL: dict[str, Any] = {"ref_gain_db": -30.0, "noise_power_dbw": -90.0}


def _uav(
    name: str, start: tuple[float, float], end: tuple[float, float], **kw: Any
) -> dict[str, Any]:
    return {"name": name, "start_m": list(start), "end_m": list(end), **kw}


def fleet_part(
    uavs: list[dict[str, Any]], bands: str, min_separation_m: float = 10.0
) -> dict[str, Any]:
    """``uavs`` + ``fleet`` of a request; a fleet of one is given as today's ``uav``."""
    if len(uavs) == 1:
        return {"uav": {k: v for k, v in uavs[0].items() if k != "name"}}
    fleet = {"bands": bands, "min_separation_m": min_separation_m, "association": "auto"}
    return {"uavs": uavs, "fleet": {**fleet, "reassociate": False}}


def wide_groups(
    seed: int,
    users: int = 5,
    per_cluster: int = 1,
    centres_m: tuple[tuple[float, float], ...] = WIDE_CENTRES_M,
    min_rate_bps_hz: float = WIDE_MIN_RATE_BPS_HZ,
) -> list[dict[str, Any]]:
    """``per_cluster`` groups of ``users`` users per cluster, uniform in 50 m disks."""
    rng = np.random.default_rng([seed, 25, users, per_cluster, len(centres_m)])
    groups = []
    for c, (cx, cy) in enumerate(centres_m):
        for j in range(per_cluster):
            radius = 50.0 * np.sqrt(rng.uniform(size=users))
            theta = rng.uniform(0.0, 2.0 * np.pi, size=users)
            groups.append(
                {
                    "name": f"c{c + 1}g{j + 1}",
                    "min_rate_bps_hz": min_rate_bps_hz,
                    "users": [
                        {
                            "name": f"u{u + 1}",
                            "position_m": [
                                float(cx + radius[u] * np.cos(theta[u])),
                                float(cy + radius[u] * np.sin(theta[u])),
                            ],
                        }
                        for u in range(users)
                    ],
                }
            )
    return groups


def wide_uav(k: int, centres_m: tuple[tuple[float, float], ...] = WIDE_CENTRES_M) -> dict[str, Any]:
    """UAV k (0-based) on the paper's chord over cluster ``k``."""
    cx, cy = centres_m[k]
    return _uav(
        f"uav{k + 1}",
        (cx - 40.0, cy),
        (cx + 40.0, cy),
        altitude_m=25.0,
        max_speed_mps=10.0,
        max_power_w=2.0,
    )


def wide_request(
    seed: int,
    n_uavs: int,
    bands: str = "orthogonal",
    method: str = "global",
    *,
    users: int = 5,
    per_cluster: int = 1,
    slots: int = 6,
    duration_s: float = 10.0,
) -> dict[str, Any]:
    """The wide scenario flown by the first ``n_uavs`` UAVs (see the module docstring)."""
    return {
        **fleet_part([wide_uav(k) for k in range(n_uavs)], bands),
        "horizon": {"duration_s": duration_s, "slots": slots},
        "channel": dict(PAPER_CHANNEL),
        "groups": wide_groups(seed, users, per_cluster),
        "solver": {"method": method},
    }


#: The benchmark's three clusters (issue 25: 3 UAVs, 6 groups of 5 users): a triangle of 300 m.
BENCH_CENTRES_M = ((0.0, 0.0), (300.0, 0.0), (150.0, round(150.0 * math.sqrt(3.0), 6)))


def bench_request(seed: int, method: str = "global", n_uavs: int = 3) -> dict[str, Any]:
    """Three clusters of two groups of five users; UAV k on the paper's chord over cluster k.

    The paper's scale per UAV (N = 6, T = 10 s, 50 m disks, start and end 40 m either
    side of the centre, C_min = 0.25 bit/s/Hz is lowered to 0.05 so that one UAV alone
    stays feasible for the comparison).  ``n_uavs`` < 3 keeps the first UAVs.
    """
    return {
        **fleet_part([wide_uav(k, BENCH_CENTRES_M) for k in range(n_uavs)], "orthogonal"),
        "horizon": dict(PAPER_HORIZON),
        "channel": dict(PAPER_CHANNEL),
        "groups": wide_groups(seed, 5, 2, BENCH_CENTRES_M),
        "solver": {"method": method},
    }


def single_uav_request(request: dict[str, Any], k: int) -> dict[str, Any]:
    """The same scenario flown by UAV k of a fleet request alone (today's ``uav`` request)."""
    out = {key: v for key, v in request.items() if key not in ("uavs", "fleet")}
    out["uav"] = {key: v for key, v in request["uavs"][k].items() if key != "name"}
    return out


def wzz_tdma_bound_bps_hz(
    users: int = WZZ_USERS,
    altitude_m: float = WZZ_ALTITUDE_M,
    noise_dbm: float = WZZ_NOISE_DBM,
    ref_gain_db: float = WZZ_REF_GAIN_DB,
    power_w: float = WZZ_POWER_W,
) -> float:
    r"""Wu–Zeng–Zhang's single-UAV TDMA bound, :math:`\log_2(1 + P\rho_0 / (H^2\sigma^2)) / K`."""
    snr = (
        power_w
        * 10.0 ** (ref_gain_db / 10.0)
        / (altitude_m**2 * 10.0 ** ((noise_dbm - 30.0) / 10.0))
    )
    return math.log2(1.0 + snr) / users


def wzz_uav(k: int, n_uavs: int) -> dict[str, Any]:
    """UAV k of ``n_uavs``: start and end on the ring between users, spread around it."""
    angle = 2.0 * math.pi * (k / n_uavs + 0.5 / WZZ_USERS)
    point = (round(WZZ_RING_M * math.cos(angle), 6), round(WZZ_RING_M * math.sin(angle), 6))
    return _uav(
        f"uav{k + 1}",
        point,
        point,
        altitude_m=WZZ_ALTITUDE_M,
        max_speed_mps=WZZ_SPEED_MPS,
        max_power_w=WZZ_POWER_W,
    )


def wzz_request(
    n_uavs: int,
    bands: str = "shared",
    method: str = "global",
    *,
    slots: int = 12,
    duration_s: float = 60.0,
    min_rate_bps_hz: float = 0.1,
) -> dict[str, Any]:
    """Wu–Zeng–Zhang's K = 6 users on a ring of about 400 m, one group each (module docstring).

    UAVs start and end (closed paths) between users; 50 m/s over T/N = 5 s reaches 250 m.
    """
    # Radii 400, 405, ... m: an exactly symmetric ring puts a UAV equidistant from two users,
    # groups of equal gain, which the strict SIC order lets not interfere (a degenerate tie).
    ring = [
        (
            (WZZ_RING_M + 5.0 * u) * math.cos(2 * math.pi * u / WZZ_USERS),
            (WZZ_RING_M + 5.0 * u) * math.sin(2 * math.pi * u / WZZ_USERS),
        )
        for u in range(WZZ_USERS)
    ]
    return {
        **fleet_part([wzz_uav(k, n_uavs) for k in range(n_uavs)], bands),
        "horizon": {"duration_s": duration_s, "slots": slots},
        "channel": {"ref_gain_db": WZZ_REF_GAIN_DB, "noise_power_dbw": WZZ_NOISE_DBM - 30.0},
        "groups": [
            {
                "name": f"user{u + 1}",
                "min_rate_bps_hz": min_rate_bps_hz,
                "users": [{"name": "u1", "position_m": [round(x, 6), round(y, 6)]}],
            }
            for u, (x, y) in enumerate(ring)
        ],
        "solver": {"method": method},
    }
