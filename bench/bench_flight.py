"""Timeliness benchmark of live flight: a greedy online session flown on the mock autopilot.

A 30-slot greedy session with 5 s slots and ``max_speed_mps`` 4 (the users
move by random way point at 2 m/s) is flown slot by slot through a real
MAVLink link (loopback TCP) on the mock autopilot, whose guided legs
accelerate and brake at 2.5 m/s^2 (ArduCopter-like) and which runs 10 times
faster than the wall clock.  Each decision becomes the vehicle's target the
moment it is made; the next is decided one slot (tau / speedup) later.

Printed: whether every target was reached (within the acceptance radius), the
fraction reached no later than 15 % of a slot after its schedule (target
>= 90 %), the worst lateness (vehicle seconds and fraction of a slot), the
worst miss distance, and the legs' lengths against what the physics allows
(a leg d flown from standstill to standstill at speed v takes d/v + v/a).

    .venv/bin/python bench/bench_flight.py                 # the issue's setting
    .venv/bin/python bench/bench_flight.py --seed 4 --speedup 5
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from mavlink_bridge import MockAutopilot, Origin, TransferSettings, VehicleLink
from mavlink_bridge.flight import FlightSettings
from mavlink_bridge.guided import GuidedFlight
from planner import problem_from_request, simulate

ORIGIN = Origin(47.397742, 8.545594, 488.0)
EXAMPLE = Path(__file__).resolve().parent.parent / "planner" / "examples" / "paper.json"


def request(slots: int, slot_s: float, max_speed_mps: float) -> dict[str, Any]:
    """The paper's example users and corridor, with the benchmark's horizon and speed."""
    req = json.loads(EXAMPLE.read_text(encoding="utf-8"))
    req["uav"]["max_speed_mps"] = max_speed_mps
    req["horizon"] = {"duration_s": slots * slot_s, "slots": slots}
    req.pop("solver", None)
    return req


def min_slot_s(distance_m: float, max_speed_mps: float, accel_mps2: float) -> float:
    """Shortest time to fly ``distance_m`` from standstill to standstill."""
    if distance_m <= max_speed_mps**2 / accel_mps2:
        return 2.0 * math.sqrt(distance_m / accel_mps2)  # triangle: never at full speed
    return distance_m / max_speed_mps + max_speed_mps / accel_mps2


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--slots", type=int, default=30)
    p.add_argument("--slot-s", type=float, default=5.0)
    p.add_argument("--max-speed-mps", type=float, default=4.0)
    p.add_argument("--accel-mps2", type=float, default=2.5)
    p.add_argument("--speedup", type=float, default=10.0)
    p.add_argument("--user-speed-mps", type=float, default=2.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tolerance", type=float, default=0.15, help="fraction of a slot (0.15)")
    args = p.parse_args(argv)

    problem = problem_from_request(request(args.slots, args.slot_s, args.max_speed_mps))
    mock = MockAutopilot(
        "tcp:127.0.0.1:0",
        speedup=args.speedup,
        boot_time_s=0.0,
        home=ORIGIN,
        acceleration_mps2=args.accel_mps2,
    ).start()
    settings = FlightSettings(
        altitude_m=problem.altitude_m,
        max_speed_mps=problem.max_speed_mps,
        slot_duration_s=problem.slot_duration_s,
        slots=problem.slots,
        speedup=args.speedup,
        acceleration_mps2=args.accel_mps2,
        position_rate_hz=10.0,
    )
    start = (float(problem.start_m[0]), float(problem.start_m[1]))
    t1: list[float] = []
    try:
        with VehicleLink(mock.connection, settings=TransferSettings()) as link:
            flight = GuidedFlight(link, settings, ORIGIN, start)
            flight.start()
            flight.wait_ready(120.0)

            def on_slot(decision: Any) -> None:
                if not t1:
                    t1.append(time.time())
                else:
                    due = t1[0] + (decision.slot - 1) * settings.slot_wall_s
                    time.sleep(max(due - time.time(), 0.0))
                bp = decision.breaking_point_m
                flight.decide(decision.slot, (float(bp[0]), float(bp[1])))

            document = simulate(
                problem,
                policy="greedy",
                user_speed_mps=(args.user_speed_mps, args.user_speed_mps),
                seed=args.seed,
                on_slot=on_slot,
            )
            view = flight.wait_state({"done", "failed", "overridden", "stalled"}, 60.0)
            flight.close()
    finally:
        mock.stop()

    targets = view["targets"]
    points = document["online"]["breaking_points_m"]
    legs = [math.dist(points[n - 1], points[n]) for n in range(1, len(points))]
    slot_wall = settings.slot_wall_s
    reached = [t for t in targets if t["reached_at"] is not None]
    late_vehicle_s = [t["late_s"] * args.speedup for t in reached]
    on_time = [s for s in late_vehicle_s if s <= args.tolerance * args.slot_s]
    fits = sum(min_slot_s(d, args.max_speed_mps, args.accel_mps2) <= args.slot_s for d in legs)
    print(f"flight: {view['state']}, {len(targets)} targets sent of {problem.slots} slots")
    every = len(reached) == len(targets) == problem.slots
    radius = settings.acceptance_radius_m
    print(f"every target reached: {every} ({len(reached)}/{len(targets)} within {radius:g} m)")
    print(
        f"reached within {args.tolerance:.0%} of a slot ({args.tolerance * args.slot_s:.2f} s) "
        f"after schedule: {len(on_time) / max(len(targets), 1):.1%} (target >= 90 %)"
    )
    if late_vehicle_s:
        worst = max(late_vehicle_s)
        print(
            f"lateness (vehicle s): median {statistics.median(late_vehicle_s):+.2f}, "
            f"worst {worst:+.2f} ({worst / args.slot_s:+.0%} of a slot)"
        )
    misses = [t["miss_m"] for t in targets if t["miss_m"] is not None]
    print(f"worst miss distance: {max(misses, default=float('nan')):.2f} m")
    print(
        f"legs: median {statistics.median(legs):.1f} m, longest {max(legs):.1f} m of "
        f"{args.max_speed_mps * args.slot_s:.1f} m allowed; {fits}/{len(legs)} fit a "
        f"{args.slot_s:g} s slot with {args.accel_mps2:g} m/s^2 (d/v + v/a)"
    )
    print(f"(speedup {args.speedup:g}: one slot is {slot_wall * 1000:.0f} ms of wall time)")
    for t in targets:
        late = None if t["late_s"] is None else t["late_s"] * args.speedup
        if late is not None and late <= args.tolerance * args.slot_s:
            continue
        d = legs[t["slot"] - 1]
        need = min_slot_s(d, args.max_speed_mps, args.accel_mps2)
        shown = "not reached" if late is None else f"late {late:+.2f} s"
        print(
            f"  slot {t['slot']:2d}: leg {d:5.1f} m needs >= {need:.2f} s; {shown}, "
            f"closest {t['miss_m']:.2f} m"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
