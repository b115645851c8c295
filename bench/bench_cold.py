"""Cold start (issue 22): what a fresh process pays before and for its first plan.

    .venv/bin/python bench/bench_cold.py               # 10 fresh processes per case
    .venv/bin/python bench/bench_cold.py --runs 5 --paper-seeds 2

Every figure comes from a fresh interpreter (a subprocess, never a thread), with the
kernels in numba's cache (``make warm``).  Per case (``global``, ``asm`` on the bundled
example; one ``greedy`` and one ``receding`` online decision), over ``--runs`` processes,
min / median / max of

* ``import``: ``from planner import ...`` (wall),
* ``first``: the first plan's (or decision's) wall time in the process, and for plans
  its ``solve_time_s`` and ``kernel_load_s`` (the kernels loaded from the cache),
* ``second``: the second one in the same process,
* ``process``: the whole process, wall and CPU (user + system; a loaded machine
  inflates wall time, not CPU time),
* ``cli``: ``skycast plan planner/examples/paper.json`` (with the method), wall and CPU.

Then the warm in-process figures of ``bench/bench_planner.py`` measured in this run
(this process, after :func:`planner.warm_up`): the same example, and ``global``'s
median over the paper setting's seeds; and the ratio of each cold figure to them.
Then ``global`` against ``paper`` through the CLI on the same instances (seeds not in
the suite), as a user sees it: ``solve_time_s`` and wall time of each call.  Last,
``--no-cache-runs`` fresh processes whose kernels must compile (an empty
``NUMBA_CACHE_DIR`` of their own): what a process with no writable cache pays on every
start (``kernel_load_s``), and that it plans the same.

The first lines say what the figures depend on besides the load: numba's version and
cache location, whether the C extension (planner/_native.pyx) was built, which kernel
path ``skycast plan`` took on the example (C extension / numba / numpy) and whether its
process imported numba, and whether the project's byte-code is written (where
``PYTHONDONTWRITEBYTECODE`` is set and ``make warm`` has not written it, every process
compiles the planner's and the CLI's sources first, about 0.2 s).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

EXAMPLE = ROOT / "planner" / "examples" / "paper.json"

#: One fresh process: import, then the first and second plan (or online decision).
_WORKER = r"""
import json, sys, time
started = time.perf_counter()
case = sys.argv[1]
if case.startswith("online-"):
    from planner import OnlineConfig, decide, problem_from_request
else:
    from planner import plan, problem_from_request
imported = time.perf_counter()
request = json.loads(open(sys.argv[2]).read())
out = {"import_s": imported - started}
if case.startswith("online-"):
    problem = problem_from_request(request)
    config = OnlineConfig.from_problem(problem, policy=case.split("-", 1)[1])
    users = [problem.users_m[0, g] for g in range(problem.n_groups)]
    for key in ("first", "second"):
        t = time.perf_counter()
        decide(config, 1, config.start_m, users)
        out[key + "_wall_s"] = time.perf_counter() - t
else:
    request.setdefault("solver", {})["method"] = case
    for key in ("first", "second"):
        t = time.perf_counter()
        result = plan(problem_from_request(request))
        out[key + "_wall_s"] = time.perf_counter() - t
        out[key + "_solve_s"] = result.solve_time_s
        out[key + "_load_s"] = result.kernel_load_s
print(json.dumps(out))
"""

CASES = ("global", "asm", "online-greedy", "online-receding")


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _run(argv: list[str]) -> tuple[str, float, float]:
    """Run a fresh process; its standard output, wall time and CPU time."""
    cpu, started = _children_cpu(), time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, check=False)
    wall, cpu = time.perf_counter() - started, _children_cpu() - cpu
    if done.returncode != 0:
        raise RuntimeError(f"{argv[:4]} failed: {done.stderr.strip()[-500:]}")
    return done.stdout, wall, cpu


def cli(request_file: Path, method: str | None = None) -> tuple[dict[str, Any], float, float]:
    """``skycast plan FILE`` in a fresh process (the method set in a copy of the file)."""
    if method is not None:
        request = json.loads(request_file.read_text())
        request.setdefault("solver", {})["method"] = method
        with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as handle:
            json.dump(request, handle)
        request_file = Path(handle.name)
    try:
        out, wall, cpu = _run([sys.executable, "-m", "service", "plan", str(request_file)])
    finally:
        if method is not None:
            request_file.unlink()
    return json.loads(out), wall, cpu


def _stats(values: list[float], scale: float = 1e3) -> str:
    if not values:
        return f"{'-':>24}"
    return (
        f"{min(values) * scale:7.1f} {statistics.median(values) * scale:8.1f} "
        f"{max(values) * scale:7.1f}"
    )


def cold(runs: int) -> dict[str, dict[str, list[float]]]:
    print(f"== fresh processes: {runs} per case; ms as min / median / max ==")
    rows: dict[str, dict[str, list[float]]] = {}
    header = f"{'case':>16} {'figure':>22} {'min':>7} {'median':>8} {'max':>7}"
    print(header)
    for case in CASES:
        figures: dict[str, list[float]] = {}
        for _ in range(runs):  # the cases alternate per run: the same machine load for each
            out, wall, cpu = _run([sys.executable, "-c", _WORKER, case, str(EXAMPLE)])
            for key, value in json.loads(out.strip().splitlines()[-1]).items():
                figures.setdefault(key, []).append(value)
            figures.setdefault("process_wall_s", []).append(wall)
            figures.setdefault("process_cpu_s", []).append(cpu)
            if not case.startswith("online-"):
                result, wall, cpu = cli(EXAMPLE, case)
                figures.setdefault("cli_wall_s", []).append(wall)
                figures.setdefault("cli_cpu_s", []).append(cpu)
                figures.setdefault("cli_solve_s", []).append(result["solve_time_s"])
                figures.setdefault("cli_load_s", []).append(result.get("kernel_load_s", 0.0))
        rows[case] = figures
        for key, values in figures.items():
            print(f"{case:>16} {key:>22} {_stats(values)}", flush=True)
    return rows


def warm(seeds: int) -> dict[str, float]:
    """The warm in-process figures (bench_planner's way: this process, after warm_up)."""
    import numpy as np
    from bench_planner import _plan, kernels_ready

    from planner import OnlineConfig, decide, problem_from_request
    from tests.planner.conftest import paper_request

    kernels_ready()
    example = json.loads(EXAMPLE.read_text())
    out: dict[str, float] = {}
    for method in ("global", "asm"):
        request = dict(example, solver={**example.get("solver", {}), "method": method})
        _plan(request)
        out[method] = statistics.median(_plan(request)[1] for _ in range(10))
    problem = problem_from_request(example)
    for policy in ("greedy", "receding"):
        config = OnlineConfig.from_problem(problem, policy=policy)
        users = [problem.users_m[0, g] for g in range(problem.n_groups)]
        decide(config, 1, config.start_m, users)
        times = []
        for _ in range(20):
            t = time.perf_counter()
            decide(config, 1, config.start_m, users)
            times.append(time.perf_counter() - t)
        out[f"online-{policy}"] = float(np.median(times))
    out["global paper setting"] = statistics.median(
        _plan(paper_request(seed, method="global"))[1] for seed in range(seeds)
    )
    return out


def ratios(rows: dict[str, dict[str, list[float]]], warm_s: dict[str, float]) -> None:
    print("\n== warm in-process (this run, after warm_up; bench_planner's figures) ==")
    for case, secs in warm_s.items():
        print(f"{case:>22}: {secs * 1e3:8.2f} ms")
    print("\n== cold / warm, medians ==")
    for case, figures in rows.items():
        base = warm_s[case]
        first = statistics.median(figures.get("first_solve_s", figures["first_wall_s"]))
        parts = [
            f"first {'solve_time_s' if 'first_solve_s' in figures else 'wall'} x{first / base:.2f}"
        ]
        if "first_solve_s" in figures:
            load_and_solve = statistics.median(figures["first_wall_s"]) / base
            parts.append(f"first wall (load + solve) x{load_and_solve:.1f}")
        parts.append(f"second x{statistics.median(figures['second_wall_s']) / base:.2f}")
        if "cli_wall_s" in figures:
            parts.append(f"CLI wall x{statistics.median(figures['cli_wall_s']) / base:.0f}")
        print(f"{case:>16}: " + ", ".join(parts))
    g = rows["global"]
    print(
        "\ntargets (issue 22): first global solve_time_s median "
        f"{statistics.median(g['first_solve_s']) * 1e3:.1f} ms (<= 20 ms); "
        f"skycast plan paper.json median {statistics.median(g['cli_wall_s']):.2f} s wall, "
        f"{statistics.median(g['cli_cpu_s']):.2f} s CPU (<= 0.6 s)"
    )


def global_vs_paper(seeds: int) -> None:
    from tests.planner.conftest import paper_request

    print(f"\n== global vs paper through skycast plan, seeds 100..{100 + seeds - 1} ==")
    print(f"{'seed':>4} {'method':>7} {'solve_time_s':>12} {'kernel_load_s':>13} {'wall s':>7}")
    solve: dict[str, list[float]] = {"global": [], "paper": []}
    wall: dict[str, list[float]] = {"global": [], "paper": []}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(100, 100 + seeds):
            for method in ("global", "paper"):
                path = Path(tmp) / f"{method}-{seed}.json"
                path.write_text(json.dumps(paper_request(seed, method=method)))
                result, secs, _ = cli(path)
                solve[method].append(result["solve_time_s"])
                wall[method].append(secs)
                print(
                    f"{seed:4d} {method:>7} {result['solve_time_s']:12.4f} "
                    f"{result.get('kernel_load_s', 0.0):13.3f} {secs:7.2f}",
                    flush=True,
                )
    per_seed = [p / g for p, g in zip(solve["paper"], solve["global"], strict=True)]
    print(
        "paper / global, solve_time_s: medians "
        f"x{statistics.median(solve['paper']) / statistics.median(solve['global']):.0f} "
        f"(target >= 300x), per seed min x{min(per_seed):.0f}; wall per call: medians "
        f"x{statistics.median(wall['paper']) / statistics.median(wall['global']):.1f}"
    )


def environment() -> None:
    """What the figures depend on besides the machine's load."""
    import importlib.util

    import numba

    from planner import _jit

    sources = [
        path
        for package in ("planner", "service")
        for path in (ROOT / package).rglob("*.py")
        if "__pycache__" not in path.parts
    ]
    stale = 0
    for path in sources:
        cached = Path(importlib.util.cache_from_source(str(path)))
        if not cached.exists() or cached.stat().st_mtime < path.stat().st_mtime:
            stale = stale + 1
    cache = os.environ.get("NUMBA_CACHE_DIR") or "beside the sources (__pycache__)"
    print(
        f"numba {numba.__version__}, cache {cache}; PYTHONDONTWRITEBYTECODE="
        f"{os.environ.get('PYTHONDONTWRITEBYTECODE', '')!r}; byte-code missing or older than "
        f"its source: {stale} of {len(sources)} planner/service modules"
        + (" (make warm writes it)" if stale else "")
    )
    native = "built and imported" if _jit.NATIVE else "not available (numba serves every kernel)"
    print(f"C extension planner._native: {native}")


#: ``skycast plan FILE -o OUT`` as the console script runs it, then (on stderr) which
#: kernel path the plan's kernels took and whether the process imported numba.
_CLI_PATH = r"""
import json, sys
from service.cli import main
sys.argv = ["skycast", "plan", sys.argv[1], "-o", sys.argv[2]]
try:
    main()
except SystemExit as stop:
    if stop.code:
        raise
from planner import _jit
names = sys.modules["planner.plan"].GLOBAL_KERNELS
print(json.dumps({"path": _jit.path(names), "numba": "numba" in sys.modules}), file=sys.stderr)
"""


def kernel_path() -> None:
    """Which kernels ``skycast plan`` ran on the example (``global``) and whether its
    process imported numba (issue 22: the C extension serves a plain global plan)."""
    with tempfile.TemporaryDirectory() as tmp:
        done = subprocess.run(
            [sys.executable, "-c", _CLI_PATH, str(EXAMPLE), str(Path(tmp) / "out.json")],
            capture_output=True, text=True, cwd=ROOT, check=True,
        )  # fmt: skip
    seen = json.loads(done.stderr.strip().splitlines()[-1])
    print(
        f"kernel path of skycast plan (global, the example): {seen['path']}; "
        f"numba imported in that process: {'yes' if seen['numba'] else 'no'}"
    )


def no_cache(runs: int) -> None:
    """Fresh processes whose kernels compile: an empty cache directory of their own."""
    if runs <= 0:
        return
    print(
        f"\n== without a cache: {runs} fresh process(es), global, numba's kernels compiled "
        "where it runs any (the C extension needs no cache) =="
    )
    example = json.loads(EXAMPLE.read_text())
    with tempfile.TemporaryDirectory() as tmp:
        for run in range(runs):
            env = {**os.environ, "NUMBA_CACHE_DIR": str(Path(tmp) / f"cache{run}")}
            cpu, started = _children_cpu(), time.perf_counter()
            done = subprocess.run(
                [sys.executable, "-m", "service", "plan", str(EXAMPLE)],
                capture_output=True, text=True, cwd=ROOT, env=env, check=True,
            )  # fmt: skip
            wall, cpu = time.perf_counter() - started, _children_cpu() - cpu
            result = json.loads(done.stdout)
            print(
                f"skycast plan: {wall:.1f} s wall, {cpu:.1f} s CPU; kernel_load_s "
                f"{result.get('kernel_load_s', 0.0):.1f}, solve_time_s "
                f"{result['solve_time_s'] * 1e3:.1f} ms; total_rate_bps_hz "
                f"{result['total_rate_bps_hz']!r}"
            )
    print(f"(example's method {example.get('solver', {}).get('method', 'global')!r})")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--runs", type=int, default=10, help="fresh processes per case")
    parser.add_argument("--seeds", type=int, default=10, help="warm paper-setting seeds")
    parser.add_argument("--paper-seeds", type=int, default=3, help="CLI global vs paper")
    parser.add_argument(
        "--no-cache-runs", type=int, default=1, help="processes that compile (0: none)"
    )
    args = parser.parse_args()
    load = os.getloadavg()
    print(f"load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f} on {os.cpu_count()} cores")
    environment()
    kernel_path()
    rows = cold(args.runs)
    ratios(rows, warm(args.seeds))
    if args.paper_seeds:
        global_vs_paper(args.paper_seeds)
    no_cache(args.no_cache_runs)
    load = os.getloadavg()
    print(f"\nload average at the end {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}")


if __name__ == "__main__":
    main()
