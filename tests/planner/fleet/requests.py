"""Fleet requests for the tests: the paper's scale per UAV (6 slots, 10 s, 10 m/s, 2 W)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from service.reproduce.fleet_scenarios import PAPER_CHANNEL, PAPER_HORIZON, wide_uav

PAPER = Path(__file__).resolve().parents[3] / "planner" / "examples" / "paper.json"


def paper_request() -> dict[str, Any]:
    """The paper example (one UAV, three groups of five users)."""
    return json.loads(PAPER.read_text())


def ends_apart(uavs: list[dict[str, Any]], d: float) -> bool:
    """Every two UAVs' starts, and every two ends, at least ``d`` (1 % more) apart."""
    return all(
        math.dist(uavs[i][key], uavs[j][key]) >= d * 1.01
        for key in ("start_m", "end_m")
        for i in range(len(uavs))
        for j in range(i)
    )


def off_degenerate(uavs: list[dict[str, Any]], groups: list[dict[str, Any]]) -> bool:
    """Off the model's degenerate cases, each pinned in tests/planner/test_degenerate_cases.py:
    two groups of exactly equal gain (the strict SIC order lets them not interfere) and a
    user exactly below a hovering UAV."""
    points = [tuple(u["position_m"]) for g in groups for u in g["users"]]
    hover = [tuple(u["start_m"]) for u in uavs] + [tuple(u["end_m"]) for u in uavs]
    return all(math.dist(a, b) > 1e-3 for i, a in enumerate(points) for b in points[:i] + hover)


def small_fleet(
    uavs: list[dict[str, Any]], groups: list[dict[str, Any]], d: float, bands: str, slots: int
) -> dict[str, Any]:
    """The hypothesis tests' request: 2 s slots, a strong channel, ``global``."""
    return {
        "uavs": uavs,
        "fleet": {"bands": bands, "min_separation_m": d},
        "horizon": {"duration_s": 2.0 * slots, "slots": slots},
        "channel": {"ref_gain_db": -30.0, "noise_power_dbw": -90.0},
        "groups": groups,
        "solver": {"method": "global"},
    }


def fleet_request(
    n_uavs: int = 3,
    n_groups: int = 6,
    users: int = 5,
    *,
    spacing_m: float = 40.0,
    seed: int = 0,
    fleet: dict[str, Any] | None = None,
    method: str = "global",
) -> dict[str, Any]:
    """``n_uavs`` UAVs flying west to east in lanes ``spacing_m`` apart, over ``n_groups``
    groups of ``users`` users scattered along the lanes (the paper's UAV per lane)."""
    rng = np.random.default_rng(seed)
    lanes = (np.arange(n_uavs) - (n_uavs - 1) / 2.0) * spacing_m
    # the paper's UAV on each lane (the reproduce scenarios' builder)
    uavs = [wide_uav(k, tuple((0.0, float(y)) for y in lanes)) for k in range(n_uavs)]
    groups = []
    for g in range(n_groups):
        centre = np.array([rng.uniform(-50, 50), rng.uniform(lanes[0] - 20, lanes[-1] + 20)])
        pts = centre + rng.normal(0.0, 8.0, size=(users, 2))
        groups.append(
            {
                "name": f"g{g + 1}",
                "min_rate_bps_hz": 0.25,
                "users": [
                    {"name": f"u{u + 1}", "position_m": [float(x), float(y)]}
                    for u, (x, y) in enumerate(pts)
                ],
            }
        )
    request: dict[str, Any] = {
        "uavs": uavs,
        "horizon": dict(PAPER_HORIZON),
        "channel": dict(PAPER_CHANNEL),
        "groups": groups,
        "solver": {"method": method},
    }
    if fleet is not None:
        request["fleet"] = fleet
    return request
