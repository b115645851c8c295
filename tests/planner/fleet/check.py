"""A fleet result checked against its request from the model's formulas, written out here
(per user, per slot, loops), not through planner.fleet: rates in both band modes, powers,
association rules, minimum rates and the separation along the chords."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

RATE_ATOL = 1e-9


def _users_in_slot(group: dict[str, Any], n: int) -> list[tuple[float, float]]:
    out = []
    for user in group["users"]:
        if "position_m" in user:
            out.append(tuple(user["position_m"]))
        elif user["track_m"][n] is not None:
            out.append(tuple(user["track_m"][n]))
    return out


def expected_rates(request: dict[str, Any], result: dict[str, Any]) -> np.ndarray:
    """``(N, G)`` rates of the result's paths, powers and association (free space)."""
    channel = request["channel"]
    gamma0 = 10 ** (channel["ref_gain_db"] / 10) / 10 ** (channel["noise_power_dbw"] / 10)
    bands = (request.get("fleet") or {}).get("bands", "orthogonal")
    names = [u["name"] for u in result["uavs"]]
    uav_req = {u["name"]: u for u in request["uavs"]}
    n_slots = request["horizon"]["slots"]
    groups = request["groups"]
    rates = np.zeros((n_slots, len(groups)))
    for n in range(n_slots):

        def gain(k: int, user: tuple[float, float], n: int = n) -> float:
            q = result["uavs"][k]["breaking_points_m"][n + 1]
            h = uav_req[names[k]]["altitude_m"]
            return gamma0 / (h * h + (q[0] - user[0]) ** 2 + (q[1] - user[1]) ** 2)

        users = [_users_in_slot(g, n) for g in groups]
        server = [names.index(result["association"][n][g]) for g in range(len(groups))]
        power = [
            [result["uavs"][k]["power_w"][n][g] for g in range(len(groups))]
            for k in range(len(names))
        ]
        totals = [
            sum(power[k][g] for g in range(len(groups)) if server[g] == k)
            for k in range(len(names))
        ]
        for g in range(len(groups)):
            if not users[g]:
                continue
            k = server[g]
            own = min(gain(k, u) for u in users[g])
            stronger = [
                j
                for j in range(len(groups))
                if j != g
                and server[j] == k
                and users[j]
                and min(gain(k, u) for u in users[j]) > own
            ]
            worst = math.inf
            for u in users[g]:
                h = gain(k, u)
                intra = h * sum(power[k][j] for j in stronger)
                inter = (
                    sum(totals[o] * gain(o, u) for o in range(len(names)) if o != k)
                    if bands == "shared"
                    else 0.0
                )
                worst = min(worst, math.log2(1 + power[k][g] * h / (intra + inter + 1)))
            rates[n, g] = worst
    return rates


def chord_distance(a0: Any, a1: Any, b0: Any, b1: Any, samples: int = 400) -> float:
    """The least distance of two constant-speed chords, by sampling (an upper estimate)."""
    t = np.linspace(0.0, 1.0, samples + 1)[:, None]
    a = np.asarray(a0) + t * (np.asarray(a1) - np.asarray(a0))
    b = np.asarray(b0) + t * (np.asarray(b1) - np.asarray(b0))
    return float(np.linalg.norm(a - b, axis=1).min())


def check_fleet_result(request: dict[str, Any], result: dict[str, Any]) -> None:
    """Every rule of a fleet result (CONTRACTS.md) against its request."""
    fleet = request.get("fleet") or {}
    d = fleet.get("min_separation_m", 10.0)
    names = [u["name"] for u in request["uavs"]]
    assert [u["name"] for u in result["uavs"]] == names
    n_slots, n_groups = request["horizon"]["slots"], len(request["groups"])
    rates = np.array(result["rates_bps_hz"])
    assert rates.shape == (n_slots, n_groups)
    np.testing.assert_allclose(rates, expected_rates(request, result), rtol=1e-9, atol=RATE_ATOL)
    assert math.isclose(result["total_rate_bps_hz"], float(rates.sum()), rel_tol=1e-12)
    per_uav = sum(u["total_rate_bps_hz"] for u in result["uavs"])
    assert math.isclose(per_uav, result["total_rate_bps_hz"], rel_tol=1e-9)
    for n in range(n_slots):
        for g, group in enumerate(request["groups"]):
            server = result["association"][n][g]
            assert server in names
            if _users_in_slot(group, n):
                assert rates[n, g] >= group["min_rate_bps_hz"] - RATE_ATOL
            for u in result["uavs"]:
                if u["name"] != server:
                    assert u["power_w"][n][g] == 0.0
                    assert u["rates_bps_hz"][n][g] == 0.0
    if isinstance(fleet.get("association"), dict) or not fleet.get("reassociate", False):
        assert all(row == result["association"][0] for row in result["association"])
    if isinstance(fleet.get("association"), dict):
        groups = [g["name"] for g in request["groups"]]
        assert result["association"][0] == [fleet["association"][g] for g in groups]
    least = math.inf
    for k, uav in enumerate(request["uavs"]):
        q = np.array(result["uavs"][k]["breaking_points_m"])
        assert q.shape == (n_slots + 1, 2)
        assert np.array_equal(q[0], uav["start_m"]) and np.array_equal(q[-1], uav["end_m"])
        step = uav["max_speed_mps"] * request["horizon"]["duration_s"] / n_slots
        assert np.all(np.linalg.norm(np.diff(q, axis=0), axis=1) <= step * (1 + 1e-9))
        power = np.array(result["uavs"][k]["power_w"])
        assert np.all(power >= 0.0)
        assert np.all(power.sum(axis=1) <= uav["max_power_w"] * (1 + 1e-12))
        for j in range(k):
            if "trajectory" in result["uavs"][k]:  # kinematics: the sampled trajectories
                a = np.array(result["uavs"][k]["trajectory"]["position_m"])
                b = np.array(result["uavs"][j]["trajectory"]["position_m"])
                dist = float(np.linalg.norm(a - b, axis=1).min())
                assert dist >= d * (1 - 1e-9), (names[k], names[j], dist)
                least = min(least, dist)
                continue
            p = np.array(result["uavs"][j]["breaking_points_m"])
            for n in range(n_slots):
                dist = chord_distance(q[n], q[n + 1], p[n], p[n + 1])
                assert dist >= d * (1 - 1e-9), (names[k], names[j], n + 1, dist)
                least = min(least, dist)
    assert result["min_separation_m"] >= d * (1 - 1e-9)
    assert result["min_separation_m"] <= least + 1e-9
    bound = result["upper_bound_bps_hz"]
    if bound is not None:
        assert bound >= result["total_rate_bps_hz"] - 1e-9
