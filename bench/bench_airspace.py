"""Airspace benchmark (issue 9): the paper's setting with a boundary and 3 no-fly zones.

    .venv/bin/python bench/bench_airspace.py             # 20 seeds
    .venv/bin/python bench/bench_airspace.py --seeds 5

The paper's setting (G=3, U_g=5, N=6, T=10 s, users uniform in a disk of 50 m,
start (-40, 0), end (40, 0)) with the boundary [-60, 60] x [-50, 50] m, a
margin of 1 m and three seeded zones across the straight line (a circle or a
quadrilateral of 4-7 m near x = -20, 0 and 20 m).  Printed:

1. ``global`` on every seed with and without the zones: total rate, solve
   time; then the median times and their ratio (target <= 2x), and the rate
   with zones beside the rate without them.
2. One online slot decision with the zones, in process, for both policies
   (target: median <= 5 ms), beside the same decisions without them; with
   ``--baseline DIR`` (``git archive REV planner | tar -x -C DIR``) also the
   older planner's decisions at the same states, alternately, and the ratios.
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

from bench_planner import kernels_ready, online_decisions

from planner import plan, problem_from_request
from tests.planner.conftest import paper_request


def zones(seed: int) -> dict[str, Any]:
    """Boundary, margin and 3 zones across the straight line (-40, 0) -> (40, 0)."""
    rng = np.random.default_rng(1000 + seed)
    no_fly: list[dict[str, Any]] = []
    for k, x in enumerate((-20.0, 0.0, 20.0)):
        cx, cy = x + rng.uniform(-3, 3), rng.uniform(-4, 4)
        r = rng.uniform(4, 7)
        if rng.uniform() < 0.5:
            no_fly.append({"name": f"z{k}", "center_m": [cx, cy], "radius_m": r})
        else:
            corners = [[-r, -r], [r, -0.8 * r], [0.9 * r, r], [-0.7 * r, 0.9 * r]]
            no_fly.append({"name": f"z{k}", "polygon_m": [[cx + a, cy + b] for a, b in corners]})
    return {
        "boundary_m": [[-60, -50], [60, -50], [60, 50], [-60, 50]],
        "no_fly": no_fly,
        "margin_m": 1.0,
    }


def offline(seeds: int) -> None:
    print("== 1. global, paper setting, with and without 3 zones across the line ==")
    print(f"{'seed':>4} {'rate':>10} {'ms':>8} {'rate zones':>11} {'ms zones':>9} {'ratio':>7}")
    rows = []
    for seed in range(seeds):
        out = []
        for airspace in (None, zones(seed)):
            request = paper_request(seed)
            if airspace is not None:
                request["airspace"] = airspace
            problem = problem_from_request(request)
            started, cpu = time.perf_counter(), time.process_time()
            result = plan(problem)
            out.append(
                (
                    result.total_rate_bps_hz,
                    time.perf_counter() - started,
                    time.process_time() - cpu,
                )
            )
        rows.append(out)
        (r0, t0, _), (r1, t1, _) = out
        print(
            f"{seed:4d} {r0:10.4f} {t0 * 1e3:8.1f} {r1:11.4f} {t1 * 1e3:9.1f} {r1 / r0:7.4f}",
            flush=True,
        )
    t_plain = statistics.median(r[0][1] for r in rows)
    t_zones = statistics.median(r[1][1] for r in rows)
    print(
        f"global median time: {t_plain * 1e3:.1f} ms without zones, {t_zones * 1e3:.1f} ms "
        f"with zones: {t_zones / t_plain:.2f}x (target <= 2x)"
    )
    c_plain = statistics.median(r[0][2] for r in rows)
    c_zones = statistics.median(r[1][2] for r in rows)
    print(
        f"global median CPU time (this process; steadier on a loaded machine): "
        f"{c_plain * 1e3:.1f} ms without zones, {c_zones * 1e3:.1f} ms with zones: "
        f"{c_zones / c_plain:.2f}x"
    )
    mean0 = statistics.mean(r[0][0] for r in rows)
    mean1 = statistics.mean(r[1][0] for r in rows)
    print(
        f"global rate over {len(rows)} seeds: mean {mean0:.4f} bit/s/Hz without zones, "
        f"{mean1:.4f} with zones ({(mean1 / mean0 - 1) * 100:+.2f}%)"
    )


def online(seeds: int, baseline_dir: str | None) -> None:
    print("\n== 2. Online slot decision, in process (G=3, U_g=5, N=6, T=12 s) ==")
    online_decisions(seeds, baseline_dir=baseline_dir, label=" no zones")
    online_decisions(
        seeds, zones, baseline_dir, target="median <= 5 ms (issue 9)", label=" with zones"
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--only", choices=("offline", "online"))
    parser.add_argument(
        "--baseline", metavar="DIR", help="an older planner to time online decisions against"
    )
    args = parser.parse_args()
    kernels_ready()
    if args.only in (None, "offline"):
        offline(args.seeds)
    if args.only in (None, "online"):
        online(min(args.seeds, 10), args.baseline)


if __name__ == "__main__":
    main()
