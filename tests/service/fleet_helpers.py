"""Shared pieces of the fleet-flight tests (issue 25): fleet plans in the CONTRACTS shape
on parallel lanes, and the homes that put each mock at its UAV's q[0]."""

from __future__ import annotations

import copy
from typing import Any

from mavlink_bridge import Origin
from mavlink_bridge.flight.encoding import geodetic_e7
from tests.service.conftest import paper_request
from tests.service.flight_helpers import ORIGIN

NAMES = ("uav1", "uav2", "uav3")
LANE_M = 40.0
SEPARATION_M = 10.0


def lanes(slots: int, step_m: float = 15.0) -> dict[str, list[list[float]]]:
    """Breaking points q[0..N] of each UAV: east along its own lane."""
    return {
        name: [[n * step_m, k * LANE_M] for n in range(slots + 1)] for k, name in enumerate(NAMES)
    }


def fleet_plan_parts(
    points: dict[str, list[list[float]]],
) -> tuple[dict[str, Any], dict[str, Any]]:
    """A fleet plan's request and result (the CONTRACTS shape) with these paths."""
    slots = len(next(iter(points.values()))) - 1
    request = paper_request()
    request["horizon"].update({"slots": slots, "duration_s": 5.0 * slots})
    groups = [g["name"] for g in request["groups"]]
    uav = request.pop("uav")
    uav["max_speed_mps"] = 5.0
    request["uavs"] = [
        {**copy.deepcopy(uav), "name": name, "start_m": path[0], "end_m": path[-1]}
        for name, path in points.items()
    ]
    request["fleet"] = {"min_separation_m": SEPARATION_M}
    request["solver"] = {"method": "global"}
    zeros = [[0.0] * len(groups) for _ in range(slots)]
    result = {
        "status": "optimal",
        "method": "global",
        "groups": groups,
        "slot_duration_s": 5.0,
        "uavs": [
            {
                "name": name,
                "breaking_points_m": path,
                "power_w": [[0.02] * len(groups) for _ in range(slots)],
                "rates_bps_hz": [[0.5] * len(groups) for _ in range(slots)],
                "total_rate_bps_hz": 0.5 * len(groups) * slots,
                "altitude_m": uav["altitude_m"],
            }
            for name, path in points.items()
        ],
        "association": [[NAMES[0]] * len(groups) for _ in range(slots)],
        "rates_bps_hz": zeros,
        "total_rate_bps_hz": 0.0,
        "min_separation_m": LANE_M,
        "fleet": {
            "bands": "orthogonal",
            "min_separation_m": SEPARATION_M,
            "association": "auto",
            "reassociate": False,
        },
    }
    return request, result


def fleet_request(slots: int = 3, length_m: float = 45.0) -> dict[str, Any]:
    """A fleet plan request (``POST /v1/plans``): the paper's groups, three UAVs flying east
    on lanes ``LANE_M`` apart, ``slots`` slots of 5 s at 5 m/s, solved with ``global``."""
    request = paper_request()
    uav = request.pop("uav")
    uav["max_speed_mps"] = 5.0
    request["horizon"].update({"slots": slots, "duration_s": 5.0 * slots})
    request["uavs"] = [
        {**copy.deepcopy(uav), "name": name, "start_m": [0.0, k * LANE_M],
         "end_m": [length_m, k * LANE_M]}
        for k, name in enumerate(NAMES)
    ]  # fmt: skip
    request["fleet"] = {"min_separation_m": SEPARATION_M}
    request["solver"] = {"method": "global"}
    return request


def homes(points: dict[str, list[list[float]]]) -> dict[str, Origin]:
    """Each UAV's q[0] as a mock's home (geodetic, about the tests' origin)."""
    origin = Origin(ORIGIN["lat_deg"], ORIGIN["lon_deg"], ORIGIN["alt_m"])
    out = {}
    for uav, path in points.items():
        lat_e7, lon_e7 = geodetic_e7(origin, path[0][0], path[0][1])
        out[uav] = Origin(lat_e7 / 1e7, lon_e7 / 1e7, ORIGIN["alt_m"])
    return out
