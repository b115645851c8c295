"""An independent, loop-by-loop evaluation of the paper's model (Section II).

Written from the equations, deliberately without the planner's vectorised
code, so that results can be checked against it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

Point = Sequence[float]


def db(value: float) -> float:
    return 10.0 ** (value / 10.0)


def slot_users(request: dict[str, Any], slot: int) -> list[list[Point]]:
    """Users' positions in ``slot`` (1-based) per group, from a plan request.

    A ``null`` entry of a ``track_m`` means the user is absent in that slot.
    """
    groups = []
    for group in request["groups"]:
        users = []
        for user in group["users"]:
            point = user["position_m"] if "position_m" in user else user["track_m"][slot - 1]
            if point is not None:
                users.append(point)
        groups.append(users)
    return groups


def rates(
    q: Point,
    users: list[list[Point]],
    power_w: Sequence[float],
    altitude_m: float,
    mu0_db: float,
    noise_dbw: float,
) -> list[float]:
    """C_g = log2(1 + p_g h_g / (h_g * sum_{j in O_g} p_j + sigma^2)), O_g = {j: h_j > h_g,
    or h_j = h_g and j < g}.

    h_g is the gain of the group's worst user.
    """
    mu0, sigma2 = db(mu0_db), db(noise_dbw)
    gains = []
    for group in users:
        if not group:
            gains.append(0.0)
            continue
        worst = max((q[0] - r[0]) ** 2 + (q[1] - r[1]) ** 2 for r in group)
        gains.append(mu0 / (altitude_m**2 + worst))
    out = []
    for g, h in enumerate(gains):
        if h == 0.0:
            out.append(0.0)
            continue
        # the SIC order: the larger gain, on an exact tie the lower index (planner.model)
        stronger = (j for j, hj in enumerate(gains) if hj > h or (hj == h and j < g))
        interference = h * sum(power_w[j] for j in stronger)
        out.append(math.log2(1.0 + power_w[g] * h / (interference + sigma2)))
    return out


def check_result(request: dict[str, Any], result: dict[str, Any], rtol: float = 1e-6) -> float:
    """Assert every constraint of the request holds for ``result``; return the recomputed total.

    Rates are recomputed from ``breaking_points_m`` and ``power_w`` and must
    match the reported ones to ``rtol``.
    """
    uav, horizon, channel = request["uav"], request["horizon"], request["channel"]
    n = horizon["slots"]
    step = uav["max_speed_mps"] * horizon["duration_s"] / n
    q = result["breaking_points_m"]
    assert len(q) == n + 1
    assert list(q[0]) == list(map(float, uav["start_m"]))
    assert list(q[-1]) == list(map(float, uav["end_m"]))
    for k in range(1, n + 1):
        assert math.dist(q[k], q[k - 1]) <= step * (1 + 1e-9), f"segment {k} exceeds S_max"
    total = 0.0
    assert len(result["power_w"]) == n and len(result["rates_bps_hz"]) == n
    for k in range(1, n + 1):
        p = result["power_w"][k - 1]
        assert all(x >= 0.0 for x in p)
        assert sum(p) <= uav["max_power_w"] * (1 + 1e-12)
        present = slot_users(request, k)
        got = rates(
            q[k],
            present,
            p,
            uav["altitude_m"],
            channel["ref_gain_db"],
            channel["noise_power_dbw"],
        )
        for g, group in enumerate(request["groups"]):
            # A group with nobody present in the slot has no minimum rate there.
            assert not present[g] or got[g] >= group["min_rate_bps_hz"] - 1e-9, (
                f"slot {k} group {g} below its minimum rate"
            )
            assert math.isclose(
                got[g], result["rates_bps_hz"][k - 1][g], rel_tol=rtol, abs_tol=1e-9
            )
        total += sum(got)
    assert math.isclose(total, result["total_rate_bps_hz"], rel_tol=rtol)
    return total
