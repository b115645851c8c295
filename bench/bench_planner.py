"""Planner benchmark: the figures issues 2 and 11 ask for, printed as tables.

    .venv/bin/python bench/bench_planner.py            # everything (slow: `paper`)
    .venv/bin/python bench/bench_planner.py --seeds 5  # fewer instances
    # before/after in one run: a checkout of the older planner, timed alternately
    git archive 51eae5c planner | tar -x -C /tmp/base
    .venv/bin/python bench/bench_planner.py --baseline /tmp/base

1. The paper's setting (G=3, U_g=5, N=6, T=10 s, users uniform in a disk of
   50 m, start (-40, 0), end (40, 0)), one instance per seed: per method the
   total rate and solve time, ``global``'s certified upper bound and
   ``optimality_gap``; then the summary the issues' targets are stated in.
   The same with U_g=10 (``global`` and ``asm``).
2. One online slot decision, in process, for both policies.
4. (issue 21) Kinematics: global and asm with A and J vs without (time ratio,
   rate given up, path-averaged over breaking-point rate), and online decisions
   with kinematics (median time).  ``--only kinematics`` runs just this.
5. (issue 21) ``rate_model: path`` with kinematics: the path-averaged total of the
   search on the curve against the breaking-point plan's trajectory with the path
   powers chosen again (what ``path`` did before), per seed, and the time of both.
   ``--only path`` runs just this.
3. Scale of ``global``: N = 10, 100, 1000 slots with G=4, U_g=10, both with
   the horizon fixed (T = 10 s, slots get shorter) and with the slot length
   fixed (T = N * 10/6 s); then users per group at N = 100.

With ``--twins`` the baseline is this planner with its compiled kernels off
(``SKYCAST_JIT=0``): what numba buys, in one run.  With ``--baseline DIR``
every ``global`` instance is also solved by the
planner package found in DIR (a subprocess, called alternately with this
one, so that both see the same machine load) and the ratios are printed;
so is every online decision, at the same state (previous point, users) as
this run's, with the change of the slot's rate.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner import OnlineConfig, _jit, decide, plan, problem_from_request, warm_up
from planner.model import normalised_gains
from planner.online.receding import lattice_receding_plan, receding_plan_free
from planner.power import slot_scorer
from tests.planner.conftest import paper_request

Row = dict[str, Any]

#: The baseline worker: one request per line in, one result per line out.
_WORKER = """
import json, sys, time
import planner
from planner import plan, problem_from_request
getattr(planner, "warm_up", lambda: 0.0)()
for line in sys.stdin:
    request = json.loads(line)
    started, cpu = time.perf_counter(), time.process_time()
    result = plan(problem_from_request(request))
    elapsed, cpu = time.perf_counter() - started, time.process_time() - cpu
    print(json.dumps([result.total_rate_bps_hz, elapsed, result.upper_bound_bps_hz, cpu]),
          flush=True)
"""


def kernels_ready() -> None:
    """Compile or load the planner's kernels before anything is timed, and say so."""
    if not _jit.enabled():
        print(f"compiled kernels: off ({_jit.ENV}=0 or numba missing): the numpy twins run")
        return
    print(f"compiled kernels: on, ready in {warm_up():.1f} s (compiled or loaded from the cache)")


#: Extra environment of the baseline workers (``--twins``: this planner, kernels off).
BASELINE_ENV: dict[str, str] = {}


class Baseline:
    """An older planner in a subprocess (``PYTHONPATH=DIR``)."""

    def __init__(self, directory: str, script: str = _WORKER) -> None:
        env = dict(os.environ, PYTHONPATH=directory, **BASELINE_ENV)
        self.proc = subprocess.Popen(
            [sys.executable, "-c", script],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
            cwd=directory,
        )

    def plan(self, request: dict[str, Any]) -> tuple[float, float, float | None, float]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        rate, secs, bound, cpu = json.loads(self.proc.stdout.readline())
        return float(rate), float(secs), bound, float(cpu)

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        self.proc.wait(timeout=30)


def _plan(request: dict[str, Any]) -> tuple[float, float, float | None, float]:
    """Total rate, wall time (s), bound, CPU time of this process (s)."""
    started, cpu = time.perf_counter(), time.process_time()
    result = plan(problem_from_request(request))
    return (
        result.total_rate_bps_hz,
        time.perf_counter() - started,
        result.upper_bound_bps_hz,
        time.process_time() - cpu,
    )


def _gap(rate: float, bound: float | None) -> float:
    return float("nan") if bound is None else (bound - rate) / bound


def paper_setting(
    seeds: int, users: int, methods: list[str], baseline: Baseline | None
) -> list[Row]:
    print(
        f"\n== 1. Paper setting: G=3, U_g={users}, N=6, T=10 s, C_rsv=0.25, "
        "start (-40,0), end (40,0) =="
    )
    print(
        f"{'seed':>4} {'method':>8} {'rate':>10} {'bound':>10} {'gap %':>8} {'ms':>9} {'cpu ms':>9}"
        + (f" {'before ms':>9} {'before rate':>11} {'before gap %':>12}" if baseline else "")
    )
    rows: list[Row] = []
    for seed in range(seeds):
        row: Row = {}
        for method in methods:
            request = paper_request(seed, users=users, method=method)
            if method == "global" and baseline is not None:
                row["before"] = baseline.plan(request)
            rate, secs, bound, cpu = _plan(request)
            row[method] = (rate, secs, bound, cpu)
            line = (
                f"{seed:4d} {method:>8} {rate:10.4f} "
                + (
                    f"{bound:10.4f} {_gap(rate, bound) * 100:8.4f}"
                    if bound
                    else f"{'-':>10} {'-':>8}"
                )
                + f" {secs * 1e3:9.1f} {cpu * 1e3:9.1f}"
            )
            if method == "global" and "before" in row:
                b_rate, b_secs, b_bound, _ = row["before"]
                line += f" {b_secs * 1e3:9.1f} {b_rate:11.4f} {_gap(b_rate, b_bound) * 100:12.4f}"
            print(line, flush=True)
        rows.append(row)
    _summary(rows, methods)
    return rows


def _summary(rows: list[Row], methods: list[str]) -> None:
    g_times = [r["global"][1] for r in rows]
    g_cpu = [r["global"][3] for r in rows]
    gaps = np.array([_gap(r["global"][0], r["global"][2]) for r in rows]) * 100
    print(
        f"global median solve time: {statistics.median(g_times) * 1e3:.1f} ms wall "
        f"(target <= 20 ms), {statistics.median(g_cpu) * 1e3:.1f} ms CPU"
    )
    print(
        "global optimality_gap: "
        f"max {gaps.max():.4f} %, median {np.median(gaps):.4f} %, "
        f"quartiles {np.percentile(gaps, 25):.4f} / {np.percentile(gaps, 75):.4f} %; "
        f"<= 0.5 %: {(gaps <= 0.5).sum()}/{len(rows)} (target all), "
        f"<= 0.1 %: {(gaps <= 0.1).sum()}/{len(rows)} (target >= half)"
    )
    if "asm" in methods:
        above_asm = sum(r["global"][0] >= r["asm"][0] - 1e-9 for r in rows)
        gain_asm = statistics.mean(r["global"][0] / r["asm"][0] - 1 for r in rows) * 100
        shortfall = max(r["asm"][0] - r["global"][0] for r in rows)
        trail = (
            f"; the others trail asm by at most {shortfall:.2g} bit/s/Hz "
            f"({shortfall / min(r['asm'][0] for r in rows):.1g} relative)"
            if above_asm < len(rows)
            else ""
        )
        print(
            f"global >= asm: {above_asm}/{len(rows)} seeds (within 1e-9){trail}; "
            f"mean gain {gain_asm:+.3f}%"
        )
    if "paper" in methods:
        above = sum(r["global"][0] >= r["paper"][0] - 1e-9 for r in rows)
        gain = statistics.mean(r["global"][0] / r["paper"][0] - 1 for r in rows) * 100
        paper_median = statistics.median(r["paper"][1] for r in rows)
        per_seed = [r["paper"][1] / r["global"][1] for r in rows]
        print(f"global >= paper: {above}/{len(rows)} seeds; mean gain {gain:+.3f}%")
        print(
            "speed-up global vs paper on the same instances: "
            f"medians {paper_median / statistics.median(g_times):.0f}x (target >= 300x), "
            f"per seed median {statistics.median(per_seed):.0f}x, min {min(per_seed):.0f}x; "
            f"paper median {paper_median:.2f} s"
        )
    if rows and "before" in rows[0]:
        before_t = [r["before"][1] for r in rows]
        before_cpu = [r["before"][3] for r in rows]
        lower = sum(r["global"][0] < r["before"][0] - 1e-9 for r in rows)
        ratio = [r["before"][1] / r["global"][1] for r in rows]
        print(
            "global before/after (same run, alternating): median time "
            f"{statistics.median(before_t) * 1e3:.1f} -> {statistics.median(g_times) * 1e3:.1f} ms "
            f"(x{statistics.median(before_t) / statistics.median(g_times):.2f}; per seed "
            f"min x{min(ratio):.2f}, max x{max(ratio):.2f}); seeds with a lower rate than "
            f"before: {lower}/{len(rows)}; median CPU {statistics.median(before_cpu) * 1e3:.1f} "
            f"-> {statistics.median(g_cpu) * 1e3:.1f} ms"
        )
        _rate_changes([(r["global"][0], r["before"][0]) for r in rows], "seeds")
        before_gaps = np.array([_gap(r["before"][0], r["before"][2]) for r in rows]) * 100
        print(
            f"gap before: max {before_gaps.max():.4f} %, median {np.median(before_gaps):.4f} %, "
            f"<= 0.5 %: {(before_gaps <= 0.5).sum()}/{len(rows)}"
        )


def _rate_changes(pairs: list[tuple[float, float]], what: str) -> None:
    """(after, before) totals: the largest relative decrease and the counts beyond 1e-9."""
    change = np.array([(after - before) / abs(before) for after, before in pairs])
    print(
        "total rate vs before, (after - before) / before: largest decrease "
        f"{max(0.0, -float(change.min())):.2e}, "
        f"largest increase {max(0.0, float(change.max())):.2e}; "
        f"{what} lower by > 1e-9: {(change < -1e-9).sum()}/{len(change)}, "
        f"higher by > 1e-9: {(change > 1e-9).sum()}/{len(change)}"
    )


#: The online baseline worker: one decision per line in (the request only the first time a
#: session key is seen), its wall and CPU time, total rate and breaking point out.
_ONLINE_WORKER = """
import json, sys, time
import numpy as np
import planner
from planner import OnlineConfig, decide, problem_from_request
getattr(planner, "warm_up", lambda: 0.0)()
sessions = {}
for line in sys.stdin:
    msg = json.loads(line)
    if msg["key"] not in sessions:
        problem = problem_from_request(msg["request"])
        config = OnlineConfig.from_problem(problem, policy=msg["policy"])
        users = [problem.users_m[0, g] for g in range(problem.n_groups)]
        decide(config, 1, config.start_m, users)  # warm the per-process caches
        sessions[msg["key"]] = (config, users)
    config, users = sessions[msg["key"]]
    q = np.array(msg["q"], dtype=np.float64)
    started, cpu = time.perf_counter(), time.process_time()
    d = decide(config, msg["slot"], q, users)
    elapsed, cpu = time.perf_counter() - started, time.process_time() - cpu
    print(json.dumps([elapsed, cpu, d.total_rate_bps_hz]), flush=True)
"""


class OnlineBaseline(Baseline):
    """Online decisions of an older planner in a subprocess, at states this run gives it."""

    def __init__(self, directory: str) -> None:
        super().__init__(directory, _ONLINE_WORKER)
        self.seen: set[str] = set()

    def decide(
        self, key: str, request: dict[str, Any], policy: str, slot: int, q: np.ndarray
    ) -> tuple[float, float, float]:
        """Wall time, CPU time and total rate of the baseline's decision at this state."""
        assert self.proc.stdin is not None and self.proc.stdout is not None
        msg: dict[str, Any] = {"key": key, "policy": policy, "slot": slot, "q": q.tolist()}
        if key not in self.seen:
            msg["request"] = request
            self.seen.add(key)
        self.proc.stdin.write(json.dumps(msg) + "\n")
        self.proc.stdin.flush()
        wall, cpu, rate = json.loads(self.proc.stdout.readline())
        return float(wall), float(cpu), float(rate)


def online_decisions(
    seeds: int,
    airspace: Callable[[int], dict[str, Any]] | None = None,
    baseline_dir: str | None = None,
    target: str = "median <= 1 ms, p99 <= 3 ms",
    label: str = "",
) -> None:
    """Time one online slot decision per state of each flight, for both policies.

    With ``baseline_dir`` the older planner decides at every same state right after
    this one (alternately, so that both see the same load): time ratios and the
    change of the slot's total rate are printed.  For ``receding`` without zones,
    the planned horizon value of :func:`planner.online.receding.receding_plan_free` is
    compared with the offline search's plan from the same state.
    """
    baseline = OnlineBaseline(baseline_dir) if baseline_dir else None
    try:
        for policy in ("greedy", "receding"):
            rows = _online_policy(seeds, policy, airspace, baseline)
            _online_summary(f"{policy}{label}", rows, baseline is not None, target)
            if policy == "receding" and airspace is None:
                _receding_quality(seeds)
    finally:
        if baseline is not None:
            baseline.close()


def _online_policy(
    seeds: int,
    policy: str,
    airspace: Callable[[int], dict[str, Any]] | None,
    baseline: OnlineBaseline | None,
) -> list[tuple[float, float, float, tuple[float, float, float] | None]]:
    rows: list[tuple[float, float, float, tuple[float, float, float] | None]] = []
    for seed in range(seeds):
        request = paper_request(seed, slots=6, duration_s=12.0)
        if airspace is not None:
            request["airspace"] = airspace(seed)
        problem = problem_from_request(request)
        config = OnlineConfig.from_problem(problem, policy=policy)
        users = [problem.users_m[0, g] for g in range(problem.n_groups)]
        # Warm the per-process caches (with zones: the geometry and graph, built once per
        # session and process; the first decision of a session pays for them).
        decide(config, 1, config.start_m, users)
        q = config.start_m
        for n in range(1, config.slots + 1):
            started, cpu = time.perf_counter(), time.process_time()
            decision = decide(config, n, q, users)
            wall, cpu = time.perf_counter() - started, time.process_time() - cpu
            before = (
                None
                if baseline is None
                else baseline.decide(f"{policy}-{seed}", request, policy, n, q)
            )
            rows.append((wall, cpu, decision.total_rate_bps_hz, before))
            q = decision.breaking_point_m
    return rows


def _online_summary(
    policy: str,
    rows: list[tuple[float, float, float, tuple[float, float, float] | None]],
    with_baseline: bool,
    target: str,
) -> None:
    wall = np.array([r[0] for r in rows]) * 1e3
    cpu = np.array([r[1] for r in rows]) * 1e3
    print(
        f"{policy:>9}: median {np.median(wall):.2f} ms, "
        f"p99 {np.percentile(wall, 99):.2f} ms wall; "
        f"CPU median {np.median(cpu):.2f} ms, p99 {np.percentile(cpu, 99):.2f} ms; "
        f"over {len(rows)} decisions (target: {target})"
    )
    if not with_baseline:
        return
    b_wall = np.array([r[3][0] for r in rows if r[3] is not None]) * 1e3
    b_cpu = np.array([r[3][1] for r in rows if r[3] is not None]) * 1e3
    change = np.array([(r[2] - r[3][2]) / abs(r[3][2]) for r in rows if r[3] is not None])
    print(
        f"{'before':>9}: median {np.median(b_wall):.2f} ms, "
        f"p99 {np.percentile(b_wall, 99):.2f} ms wall; CPU median {np.median(b_cpu):.2f} ms; "
        f"ratio of medians x{np.median(b_wall) / np.median(wall):.2f} wall, "
        f"x{np.median(b_cpu) / np.median(cpu):.2f} CPU, of p99 "
        f"x{np.percentile(b_wall, 99) / np.percentile(wall, 99):.2f}"
    )
    print(
        f"{'':>9}  slot rate at the same state, (after - before) / before: "
        f"min {change.min():+.2e}, median {np.median(change):+.2e}, max {change.max():+.2e}; "
        f"lower by > 1e-9: {(change < -1e-9).sum()}/{len(change)}, "
        f"higher by > 1e-9: {(change > 1e-9).sum()}/{len(change)}"
    )


def _receding_quality(seeds: int) -> None:
    """Planned horizon value (sum of slot values) of the receding plan against the offline
    search's plan (lattice DP and tube, the receding decision before), per flight state."""
    change: list[float] = []
    for seed in range(seeds):
        problem = problem_from_request(paper_request(seed, slots=6, duration_s=12.0))
        config = OnlineConfig.from_problem(problem, policy="receding")
        users_m, present = problem.users_m[0], problem.present[0]
        score = slot_scorer(config.min_rate_bps_hz, config.max_power_w)
        q = config.start_m
        for n in range(1, config.slots - 1):  # one slot before the end both are the greedy
            plans = [
                receding_plan_free(config, n, q, users_m, present),
                lattice_receding_plan(config, n, q, users_m, present),
            ]
            if all(p is not None for p in plans):
                after, before = (
                    float(
                        score(
                            normalised_gains(
                                p[1:-1],
                                users_m[None],
                                present[None],
                                config.altitude_m,
                                config.gamma0,
                                config.channel_model,
                            )
                        ).sum()
                    )
                    for p in plans
                    if p is not None
                )
                change.append((after - before) / abs(before))
            q = decide(config, n, q, list(users_m)).breaking_point_m
    if change:
        c = np.array(change)
        print(
            f"{'':>9}  receding planned horizon value vs the offline search's plan, same state: "
            f"min {c.min():+.2e}, median {np.median(c):+.2e}, mean {c.mean():+.2e}, "
            f"max {c.max():+.2e}; lower by > 1e-6: {(c < -1e-6).sum()}, "
            f"higher by > 1e-6: {(c > 1e-6).sum()} of {len(c)}"
        )


def online(seeds: int, baseline_dir: str | None = None) -> None:
    print("\n== 2. Online slot decision, in process (G=3, U_g=5, N=6, T=12 s) ==")
    online_decisions(seeds, baseline_dir=baseline_dir)


def scale(baseline: Baseline | None) -> None:
    print("\n== 3. Scale of global (G=4, U_g=10 unless stated) ==")
    print(
        f"{'N':>5} {'T s':>8} {'U_g':>4} {'seconds':>8} {'rate':>11} {'upper':>11} {'ratio':>8}"
        + (f" {'before s':>9} {'before rate':>11}" if baseline else "")
    )
    cases = [(n, 10.0, 10) for n in (10, 100, 1000)] + [
        (n, n * 10 / 6, 10) for n in (10, 100, 1000)
    ]
    cases += [(100, 10.0, u) for u in (5, 20, 40)]
    pairs: list[tuple[float, float]] = []
    for n, duration, users in cases:
        request = paper_request(0, groups=4, users=users, slots=n, duration_s=duration)
        before = baseline.plan(request) if baseline is not None else None
        rate, secs, ub, _ = _plan(request)
        assert ub is not None
        line = (
            f"{n:5d} {duration:8.1f} {users:4d} {secs:8.2f} "
            f"{rate:11.3f} {ub:11.3f} {rate / ub:8.5f}"
        )
        if before is not None:
            line += f" {before[1]:9.2f} {before[0]:11.3f}"
            pairs.append((rate, before[0]))
        print(line, flush=True)
    if pairs:
        _rate_changes(pairs, "cases")
    print("target: N = 1000, G = 4, U_g = 10, T = 10 s in <= 1 s")


def kinematics(seeds: int) -> None:
    """Issue 21: planning with kinematics vs without, and online decisions with kinematics."""
    print("\n== 4. Kinematics (issue 21): G=3, U_g=5, N=6, T=20 s, A 2.5 m/s^2, J 5 m/s^3 ==")
    print(
        f"{'method':>7} {'seeds':>5} {'median s':>9} {'kin median s':>13} {'ratio':>6} "
        f"{'rate loss':>10} {'path/bp':>8}"
    )
    for method in ("global", "asm"):
        plain_s, kin_s, loss, path = [], [], [], []
        for seed in range(seeds):
            request = paper_request(seed, slots=6, duration_s=20.0, method=method)
            kin = json.loads(json.dumps(request))
            kin["uav"].update({"max_accel_mps2": 2.5, "max_jerk_mps3": 5.0})
            base = plan(problem_from_request(request))  # warm (and the reference)
            started = time.perf_counter()
            plan(problem_from_request(request))
            plain_s.append(time.perf_counter() - started)
            started = time.perf_counter()
            result = plan(problem_from_request(kin))
            kin_s.append(time.perf_counter() - started)
            loss.append(1.0 - result.total_rate_bps_hz / base.total_rate_bps_hz)
            assert result.kinematic is not None
            path.append(float(result.kinematic.path_rates_bps_hz.sum()) / result.total_rate_bps_hz)
        a, b = statistics.median(plain_s), statistics.median(kin_s)
        print(
            f"{method:>7} {seeds:5d} {a:9.4f} {b:13.4f} {b / a:6.2f} "
            f"{statistics.mean(loss):10.2%} {statistics.mean(path):8.4f}"
        )
    print("target: kinematics cost <= 2x the time without (ratio of medians, warm, in process)")
    for policy in ("greedy", "receding"):
        figures = {}
        for kinematic in (False, True):
            times: list[float] = []
            for seed in range(seeds):
                request = paper_request(seed, slots=6, duration_s=20.0)
                request.pop("solver")
                request["policy"] = policy
                if kinematic:
                    request["uav"].update({"max_accel_mps2": 2.5, "max_jerk_mps3": 5.0})
                config = OnlineConfig.from_request(request)
                users = [np.array([u["position_m"] for u in g["users"]]) for g in request["groups"]]
                for timed in (False, True):  # the second pass is timed (warm)
                    q, v, acc = config.start_m, None, None
                    for n in range(1, config.slots + 1):
                        started = time.perf_counter()
                        d = decide(config, n, q, users, v, acc)
                        elapsed = time.perf_counter() - started
                        q, v, acc = d.breaking_point_m, d.velocity_mps, d.acceleration_mps2
                        if timed:
                            times.append(elapsed)
            figures[kinematic] = (statistics.median(times), max(times), len(times))
        (a, _, _), (b, worst, count) = figures[False], figures[True]
        print(
            f"online {policy:>8}: median {a * 1e3:.2f} ms without kinematics, "
            f"{b * 1e3:.2f} ms with (max {worst * 1e3:.2f} ms, {count} decisions); "
            "target: median <= 2 ms with kinematics"
        )


def _airspace_session(
    config: OnlineConfig, users: list[np.ndarray], timed: tuple[list[float], list[float]] | None
) -> None:
    """One session of :func:`online_airspace_kinematics`, its users moving east 1 m a slot."""
    q, v, acc = config.start_m, None, None
    for n in range(1, config.slots + 1):
        moved = [u + np.array([1.0 * (n - 1), 0.0]) for u in users]
        started, cpu0 = time.perf_counter(), time.process_time()
        d = decide(config, n, q, moved, v, acc)
        if timed is not None:
            timed[0].append(time.perf_counter() - started)
            timed[1].append(time.process_time() - cpu0)
        q, v, acc = d.breaking_point_m, d.velocity_mps, d.acceleration_mps2


def online_airspace_kinematics(seeds: int) -> None:
    """Issue 21: online decisions with an airspace (a disk of 8 m across the straight line)
    and kinematics (A 2.5 m/s^2, J 5 m/s^3): median wall and CPU time, and the Python
    calls per decision (a load-independent count, cProfile)."""
    import cProfile
    import pstats

    print("\n== 4b. Online decisions with an airspace and kinematics (issue 21) ==")
    for policy in ("greedy", "receding"):
        wall: list[float] = []
        cpu: list[float] = []
        calls = 0.0
        for seed in range(seeds):
            request = paper_request(seed, slots=10, duration_s=30.0)
            request.pop("solver")
            request["policy"] = policy
            request["uav"].update({"max_accel_mps2": 2.5, "max_jerk_mps3": 5.0})
            zone = {"center_m": [0.0, 0.0], "radius_m": 8.0}
            request["airspace"] = {"no_fly": [zone], "margin_m": 1.0}
            config = OnlineConfig.from_request(request)
            users = [np.array([u["position_m"] for u in g["users"]]) for g in request["groups"]]

            _airspace_session(config, users, None)  # warm
            _airspace_session(config, users, (wall, cpu))
            profile = cProfile.Profile()
            profile.enable()
            _airspace_session(config, users, None)
            profile.disable()
            calls += pstats.Stats(profile).total_calls / config.slots  # type: ignore[attr-defined]
        print(
            f"online {policy:>8} with airspace: median {statistics.median(wall) * 1e3:.2f} ms "
            f"wall, {statistics.median(cpu) * 1e3:.2f} ms CPU ({len(wall)} decisions), "
            f"{calls / seeds:.0f} Python calls per decision; target: median <= 2 ms"
        )


def path_model(seeds: int) -> None:
    """Issue 21: ``rate_model: path`` with kinematics, the search on the curve against the
    breaking-point plan (its own path total, and the same trajectory with the path powers
    chosen again, which is what ``path`` did before the search), warm, in process."""
    from planner.path_model import slot_path

    print(
        "\n== 5. rate_model path with kinematics (issue 21): G=3, U_g=5, N=8, T=16 s, "
        "A 2.5 m/s^2 (J 5 m/s^3 where shown) =="
    )
    print(
        f"{'method':>7} {'J':>4} {'seed':>4} {'bp path':>9} {'powers':>9} {'search':>9} "
        f"{'gain %':>7} {'bp ms':>8} {'path ms':>8} {'ratio':>6}"
    )
    for method in ("global", "asm"):
        for jerk in (None, 5.0):
            gains, bp_s, path_s = [], [], []
            for seed in range(seeds):
                request = paper_request(seed, slots=8, duration_s=16.0, method=method)
                request["uav"]["max_accel_mps2"] = 2.5
                if jerk is not None:
                    request["uav"]["max_jerk_mps3"] = jerk
                path = json.loads(json.dumps(request))
                path["solver"]["rate_model"] = "path"
                problem = problem_from_request(request)
                plan(problem)  # warm
                started = time.perf_counter()
                base = plan(problem)
                bp_s.append(time.perf_counter() - started)
                assert base.kinematic is not None
                traj = base.kinematic.trajectory.position_m
                m = (len(traj) - 1) // problem.slots
                slots = np.stack([traj[n * m : n * m + m + 1] for n in range(problem.slots)])
                _, rechosen = slot_path(problem, base.breaking_points_m, slots)
                path_problem = problem_from_request(path)
                started = time.perf_counter()
                searched = plan(path_problem)
                path_s.append(time.perf_counter() - started)
                assert searched.kinematic is not None
                before = float(rechosen.sum())
                after = float(searched.kinematic.path_rates_bps_hz.sum())
                gains.append(after / before - 1.0)
                print(
                    f"{method:>7} {'-' if jerk is None else f'{jerk:g}':>4} {seed:4d} "
                    f"{float(base.kinematic.path_rates_bps_hz.sum()):9.4f} {before:9.4f} "
                    f"{after:9.4f} {gains[-1] * 100:7.3f} {bp_s[-1] * 1e3:8.1f} "
                    f"{path_s[-1] * 1e3:8.1f} {path_s[-1] / bp_s[-1]:6.1f}",
                    flush=True,
                )
            a, b = statistics.median(bp_s), statistics.median(path_s)
            print(
                f"{method:>7} {'-' if jerk is None else f'{jerk:g}':>4}  all: path total gain "
                f"over the re-chosen powers median {statistics.median(gains) * 100:.3f} % "
                f"(min {min(gains) * 100:.3f} %, max {max(gains) * 100:.3f} %); time median "
                f"{a * 1e3:.1f} ms breaking_points, {b * 1e3:.1f} ms path (x{b / a:.1f})"
            )
    print(
        "columns: bp path = path total of the breaking_points plan (its powers); powers = the "
        "same trajectory with the path powers (rate_model path before the search); search = "
        "rate_model path now"
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--no-paper", action="store_true", help="skip the slow paper method")
    parser.add_argument("--only", choices=("paper", "online", "scale", "kinematics", "path"))
    parser.add_argument("--baseline", metavar="DIR", help="an older checkout to compare with")
    parser.add_argument(
        "--twins",
        action="store_true",
        help="compare with this planner's numpy twins (SKYCAST_JIT=0) instead of --baseline",
    )
    args = parser.parse_args()
    if args.twins:
        args.baseline = str(Path(__file__).resolve().parents[1])
        BASELINE_ENV[_jit.ENV] = "0"
    kernels_ready()
    baseline = Baseline(args.baseline) if args.baseline else None
    try:
        if args.only in (None, "paper"):
            methods = ["asm", "global"] if args.no_paper else ["paper", "asm", "global"]
            paper_setting(args.seeds, 5, methods, baseline)
            paper_setting(args.seeds, 10, ["asm", "global"], baseline)
        if args.only in (None, "online"):
            online(min(args.seeds, 10), args.baseline)
        if args.only in (None, "scale"):
            scale(baseline)
        if args.only in (None, "kinematics"):
            kinematics(min(args.seeds, 10))
            online_airspace_kinematics(min(args.seeds, 5))
        if args.only in (None, "path"):
            path_model(min(args.seeds, 6))
    finally:
        if baseline is not None:
            baseline.close()


if __name__ == "__main__":
    main()
