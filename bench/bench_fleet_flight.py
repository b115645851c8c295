"""Cost of the fleet flight's coordinator (issue 25): a slot released to K UAVs.

Each slot, :class:`mavlink_bridge.flight.fleet.FleetCoordinator` waits for the K UAVs'
decisions and checks the K (K-1) / 2 pairs of next segments (closed form) before it
releases them; that is on the path of every target a fleet flies.  Printed per K: the
median and 95th percentile of one slot's K decisions (the last one releases), in
microseconds, over ``--slots`` slots of UAVs flying east on lanes 40 m apart; and the
cost of one look of the telemetry check (:meth:`FleetCoordinator.observe`: K reported
positions, each pair's distance now and predicted to its target), which the fleet's
driver runs 50 times a second.

    .venv/bin/python bench/bench_fleet_flight.py
    .venv/bin/python bench/bench_fleet_flight.py --uavs 2 3 8 --slots 5000
"""

from __future__ import annotations

import argparse
import statistics
import time

from mavlink_bridge.flight.fleet import FleetCoordinator, MemberMotion, SendTarget


def run(uavs: int, slots: int) -> list[float]:
    names = [f"uav{k + 1}" for k in range(uavs)]
    starts = {name: (0.0, 40.0 * k) for k, name in enumerate(names)}
    coordinator = FleetCoordinator(starts, 10.0, slots)
    for name in names:  # every vehicle at its q[0]
        coordinator.member(name, "ready", None, 0.0)
    costs = []
    for n in range(1, slots + 1):
        began = time.perf_counter()
        out = []
        for k, name in enumerate(names):
            out += coordinator.decide(name, n, (5.0 * n, 40.0 * k), float(n))
        costs.append((time.perf_counter() - began) * 1e6)
        assert len(out) == uavs and all(isinstance(o, SendTarget) for o in out)
    return costs


def looks(uavs: int, count: int) -> list[float]:
    names = [f"uav{k + 1}" for k in range(uavs)]
    coordinator = FleetCoordinator({n: (0.0, 40.0 * k) for k, n in enumerate(names)}, 10.0, 1)
    for name in names:
        coordinator.member(name, "flying", None, 0.0)
    costs = []
    for i in range(count):
        motions = {
            n: MemberMotion((0.01 * i, 40.0 * k), (5.0 + 0.01 * i, 40.0 * k), 3.0)
            for k, n in enumerate(names)
        }
        began = time.perf_counter()
        out = coordinator.observe(motions, float(i))
        costs.append((time.perf_counter() - began) * 1e6)
        assert out == []
    return costs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--uavs", type=int, nargs="+", default=[2, 3, 4, 8])
    parser.add_argument("--slots", type=int, default=2000)
    args = parser.parse_args()
    tables = (
        (f"fleet coordinator: one slot released to K UAVs, {args.slots} slots", run),
        (f"telemetry check: one look at K reported positions, {args.slots} looks", looks),
    )
    for title, measure in tables:
        print(title)
        for k in args.uavs:
            costs = sorted(measure(k, args.slots))
            p95 = costs[int(0.95 * (len(costs) - 1))]
            median = statistics.median(costs)
            print(f"  K={k:2d} ({k * (k - 1) // 2:2d} pairs): median {median:7.1f} us,"
                  f" p95 {p95:7.1f} us")  # fmt: skip

if __name__ == "__main__":
    main()
