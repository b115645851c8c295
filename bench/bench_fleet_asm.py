"""Fleet ``asm`` benchmark (issue 25): 3 UAVs, 6 groups of 5 users, the paper's scale per UAV.

    .venv/bin/python bench/bench_fleet_asm.py             # 10 seeds
    .venv/bin/python bench/bench_fleet_asm.py --seeds 5 --bands orthogonal

Per UAV the paper's setting (N = 6 slots, T = 10 s, 10 m/s, 2 W, H = 25 m); the UAVs fly
west to east in lanes 40 m apart (-40, y) -> (40, y), over 6 groups of 5 users scattered
along the lanes, min rate 0.25 bit/s/Hz, min_separation_m 10.  Printed per seed and band
mode: the fleet ``asm`` time (``planner.fleet.plan.plan_request``, the whole request), its
total, its iterations and least separation, ``global``'s total on the same request, and the
best single UAV's ``asm`` total (each UAV alone serving every group); then the median
``asm`` time (target <= 2 s on 2 cores) and the median ratio of the fleet's total to the
best single UAV's.
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.fleet.plan import plan_request
from planner.plan import plan_request as plan_single

PAPER = Path(__file__).resolve().parents[1] / "planner" / "examples" / "paper.json"


def fleet_request(seed: int, bands: str, method: str) -> dict[str, Any]:
    base = json.loads(PAPER.read_text())
    rng = np.random.default_rng(seed)
    lanes = [-40.0, 0.0, 40.0]
    uavs = [
        {
            **copy.deepcopy(base["uav"]),
            "name": f"uav{k + 1}",
            "start_m": [-40.0, y],
            "end_m": [40.0, y],
        }
        for k, y in enumerate(lanes)
    ]
    groups = []
    for g in range(6):
        centre = np.array([rng.uniform(-50, 50), rng.uniform(-60, 60)])
        pts = centre + rng.normal(0.0, 8.0, size=(5, 2))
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
    return {
        "uavs": uavs,
        "horizon": base["horizon"],
        "channel": base["channel"],
        "groups": groups,
        "solver": {"method": method},
        "fleet": {"bands": bands, "min_separation_m": 10.0},
    }


def best_single(request: dict[str, Any]) -> float:
    """The best total of one UAV of the fleet serving every group alone (single-UAV asm)."""
    best = -np.inf
    for uav in request["uavs"]:
        single = {k: v for k, v in request.items() if k not in ("uavs", "fleet")}
        single["uav"] = {k: v for k, v in uav.items() if k != "name"}
        single["solver"] = {"method": "asm"}
        try:
            best = max(best, plan_single(single)["total_rate_bps_hz"])
        except Exception:  # an infeasible single UAV does not count
            continue
    return float(best)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--bands", choices=["orthogonal", "shared", "both"], default="both")
    args = parser.parse_args()
    modes = ["orthogonal", "shared"] if args.bands == "both" else [args.bands]
    plan_request(fleet_request(0, "orthogonal", "asm"))  # warm-up (imports, kernels)
    for bands in modes:
        times, ratios, vs_global = [], [], []
        print(f"--- bands {bands}")
        for seed in range(args.seeds):
            request = fleet_request(seed, bands, "asm")
            started = time.perf_counter()
            try:
                out = plan_request(request)
            except Exception as exc:  # report and go on: a bench prints, it does not stop
                print(f"seed {seed}: asm failed: {exc}")
                continue
            elapsed = time.perf_counter() - started
            times.append(elapsed)
            total = out["total_rate_bps_hz"]
            single = best_single(request)
            glob = plan_request(fleet_request(seed, bands, "global"))["total_rate_bps_hz"]
            ratios.append(total / single)
            vs_global.append(total / glob)
            print(
                f"seed {seed}: asm {elapsed:.3f} s, total {total:.4f}, "
                f"{len(out['iterations']) - 1} iterations, sep {out['min_separation_m']:.2f} m, "
                f"global {glob:.4f}, best single UAV {single:.4f}, ratio {total / single:.3f}"
            )
        if times:
            print(
                f"{bands}: median asm {statistics.median(times):.3f} s (max {max(times):.3f}) "
                f"over {len(times)} seeds; median fleet/best-single "
                f"{statistics.median(ratios):.3f}; "
                f"median asm/global {statistics.median(vs_global):.4f}"
            )


if __name__ == "__main__":
    main()
