"""Peak memory and time of one solve per method and horizon; the largest N that fits a budget.

    .venv/bin/python bench/bench_memory.py                      # every method, budget 4 GiB
    .venv/bin/python bench/bench_memory.py --methods asm --slots 100,200,400
    .venv/bin/python bench/bench_memory.py --fit                # also print the fitted model

Each solve runs in a fresh child process (its peak RSS is the child's
``ru_maxrss``) under an address-space limit of ``--cap-gb`` so that a blow-up
cannot take the machine down; a child over the limit or over ``--timeout-s`` is
reported as such.  The instance is ``planner/examples/paper.json`` (G=3,
U_g=5, T=10 s) with ``horizon.slots`` changed, as in the report that filed
issue 13.  For each method the horizon doubles from ``--start`` until a solve
needs more than the budget (or fails, or times out); the table shows every
step, and the last line per method the largest N that fit, its time and
:func:`planner.resources.estimate_memory_bytes` beside the measurement.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner.resources import estimate_memory_bytes  # noqa: E402

CHILD = """
import json, resource, sys, time
cap = int(sys.argv[2])
resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
from planner import plan, problem_from_request
request = json.loads(sys.argv[1])
started = time.perf_counter()
plan(problem_from_request(request))
elapsed = time.perf_counter() - started
print(json.dumps({"elapsed_s": elapsed,
                  "max_rss_b": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}))
"""


def request_for(method: str, slots: int) -> dict[str, object]:
    request = json.loads((ROOT / "planner" / "examples" / "paper.json").read_text())
    request["horizon"]["slots"] = slots
    request["solver"] = {"method": method}
    return request


def measure(method: str, slots: int, cap_b: int, timeout_s: float) -> dict[str, object]:
    request = request_for(method, slots)
    started = time.perf_counter()
    try:
        done = subprocess.run(
            [sys.executable, "-c", CHILD, json.dumps(request), str(cap_b)],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            cwd=ROOT,
            check=False,
        )
    except subprocess.TimeoutExpired:
        return {"outcome": f"timeout > {timeout_s:g} s"}
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["?"])[-1]
        kind = "out of memory" if "MemoryError" in done.stderr else f"failed: {last[:60]}"
        return {"outcome": kind, "elapsed_s": time.perf_counter() - started}
    out: dict[str, object] = json.loads(done.stdout.strip().splitlines()[-1])
    out["outcome"] = "ok"
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--methods", default="asm,global,paper")
    parser.add_argument("--slots", help="comma-separated N (default: doubling from --start)")
    parser.add_argument("--start", type=int, default=50)
    parser.add_argument("--budget-gb", type=float, default=4.0)
    parser.add_argument("--cap-gb", type=float, default=5.0)
    parser.add_argument("--timeout-s", type=float, default=900.0)
    parser.add_argument("--max-slots", type=int, default=100_000)
    args = parser.parse_args()
    budget = int(args.budget_gb * 2**30)
    cap = int(args.cap_gb * 2**30)
    print(f"budget {args.budget_gb:g} GiB, child address-space cap {args.cap_gb:g} GiB")
    print(f"{'method':8} {'N':>7} {'outcome':>22} {'time_s':>9} {'peak_MiB':>9} {'est_MiB':>9}")
    for method in args.methods.split(","):
        fitted: tuple[int, float, int] | None = None
        slots_list = (
            [int(s) for s in args.slots.split(",")]
            if args.slots
            else [args.start * 2**k for k in range(30) if args.start * 2**k <= args.max_slots]
        )
        for slots in slots_list:
            est = estimate_memory_bytes(method, slots, 3, 5)
            row = measure(method, slots, cap, args.timeout_s)
            peak = row.get("max_rss_b")
            elapsed = row.get("elapsed_s")
            shown_time = "" if elapsed is None else f"{float(str(elapsed)):.2f}"
            shown_peak = "" if peak is None else f"{int(str(peak)) / 2**20:.0f}"
            print(
                f"{method:8} {slots:7d} {row['outcome']:>22} {shown_time:>9} "
                f"{shown_peak:>9} {est / 2**20:9.0f}",
                flush=True,
            )
            if row["outcome"] != "ok" or int(str(peak)) > budget:
                break
            fitted = (slots, float(str(elapsed)), int(str(peak)))
        if fitted is not None:
            slots, elapsed, peak = fitted
            print(
                f"-> {method}: largest measured N within {args.budget_gb:g} GiB: {slots} "
                f"({elapsed:.1f} s, peak {peak / 2**20:.0f} MiB)",
                flush=True,
            )
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    print(f"children's CPU time: {usage.ru_utime + usage.ru_stime:.0f} s")


if __name__ == "__main__":
    main()
