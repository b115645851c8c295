"""Issue 12 benchmark: ``global`` with the energy budget and with a variable altitude.

    .venv/bin/python bench/bench_research.py            # 20 seeds
    .venv/bin/python bench/bench_research.py --seeds 5

The paper's setting (G=3, U_g=5, N=6, T=10 s, users uniform in a disk of
50 m, start (-40, 0), end (40, 0), H = 25 m), one instance per seed, solved
by ``global`` in these variants, alternately per seed (same machine load):

* ``plain``: the request as today;
* ``budget``: ``uav.energy_budget_j`` halfway between the least energy any
  plan needs and the energy of the plain plan (so that it binds);
* ``range free``: ``uav.altitude_m = {"min": 20, "max": 150}``, free space;
* ``range urban``: the same range under ``probabilistic_los`` / ``urban``;
* ``plain urban``: fixed 25 m under ``urban`` (the reference of the line above).

Printed: median and mean solve time per variant, the ratio of medians to
``plain`` (targets: ``budget`` and ``range`` at most 3x), and the mean rates.
Solve time is the planner's own ``solve_time_s``.

Issue 26: ``range urban`` is also planned with the continuous altitude
refinement switched off (the grid programme alone, as before the issue),
in the same run, in turn with the refined plan (which goes first alternates
per seed).  Printed per seed: the rate and the optimality gap without and with
the refinement and both solve times; then the mean rate gain and the ratio of
median solve times (target: at most 1.5x).
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_planner import kernels_ready

from planner import _altitude_refine, plan, problem_from_request
from planner.budget import least_energy
from planner.plan import PlanResult


def paper_request(seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    groups = []
    for g in range(3):
        r = 50.0 * np.sqrt(rng.uniform(size=5))
        theta = rng.uniform(0.0, 2 * np.pi, 5)
        users = [
            {
                "name": f"u{u + 1}",
                "position_m": [float(r[u] * np.cos(theta[u])), float(r[u] * np.sin(theta[u]))],
            }
            for u in range(5)
        ]
        groups.append({"name": f"g{g + 1}", "min_rate_bps_hz": 0.25, "users": users})
    return {
        "uav": {
            "start_m": [-40.0, 0.0],
            "end_m": [40.0, 0.0],
            "altitude_m": 25.0,
            "max_speed_mps": 10.0,
            "max_power_w": 2.0,
        },
        "horizon": {"duration_s": 10.0, "slots": 6},
        "channel": {"ref_gain_db": -30.0, "noise_power_dbw": -90.0},
        "groups": groups,
        "solver": {"method": "global"},
    }


def variants(seed: int) -> dict[str, dict[str, Any]]:
    base = paper_request(seed)
    out = {"plain": base}
    ranged = copy.deepcopy(base)
    ranged["uav"]["altitude_m"] = {"min": 20.0, "max": 150.0}
    out["range free"] = ranged
    urban = copy.deepcopy(ranged)
    urban["channel"].update(model="probabilistic_los", environment="urban")
    out["range urban"] = urban
    fixed_urban = copy.deepcopy(base)
    fixed_urban["channel"].update(model="probabilistic_los", environment="urban")
    out["plain urban"] = fixed_urban
    return out


def refinement_pair(request: dict[str, Any], refined_first: bool) -> tuple[PlanResult, PlanResult]:
    """``request`` planned with the altitude refinement off and on (in the order asked)."""
    out: dict[bool, PlanResult] = {}
    for on in (True, False) if refined_first else (False, True):
        with _altitude_refine.switched(on):
            out[on] = plan(problem_from_request(request))
    return out[False], out[True]


def print_refinement(pairs: list[tuple[PlanResult, PlanResult]]) -> None:
    print()
    print("range urban: the altitude grid programme alone (off) and refined (on), issue 26")
    print(
        f"{'seed':>4} {'rate off':>11} {'rate on':>11} {'gain':>9} {'gap off':>9} "
        f"{'gap on':>9} {'s off':>7} {'s on':>7}"
    )
    for seed, (off, on) in enumerate(pairs):
        print(
            f"{seed:4d} {off.total_rate_bps_hz:11.6f} {on.total_rate_bps_hz:11.6f} "
            f"{on.total_rate_bps_hz - off.total_rate_bps_hz:9.2e} {off.optimality_gap or 0.0:9.6f} "
            f"{on.optimality_gap or 0.0:9.6f} {off.solve_time_s:7.3f} {on.solve_time_s:7.3f}"
        )
    gains = [on.total_rate_bps_hz - off.total_rate_bps_hz for off, on in pairs]
    grew = sum((on.optimality_gap or 0.0) > (off.optimality_gap or 0.0) for off, on in pairs)
    t_off = statistics.median(off.solve_time_s for off, _ in pairs)
    t_on = statistics.median(on.solve_time_s for _, on in pairs)
    print(
        f"mean rate off {statistics.mean(off.total_rate_bps_hz for off, _ in pairs):.6f}, "
        f"on {statistics.mean(on.total_rate_bps_hz for _, on in pairs):.6f}; rate gain mean "
        f"{statistics.mean(gains):.2e}, min {min(gains):.2e}, max {max(gains):.2e}; "
        f"gap grew on {grew} of {len(pairs)} seeds"
    )
    print(f"median solve time off {t_off:.3f} s, on {t_on:.3f} s: on / off {t_on / t_off:.2f}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    args = parser.parse_args()
    kernels_ready()
    times: dict[str, list[float]] = {}
    rates: dict[str, list[float]] = {}
    pairs: list[tuple[PlanResult, PlanResult]] = []
    for seed in range(args.seeds):
        for name, request in variants(seed).items():
            if name == "range urban":
                pairs.append(refinement_pair(request, refined_first=seed % 2 == 0))
                result = pairs[-1][1]
            else:
                result = plan(problem_from_request(request))
            times.setdefault(name, []).append(result.solve_time_s)
            rates.setdefault(name, []).append(result.total_rate_bps_hz)
            if name == "plain":
                least = least_energy(problem_from_request(request))
                budgeted = copy.deepcopy(request)
                budgeted["uav"]["energy_budget_j"] = 0.5 * (least + result.propulsion_energy_j)
                other = plan(problem_from_request(budgeted))
                times.setdefault("budget", []).append(other.solve_time_s)
                rates.setdefault("budget", []).append(other.total_rate_bps_hz)
    plain = statistics.median(times["plain"])
    urban = statistics.median(times["plain urban"])
    print(f"global on the paper's setting, {args.seeds} seeds (solve_time_s of each plan)")
    print(f"{'variant':<12} {'median s':>9} {'mean s':>8} {'x plain':>8} {'mean rate':>10}")
    for name in ("plain", "budget", "range free", "plain urban", "range urban"):
        med = statistics.median(times[name])
        print(
            f"{name:<12} {med:9.3f} {statistics.mean(times[name]):8.3f} {med / plain:8.2f} "
            f"{statistics.mean(rates[name]):10.3f}"
        )
    print(
        f"range urban / plain urban (median): {statistics.median(times['range urban']) / urban:.2f}"
    )
    print_refinement(pairs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
