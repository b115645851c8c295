"""Fleet session decisions (issue 25, "Online"): the time of one fleet slot decision.

    .venv/bin/python bench/bench_fleet_online.py             # 20 fresh sessions per case
    .venv/bin/python bench/bench_fleet_online.py --seeds 5
    .venv/bin/python bench/bench_fleet_online.py --no-before --no-kinematics

3 UAVs, 6 groups of 5 users, the paper's slot count and scale per UAV (N = 6, T = 10 s,
10 m/s, 2 W, H = 25 m; each UAV flies (-40, y) -> (40, y), its two groups' users uniform
in a disk of 50 m around (0, y)): ``wide`` with the UAVs 100 m apart (their own points
keep the separation), ``crowded`` 20 m apart with d = 20 m and every group in one disk
(the joint choice over candidates runs in most slots).  Each seed is a fresh session
(slot 1 to N, users drifting 1 m per slot), after one warm-up session; per policy and
case the median and p95 of the decisions (``decide_fleet``, in process) are printed, and
the target (median <= 5 ms) is checked.  ``bench/bench_fleet.py`` may import :func:`run`.

Then, in the same run:

* **before / after**: the same sessions decided by the decision code as it was at
  :data:`BEFORE_REV` (``planner/fleet/online.py`` read from git, the rest of the planner
  today's) and by today's, interleaved session by session so that the machine's load
  falls on both alike; the CPU-time medians, their ratio, and whether every decision is
  the same bit for bit;
* **kinematics** (issue 21): the same fleets with V_max 10 m/s, A 2.5 m/s^2, J 5 m/s^3
  (the issue-21 bench's limits) over T = 20 s (N = 6: 80 m from rest to rest at
  A = 2.5 m/s^2 does not fit in 10 s), median and p95 per policy and case, and the
  sessions that ended in a separation the decision could not keep (counted, not timed).
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from planner.fleet.online import decide_fleet
from planner.fleet.session import FleetSessionConfig, fleet_session_from_request

TARGET_MS = 5.0
CASES = {"wide": (100.0, 10.0, False), "crowded": (20.0, 20.0, True)}
#: The fleet decision code before this wave's cut of its cost (main at the start of it).
BEFORE_REV = "67b7a81"
ROOT = Path(__file__).resolve().parents[1]
KINEMATICS = {"max_accel_mps2": 2.5, "max_jerk_mps3": 5.0}
KINEMATIC_DURATION_S = 20.0


def scenario(
    gap_m: float, separation_m: float, policy: str, kinematics: bool = False
) -> FleetSessionConfig:
    uavs = [
        {
            "name": f"uav{k}",
            "start_m": [-40.0, gap_m * (k - 1)],
            "end_m": [40.0, gap_m * (k - 1)],
            "altitude_m": 25.0,
            "max_speed_mps": 10.0,
            "max_power_w": 2.0,
            **(KINEMATICS if kinematics else {}),
        }
        for k in range(3)
    ]
    duration = KINEMATIC_DURATION_S if kinematics else 10.0
    request: dict[str, Any] = {
        "uavs": uavs,
        "horizon": {"duration_s": duration, "slots": 6},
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


Decide = Callable[..., Any]


def session_times(
    config: FleetSessionConfig, users: np.ndarray, seed: int, decide: Decide = decide_fleet
) -> list[tuple[float, float]]:
    """One fresh session, slot 1 to N: the wall and CPU time of every decision (s)."""
    return [(w, c) for w, c, _ in session(config, users, seed, decide)]


def session(
    config: FleetSessionConfig, users: np.ndarray, seed: int, decide: Decide = decide_fleet
) -> list[tuple[float, float, bytes]]:
    """One fresh session, slot 1 to N: every decision's wall and CPU time (s) and its bytes
    (points, powers, rates, association, least distance), to compare two implementations."""
    rng = np.random.default_rng(seed + 1)
    previous, association, out = config.starts_m, None, []
    velocity = accel = None
    for n in range(1, config.slots + 1):
        users = users + rng.normal(0.0, 1.0, size=users.shape)
        extra = () if velocity is None else (velocity, accel)
        started, cpu = time.perf_counter(), time.thread_time()
        decision = decide(config, n, previous, list(users), association, *extra)
        wall, cpu = time.perf_counter() - started, time.thread_time() - cpu
        previous, association = decision.breaking_points_m, decision.association
        if decision.uavs[0].velocity_mps is not None:
            velocity = [d.velocity_mps for d in decision.uavs]
            accel = [d.acceleration_mps2 for d in decision.uavs]
        fingerprint = b"".join(
            [
                decision.breaking_points_m.tobytes(),
                decision.power_w.tobytes(),
                decision.rates_bps_hz.tobytes(),
                np.asarray(decision.association).tobytes(),
                np.float64(decision.min_separation_m).tobytes(),
            ]
        )
        out.append((wall, cpu, fingerprint))
    return out


def before_decide() -> Decide | None:
    """``decide_fleet`` as it was at :data:`BEFORE_REV` (None without git or that commit)."""
    try:
        source = subprocess.run(
            ["git", "show", f"{BEFORE_REV}:planner/fleet/online.py"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
            timeout=30,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    name = "planner.fleet._online_before"
    spec = importlib.util.spec_from_loader(name, loader=None)
    assert spec is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up
    exec(compile(source, f"{BEFORE_REV}:planner/fleet/online.py", "exec"), module.__dict__)
    return module.decide_fleet  # type: ignore[no-any-return]


def before_after(seeds: int) -> dict[tuple[str, str], tuple[float, float, bool]] | None:
    """``(policy, case) -> (before_cpu_median_ms, after_cpu_median_ms, same)``: the same
    sessions through both, interleaved; None when the old code cannot be read."""
    before = before_decide()
    if before is None:
        return None
    out = {}
    for policy in ("greedy", "receding"):
        for case, (gap, separation, together) in CASES.items():
            config = scenario(gap, separation, policy)
            warm = users_for(10**6, gap, together)
            session(config, warm, 10**6, before)
            session(config, warm, 10**6)
            cpu_before: list[float] = []
            cpu_after: list[float] = []
            same = True
            for seed in range(seeds):
                users = users_for(seed, gap, together)
                old = session(config, users, seed, before)
                new = session(config, users, seed)
                cpu_before += [c for _, c, _ in old]
                cpu_after += [c for _, c, _ in new]
                same &= [f for _, _, f in old] == [f for _, _, f in new]
            out[(policy, case)] = (
                _median_p95(cpu_before)[0],
                _median_p95(cpu_after)[0],
                same,
            )
    return out


def kinematic_run(seeds: int) -> dict[tuple[str, str], tuple[float, float, float, int]]:
    """``(policy, case) -> (median_ms, p95_ms, cpu_median_ms, failed_sessions)`` with
    kinematics (a session that ends in an infeasible separation is counted, not timed)."""
    from planner.errors import Infeasible

    out = {}
    for policy in ("greedy", "receding"):
        for case, (gap, separation, together) in CASES.items():
            config = scenario(gap, separation, policy, kinematics=True)
            times: list[tuple[float, float]] = []
            failed = 0
            for seed in [10**6, *range(seeds)]:  # the first a warm-up
                try:
                    got = session_times(config, users_for(seed, gap, together), seed)
                except Infeasible:
                    failed += seed != 10**6
                    continue
                if seed != 10**6:
                    times += got
            wall = _median_p95([w for w, _ in times]) if times else (float("nan"),) * 2
            cpu = _median_p95([c for _, c in times])[0] if times else float("nan")
            out[(policy, case)] = (*wall, cpu, failed)
    return out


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
    parser.add_argument("--no-before", action="store_true", help="skip before / after")
    parser.add_argument("--no-kinematics", action="store_true", help="skip kinematics")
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
    if not args.no_before:
        compared = before_after(args.seeds)
        if compared is None:
            print(f"before / after: {BEFORE_REV} cannot be read from git here")
        else:
            print(
                f"before ({BEFORE_REV}) / after, the same sessions interleaved "
                "(CPU ms per decision, median)"
            )
            print(f"{'policy':<10}{'case':<10}{'before':>9}{'after':>9}{'ratio':>8}  decisions")
            for (policy, case), (old, new, same) in compared.items():
                print(
                    f"{policy:<10}{case:<10}{old:>9.2f}{new:>9.2f}{new / old:>8.2f}"
                    f"  {'the same, bit for bit' if same else 'DIFFERENT'}"
                )
    if not args.no_kinematics:
        print(
            "fleet online decision with kinematics (V 10 m/s, A 2.5 m/s^2, J 5 m/s^3, "
            f"T = {KINEMATIC_DURATION_S:g} s, N = 6; ms per decision)"
        )
        print(f"{'policy':<10}{'case':<10}{'median':>9}{'p95':>9}{'cpu med':>9}  failed sessions")
        for (policy, case), (median, p95, cpu, failed) in kinematic_run(args.seeds).items():
            print(
                f"{policy:<10}{case:<10}{median:>9.2f}{p95:>9.2f}{cpu:>9.2f}"
                f"  {failed} of {args.seeds}"
            )


if __name__ == "__main__":
    main()
