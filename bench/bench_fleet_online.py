"""Fleet session decisions (issue 25, "Online"): the time of one fleet slot decision.

    .venv/bin/python bench/bench_fleet_online.py             # 20 fresh sessions per case
    .venv/bin/python bench/bench_fleet_online.py --seeds 5

3 UAVs, 6 groups of 5 users, the paper's slot count and scale per UAV (N = 6, T = 10 s,
10 m/s, 2 W, H = 25 m; each UAV flies (-40, y) -> (40, y), its two groups' users uniform
in a disk of 50 m around (0, y)): ``wide`` with the UAVs 100 m apart (their own points
keep the separation), ``crowded`` 20 m apart with d = 20 m and every group in one disk
(the joint choice over candidates runs in most slots).  Each seed is a fresh session
(slot 1 to N, users drifting 1 m per slot), after one warm-up session; per policy and
case the median and p95 of the decisions (``decide_fleet``, in process) are printed, and
the target (median <= 5 ms) is checked.  ``bench/bench_fleet.py`` may import :func:`run`.
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

import numpy as np

from planner.fleet.online import decide_fleet
from planner.fleet.session import FleetSessionConfig, fleet_session_from_request

TARGET_MS = 5.0
CASES = {"wide": (100.0, 10.0, False), "crowded": (20.0, 20.0, True)}


def scenario(gap_m: float, separation_m: float, policy: str) -> FleetSessionConfig:
    uavs = [
        {
            "name": f"uav{k}",
            "start_m": [-40.0, gap_m * (k - 1)],
            "end_m": [40.0, gap_m * (k - 1)],
            "altitude_m": 25.0,
            "max_speed_mps": 10.0,
            "max_power_w": 2.0,
        }
        for k in range(3)
    ]
    request: dict[str, Any] = {
        "uavs": uavs,
        "horizon": {"duration_s": 10.0, "slots": 6},
        "channel": {"ref_gain_db": -30, "noise_power_dbw": -90},
        "groups": [{"name": f"g{g + 1}", "min_rate_bps_hz": 0.25} for g in range(6)],
        "policy": policy,
        "fleet": {"min_separation_m": separation_m, "reassociate": True},
    }
    config = fleet_session_from_request(request)
    assert config is not None
    return config


def users_for(seed: int, gap_m: float, together: bool) -> np.ndarray:
    """``(6, 5, 2)``: 5 users per group, uniform in a 50 m disk (per UAV's area, or one)."""
    rng = np.random.default_rng(seed)
    radius = 50.0 * np.sqrt(rng.uniform(size=(6, 5)))
    angle = rng.uniform(0.0, 2.0 * np.pi, size=(6, 5))
    centres = np.zeros((6, 2))
    if not together:
        centres[:, 1] = gap_m * (np.arange(6) // 2 - 1)
    return centres[:, None] + np.stack([radius * np.cos(angle), radius * np.sin(angle)], -1)


def session_times(
    config: FleetSessionConfig, users: np.ndarray, seed: int
) -> list[tuple[float, float]]:
    """One fresh session, slot 1 to N: the wall and CPU time of every decision (s)."""
    rng = np.random.default_rng(seed + 1)
    previous, association, times = config.starts_m, None, []
    for n in range(1, config.slots + 1):
        users = users + rng.normal(0.0, 1.0, size=users.shape)
        started, cpu = time.perf_counter(), time.thread_time()
        decision = decide_fleet(config, n, previous, list(users), association)
        times.append((time.perf_counter() - started, time.thread_time() - cpu))
        previous, association = decision.breaking_points_m, decision.association
    return times


def _median_p95(values: list[float]) -> tuple[float, float]:
    ms = sorted(1e3 * v for v in values)
    return statistics.median(ms), ms[min(len(ms) - 1, round(0.95 * (len(ms) - 1)))]


def run(seeds: int = 20) -> dict[tuple[str, str], tuple[float, float, float, float]]:
    """``(policy, case) -> (median_ms, p95_ms, cpu_median_ms, cpu_p95_ms)`` over ``seeds``
    fresh sessions each (wall clock, then the deciding thread's CPU time: the machine's
    load shows as their gap)."""
    out = {}
    for policy in ("greedy", "receding"):
        for case, (gap, separation, together) in CASES.items():
            config = scenario(gap, separation, policy)
            session_times(config, users_for(10**6, gap, together), 10**6)  # warm-up
            times: list[tuple[float, float]] = []
            for seed in range(seeds):
                times += session_times(config, users_for(seed, gap, together), seed)
            wall = _median_p95([w for w, _ in times])
            cpu = _median_p95([c for _, c in times])
            out[(policy, case)] = (*wall, *cpu)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20, help="fresh sessions per case")
    args = parser.parse_args()
    figures = run(args.seeds)
    print("fleet online decision: 3 UAVs, 6 groups of 5 users, N = 6 (ms per decision)")
    print(
        f"{'policy':<10}{'case':<10}{'median':>9}{'p95':>9}{'cpu med':>9}{'cpu p95':>9}"
        f"  target median <= {TARGET_MS:g} (wall)"
    )
    for (policy, case), (median, p95, cpu_median, cpu_p95) in figures.items():
        verdict = "met" if median <= TARGET_MS else "MISSED"
        print(
            f"{policy:<10}{case:<10}{median:>9.2f}{p95:>9.2f}{cpu_median:>9.2f}{cpu_p95:>9.2f}"
            f"  {verdict}"
        )


if __name__ == "__main__":
    main()
