"""Planner benchmark: the figures issue 2 asks for, printed as tables.

    .venv/bin/python bench/bench_planner.py            # everything (slow: `paper`)
    .venv/bin/python bench/bench_planner.py --seeds 5  # fewer instances

1. The paper's setting (G=3, U_g=5, N=6, T=10 s, users uniform in a disk of
   50 m, start (-40, 0), end (40, 0)), one instance per seed: total rate and
   solve time of ``paper``, ``asm`` and ``global``, ``global``'s certified
   upper bound; then the summary the issue's targets are stated in.
2. One online slot decision, in process, for both policies.
3. Scale of ``global``: N = 10, 100, 1000 slots with G=4, U_g=10, both with
   the horizon fixed (T = 10 s, slots get shorter) and with the slot length
   fixed (T = N * 10/6 s); then users per group at N = 100.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner import OnlineConfig, decide, plan, problem_from_request
from tests.planner.conftest import paper_request


def _plan(request: dict[str, Any]) -> tuple[float, float, float | None]:
    started = time.perf_counter()
    result = plan(problem_from_request(request))
    return result.total_rate_bps_hz, time.perf_counter() - started, result.upper_bound_bps_hz


def paper_setting(seeds: int, with_paper: bool) -> None:
    print("== 1. Paper setting: G=3, U_g=5, N=6, T=10 s, C_rsv=0.25, start (-40,0), end (40,0) ==")
    methods = ["paper", "asm", "global"] if with_paper else ["asm", "global"]
    head = " ".join(f"{m + ' rate':>12} {m + ' ms':>10}" for m in methods)
    print(f"{'seed':>4} {head} {'upper':>10} {'global/ub':>9}")
    rows = []
    for seed in range(seeds):
        row: dict[str, Any] = {}
        for method in methods:
            rate, secs, ub = _plan(paper_request(seed, method=method))
            row[method] = (rate, secs)
            if method == "global":
                row["ub"] = ub
        rows.append(row)
        cells = " ".join(f"{row[m][0]:12.4f} {row[m][1] * 1e3:10.1f}" for m in methods)
        print(
            f"{seed:4d} {cells} {row['ub']:10.4f} {row['global'][0] / row['ub']:9.5f}", flush=True
        )
    g_times = [r["global"][1] for r in rows]
    print(f"global median solve time: {statistics.median(g_times) * 1e3:.1f} ms (target <= 100 ms)")
    close = sum(r["global"][0] >= 0.995 * r["ub"] for r in rows)
    print(f"global >= 99.5% of its upper bound: {close}/{len(rows)} seeds (target >= half)")
    above_asm = sum(r["global"][0] >= r["asm"][0] - 1e-9 for r in rows)
    gain_asm = statistics.mean(r["global"][0] / r["asm"][0] - 1 for r in rows) * 100
    print(f"global >= asm: {above_asm}/{len(rows)} seeds; mean gain {gain_asm:+.3f}%")
    if with_paper:
        above = sum(r["global"][0] >= r["paper"][0] - 1e-9 for r in rows)
        gain = statistics.mean(r["global"][0] / r["paper"][0] - 1 for r in rows) * 100
        speed = [r["paper"][1] / r["global"][1] for r in rows]
        print(f"global >= paper: {above}/{len(rows)} seeds; mean gain {gain:+.3f}%")
        print(
            "speed-up global vs paper on the same instances: "
            f"median {statistics.median(speed):.0f}x, "
            f"min {min(speed):.0f}x (target >= 50x); paper median "
            f"{statistics.median(r['paper'][1] for r in rows):.2f} s"
        )


def online(seeds: int) -> None:
    print("\n== 2. Online slot decision, in process (G=3, U_g=5, N=6, T=12 s) ==")
    for policy in ("greedy", "receding"):
        times = []
        for seed in range(seeds):
            problem = problem_from_request(paper_request(seed, slots=6, duration_s=12.0))
            config = OnlineConfig.from_problem(problem, policy=policy)
            users = [problem.users_m[0, g] for g in range(problem.n_groups)]
            q = config.start_m
            for n in range(1, config.slots + 1):
                started = time.perf_counter()
                q = decide(config, n, q, users).breaking_point_m
                times.append(time.perf_counter() - started)
        times_ms = np.array(times) * 1e3
        print(
            f"{policy:>9}: median {np.median(times_ms):.2f} ms, "
            f"p99 {np.percentile(times_ms, 99):.2f} ms "
            f"over {len(times)} decisions (target: median <= 5 ms)"
        )


def scale() -> None:
    print("\n== 3. Scale of global (G=4, U_g=10 unless stated) ==")
    print(f"{'N':>5} {'T s':>8} {'U_g':>4} {'seconds':>8} {'rate':>11} {'upper':>11} {'ratio':>8}")
    cases = [(n, 10.0, 10) for n in (10, 100, 1000)] + [
        (n, n * 10 / 6, 10) for n in (10, 100, 1000)
    ]
    cases += [(100, 10.0, u) for u in (5, 20, 40)]
    for n, duration, users in cases:
        rate, secs, ub = _plan(
            paper_request(0, groups=4, users=users, slots=n, duration_s=duration)
        )
        assert ub is not None
        print(
            f"{n:5d} {duration:8.1f} {users:4d} {secs:8.2f} "
            f"{rate:11.3f} {ub:11.3f} {rate / ub:8.5f}",
            flush=True,
        )
    print("target: N = 1000 in <= 5 s")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--no-paper", action="store_true", help="skip the slow paper method")
    parser.add_argument("--only", choices=("paper", "online", "scale"))
    args = parser.parse_args()
    if args.only in (None, "paper"):
        paper_setting(args.seeds, not args.no_paper)
    if args.only in (None, "online"):
        online(min(args.seeds, 10))
    if args.only in (None, "scale"):
        scale()


if __name__ == "__main__":
    main()
