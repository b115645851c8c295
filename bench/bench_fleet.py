"""Fleet benchmark (issue 25): 3 UAVs, 6 groups of 5 users, the paper's scale per UAV.

    .venv/bin/python bench/bench_fleet.py              # 5 seeds, 3 fresh processes
    .venv/bin/python bench/bench_fleet.py --seeds 3 --fresh 2 --no-online

The scenario is :func:`service.reproduce.fleet_scenarios.bench_request`: three
clusters 300 m apart (a triangle), two groups of five users in a 50 m disk
each, UAV k on the paper's chord over cluster k (N = 6, T = 10 s, H = 25 m,
V_max = 10 m/s, P_max = 2 W, C_min = 0.05 bit/s/Hz so that one UAV alone is
feasible).  Printed:

1. ``global`` and ``asm``, orthogonal and shared bands: the median solve time, warm
   (in this process, after the planner's warm-up, every seed) and fresh (a new Python
   process per run: import, warm-up from the compiled-kernel cache and the first plan,
   the plan timed on its own); the targets are global <= 1 s and asm <= 2 s (median).
2. The ratio of the fleet's total rate (``global``, each band mode) to the best single
   UAV's on the same scenario (each UAV alone with all six groups, the best of three).
   With orthogonal bands the fleet uses three bands of the same width, one per UAV.
3. The online fleet decision (median, target <= 5 ms): ``bench/bench_fleet_online.py``
   (fleetonline's), run as it is, when present.

Every fleet result is checked by the independent evaluator
(``tests/utils/fleet_check.py``) before its time counts.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner import Infeasible, plan_request, warm_up
from service.reproduce.fleet_scenarios import bench_request, single_uav_request
from tests.utils.fleet_check import check_fleet_result

ROOT = Path(__file__).resolve().parents[1]
BANDS = ("orthogonal", "shared")
TARGETS_S = {"global": 1.0, "asm": 2.0}
ONLINE_TARGET_MS = 5.0

#: One fresh process: import, warm-up, then one plan timed on its own (JSON on stdout).
_FRESH = """
import json, sys, time
started = time.perf_counter()
import planner
planner.warm_up()
ready = time.perf_counter() - started
request = json.loads(sys.stdin.read())
t0 = time.perf_counter()
result = planner.plan_request(request)
print(json.dumps({"plan_s": time.perf_counter() - t0, "ready_s": ready,
                  "total": result["total_rate_bps_hz"]}))
"""


def timed(request: dict[str, Any]) -> tuple[float, float, dict[str, Any]]:
    """Wall and CPU seconds of one plan (the CPU time shows the plan's own cost on a busy host)."""
    started, cpu = time.perf_counter(), time.process_time()
    result = plan_request(request)
    return time.perf_counter() - started, time.process_time() - cpu, result


def fresh(request: dict[str, Any]) -> dict[str, float]:
    out = subprocess.run(
        [sys.executable, "-c", _FRESH],
        input=json.dumps(request),
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    )
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def best_single(request: dict[str, Any]) -> tuple[float, str]:
    """The best total of one UAV alone (each of the fleet's UAVs in turn), and which."""
    best, who = float("-inf"), "none feasible"
    for k, uav in enumerate(request["uavs"]):
        try:
            total = float(plan_request(single_uav_request(request, k))["total_rate_bps_hz"])
        except Infeasible:
            continue
        if total > best:
            best, who = total, uav["name"]
    return best, who


def with_bands(request: dict[str, Any], bands: str) -> dict[str, Any]:
    return {**request, "fleet": {**request["fleet"], "bands": bands}}


def bench_method(
    method: str, seeds: list[int], n_fresh: int, bands: str = "orthogonal"
) -> dict[int, dict[str, Any]]:
    warm_s, cpu_s, results = [], [], {}
    label = f"{method} ({bands})"
    for seed in seeds:
        request = with_bands(bench_request(seed, method), bands)
        elapsed, cpu, result = timed(request)
        check_fleet_result(request, result)
        warm_s.append(elapsed)
        cpu_s.append(cpu)
        results[seed] = result
        print(
            f"  {label} seed {seed}: {elapsed:.3f} s, total {result['total_rate_bps_hz']:.3f}"
            f" bit/s/Hz, min separation {result['min_separation_m']:.1f} m"
        )
    cold = [
        fresh(with_bands(bench_request(seeds[i % len(seeds)], method), bands))
        for i in range(n_fresh)
    ]
    median = statistics.median(warm_s)
    verdict = "met" if median <= TARGETS_S[method] else "MISSED"
    print(
        f"{label}: warm median {median:.3f} s over {len(warm_s)} seeds (max {max(warm_s):.3f};"
        f" CPU median {statistics.median(cpu_s):.3f} s); target <= {TARGETS_S[method]:g} s"
        f" (wall): {verdict}"
    )
    if cold:
        plans = [c["plan_s"] for c in cold]
        ready = [c["ready_s"] for c in cold]
        print(
            f"{label}: fresh process median {statistics.median(plans):.3f} s for the first plan "
            f"over {len(cold)} processes (import + warm-up before it: median "
            f"{statistics.median(ready):.2f} s)"
        )
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--fresh", type=int, default=3, help="fresh processes per method")
    parser.add_argument("--no-online", action="store_true")
    args = parser.parse_args()
    seeds = list(range(args.seeds))
    print(f"planner warm-up {warm_up():.1f} s; 3 UAVs, 6 groups x 5 users, N = 6, T = 10 s")
    results = {bands: bench_method("global", seeds, args.fresh, bands) for bands in BANDS}
    for bands in BANDS:
        bench_method("asm", seeds, args.fresh, bands)
    singles = {seed: best_single(bench_request(seed)) for seed in seeds}
    for bands in BANDS:
        ratios = []
        for seed in seeds:
            single, who = singles[seed]
            fleet_total = float(results[bands][seed]["total_rate_bps_hz"])
            ratios.append(fleet_total / single)
            print(
                f"  {bands} seed {seed}: fleet {fleet_total:.3f} / best single UAV ({who}) "
                f"{single:.3f} = {fleet_total / single:.2f}"
            )
        print(
            f"fleet / best single UAV (global, {bands} bands): "
            f"median {statistics.median(ratios):.2f}"
            f" (min {min(ratios):.2f}, max {max(ratios):.2f})"
        )
    online = ROOT / "bench" / "bench_fleet_online.py"
    if args.no_online:
        return 0
    if not online.exists():
        print("online fleet decision: bench/bench_fleet_online.py not present (fleetonline)")
        return 0
    print(f"online fleet decision (target <= {ONLINE_TARGET_MS:g} ms median): {online.name}")
    return subprocess.run([sys.executable, str(online)], cwd=ROOT, check=False).returncode


if __name__ == "__main__":
    sys.exit(main())
