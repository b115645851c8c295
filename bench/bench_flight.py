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
worst miss distance, and for every target not reached on time the physics
argument: where the vehicle was and how fast it moved when the target
arrived (the mock logs both), and the least time any vehicle limited to
``max_speed_mps`` and ``accel_mps2`` would need from there to enter the
acceptance radius, against the time it had before the next target replaced it.

With ``--mode guidance`` (the default, issue 21) the trajectory flight gets each
decision ``--lead`` (a quarter) of a slot before its window (the stream keeps it until
then); with 0 it comes at the window's very start, where a stall of this process longer
than the 15 % grace (75 ms of wall time at speedup 10) makes it late.

    .venv/bin/python bench/bench_flight.py                 # the issue's setting
    .venv/bin/python bench/bench_flight.py --seed 4 --speedup 5
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from mavlink_bridge import MockAutopilot, Origin, TransferSettings, VehicleLink
from mavlink_bridge.flight import FlightSettings, GuidedFlight
from planner import OnlineConfig, OnlinePlanner, problem_from_request, simulate
from planner.simulation.mobility import Area, simulate_tracks
from service.api.flown import FlownRates, SlotPlan

ORIGIN = Origin(47.397742, 8.545594, 488.0)
EXAMPLE = Path(__file__).resolve().parent.parent / "planner" / "examples" / "paper.json"


def request(slots: int, slot_s: float, max_speed_mps: float) -> dict[str, Any]:
    """The paper's example users and corridor, with the benchmark's horizon and speed."""
    req = json.loads(EXAMPLE.read_text(encoding="utf-8"))
    req["uav"]["max_speed_mps"] = max_speed_mps
    req["horizon"] = {"duration_s": slots * slot_s, "slots": slots}
    req.pop("solver", None)
    return req


def time_to_radius_s(
    distance_m: float, along_mps: float, max_speed_mps: float, accel_mps2: float
) -> float:
    """Least time to close ``distance_m`` starting at ``along_mps`` towards it.

    A lower bound for any vehicle whose speed is at most ``max_speed_mps``
    and whose acceleration is at most ``accel_mps2``: it speeds up at once,
    never brakes and has no sideways velocity to cancel (a real one needs
    more).  ``along_mps`` < 0 is a vehicle moving away.
    """
    v, a, s, u = max_speed_mps, accel_mps2, max(distance_m, 0.0), min(along_mps, max_speed_mps)
    ramp_m = (v * v - u * u) / (2.0 * a)  # net distance while speeding up from u to v
    if s <= ramp_m:
        return (-u + math.sqrt(u * u + 2.0 * a * s)) / a
    return (v - u) / a + (s - ramp_m) / v


def longest_leg_m(slot_s: float, max_speed_mps: float, accel_mps2: float, radius_m: float) -> float:
    """The longest leg a vehicle at rest can enter the radius of within one slot."""
    v, a = max_speed_mps, accel_mps2
    if slot_s <= v / a:
        return radius_m + a * slot_s * slot_s / 2.0
    return radius_m + v * (slot_s - v / (2.0 * a))


def arrivals(mock: MockAutopilot, controller: Any) -> dict[int, dict[str, Any]]:
    """Slot -> the mock's record of its target's arrival (vehicle time, position, velocity)."""
    received = [
        t for t in mock.targets_received() if t["accepted"] and t["kind"] != "DO_REPOSITION"
    ]
    out: dict[int, dict[str, Any]] = {}
    for slot in sorted(controller.targets):
        target = controller.targets[slot]
        if target.sent_at is None:
            continue
        for record in received:
            if (record["lat_e7"], record["lon_e7"]) == (target.lat_e7, target.lon_e7):
                out[slot] = record
                break
    return out


def wait_at_rest(mock: MockAutopilot, timeout_s: float) -> None:
    """Block (bounded) until the vehicle hovers: ready is declared at the radius, still braking."""
    end = time.monotonic() + timeout_s
    while mock.state()["ground_speed_mps"] > 0.0 and time.monotonic() < end:
        time.sleep(0.01)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--mode",
        choices=("guidance", "timeliness"),
        default="guidance",
        help="guidance (issue 21: trajectory vs position guidance on one kinematic session, "
        "V 10 by default) or timeliness (issue 19: position guidance, V 4 by default)",
    )
    p.add_argument("--slots", type=int, default=30)
    p.add_argument("--slot-s", type=float, default=5.0)
    p.add_argument("--max-speed-mps", type=float, default=None)
    p.add_argument("--accel-mps2", type=float, default=2.5)
    p.add_argument("--jerk-mps3", type=float, default=5.0)
    p.add_argument("--speedup", type=float, default=10.0)
    p.add_argument("--user-speed-mps", type=float, default=2.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--verbose", action="store_true", help="guidance: per-slot tracking error")
    p.add_argument("--tolerance", type=float, default=0.15, help="fraction of a slot (0.15)")
    p.add_argument(
        "--lead",
        type=float,
        default=0.25,
        help="guidance: each decision is handed to the trajectory flight this fraction of a slot "
        "before "
        "its window starts (0.25; 0 = at the window's start, the edge of late: at speedup 10 "
        "a 75 ms stall of the bench's own thread then makes it late)",
    )
    p.add_argument(
        "--position-rate-hz",
        type=float,
        default=20.0,
        help="GLOBAL_POSITION_INT rate asked, vehicle time (20; reached is judged on it)",
    )
    args = p.parse_args(argv)
    if args.max_speed_mps is None:
        args.max_speed_mps = 10.0 if args.mode == "guidance" else 4.0
    if args.mode == "guidance":
        return compare(args)

    problem = problem_from_request(request(args.slots, args.slot_s, args.max_speed_mps))
    mock = MockAutopilot(
        "tcp:127.0.0.1:0",
        speedup=args.speedup,
        boot_time_s=0.0,
        home=ORIGIN,
        acceleration_mps2=args.accel_mps2,
    ).start()
    settings = FlightSettings.from_plan(
        problem,
        speedup=args.speedup,
        acceleration_mps2=args.accel_mps2,
        position_rate_hz=args.position_rate_hz,
    )
    start = (float(problem.start_m[0]), float(problem.start_m[1]))
    t1: list[float] = []
    positions: list[float] = []  # wall time of every GLOBAL_POSITION_INT the flight took in

    def on_event(event: dict[str, Any]) -> None:
        if event["type"] == "position":
            positions.append(time.time())

    try:
        with VehicleLink(mock.connection, settings=TransferSettings()) as link:
            flight = GuidedFlight(link, settings, ORIGIN, start, on_event=on_event)
            flight.start()
            flight.wait_ready(120.0)
            wait_at_rest(mock, 10.0)  # the session starts with the vehicle hovering at q[0]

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
            arrived = arrivals(mock, flight.controller)
    finally:
        mock.stop()
    report(args, settings, problem, document, view, arrived)
    flown_s = args.slots * settings.slot_wall_s
    during = [t for t in positions if t1 and t1[0] <= t <= t1[0] + flown_s]
    gaps = [b - a for a, b in itertools.pairwise(during)]
    if gaps:
        print(
            f"position reports while flying: {len(during) / (args.slots * args.slot_s):.1f} per "
            f"vehicle second (asked {settings.position_rate_hz:g} Hz), widest gap "
            f"{max(gaps) * args.speedup:.2f} vehicle s"
        )
    return 0


def report(
    args: argparse.Namespace,
    settings: FlightSettings,
    problem: Any,
    document: dict[str, Any],
    view: dict[str, Any],
    arrived: dict[int, dict[str, Any]],
) -> None:
    """Print the figures and, per target not reached on time, the physics argument."""
    targets = view["targets"]
    points = document["online"]["breaking_points_m"]
    legs = [math.dist(points[n - 1], points[n]) for n in range(1, len(points))]
    radius, v, a = settings.acceptance_radius_m, args.max_speed_mps, args.accel_mps2
    reached = [t for t in targets if t["reached_at"] is not None]
    late_vehicle_s = [t["late_s"] * args.speedup for t in reached]
    on_time = [s for s in late_vehicle_s if s <= args.tolerance * args.slot_s]
    longest = longest_leg_m(args.slot_s, v, a, radius)
    print(f"flight: {view['state']}, {len(targets)} targets sent of {problem.slots} slots")
    every = len(reached) == len(targets) == problem.slots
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
        f"{v * args.slot_s:.1f} m allowed; {sum(d > longest for d in legs)}/{len(legs)} are "
        f"longer than {longest:.1f} m, the most a vehicle at rest can close to {radius:g} m "
        f"in one {args.slot_s:g} s slot at <= {v:g} m/s and <= {a:g} m/s^2"
    )
    wall_ms = settings.slot_wall_s * 1000
    print(f"(speedup {args.speedup:g}: one slot is {wall_ms:.0f} ms of wall time)")
    impossible = 0
    for t in targets:
        late = None if t["late_s"] is None else t["late_s"] * args.speedup
        if late is not None and late <= args.tolerance * args.slot_s:
            continue
        record, after = arrived.get(t["slot"]), arrived.get(t["slot"] + 1)
        shown = "not reached" if late is None else f"late {late:+.2f} s"
        if record is None:
            print(f"  slot {t['slot']:2d}: {shown}; its arrival at the mock was not logged")
            continue
        target = (t["target_m"][0], t["target_m"][1], settings.altitude_m)
        gap = [target[i] - record["enu_m"][i] for i in range(3)]
        distance = math.sqrt(sum(g * g for g in gap))
        vel = record["velocity_enu_mps"]
        along = sum(vel[i] * gap[i] for i in range(3)) / distance if distance > 0 else 0.0
        need = time_to_radius_s(distance - radius, along, v, a)
        had = (
            after["time_s"] - record["time_s"]
            if after is not None
            else (args.tolerance + 1.0) * args.slot_s  # the last: on time until +tolerance
        )
        verdict = "no such vehicle can" if need > had else "a vehicle could"
        impossible += need > had
        print(
            f"  slot {t['slot']:2d}: {shown}, closest {t['miss_m']:.2f} m; leg "
            f"{legs[t['slot'] - 1]:.1f} m, sent {distance:.1f} m away at {along:+.2f} m/s "
            f"towards it (speed {math.sqrt(sum(x * x for x in vel)):.2f}); entering "
            f"{radius:g} m needs >= {need:.2f} s, it had {had:.2f} s: {verdict}"
        )
    best = (len(targets) - impossible) / max(len(targets), 1)
    print(
        f"physics: {impossible} of {len(targets)} targets could not be reached on time by any "
        f"vehicle at <= {v:g} m/s and <= {a:g} m/s^2 from the state it was in when the target "
        f"arrived (best possible {best:.1%} on this flight)"
    )


# -- issue 21: trajectory against position guidance on one session --------------------
def kinematic_request(args: argparse.Namespace) -> dict[str, Any]:
    """The issue's session: 30 slots of 5 s, V 10 m/s, A 2.5 m/s^2, J 5 m/s^3."""
    req = request(args.slots, args.slot_s, args.max_speed_mps)
    req["uav"].update({"max_accel_mps2": args.accel_mps2, "max_jerk_mps3": args.jerk_mps3})
    return req


def decide_session(req: dict[str, Any], args: argparse.Namespace) -> list[dict[str, Any]]:
    """The greedy session's decisions with random way point users (one realisation)."""
    problem = problem_from_request(req)
    rng = np.random.default_rng(args.seed)
    initial = [problem.users_m[0, g] for g in range(problem.n_groups)]
    area = Area(centre_m=np.zeros(2), radius_m=50.0)
    speed = (args.user_speed_mps, args.user_speed_mps)
    tracks = simulate_tracks(
        rng, initial, problem.slots, problem.slot_duration_s, speed, area, None
    )
    online = OnlinePlanner(OnlineConfig.from_problem(problem, policy="greedy"))
    out = []
    for users in tracks:
        d = online.step(users)
        out.append(
            {
                "slot": d.slot,
                "point": (float(d.breaking_point_m[0]), float(d.breaking_point_m[1])),
                "trajectory": None if d.trajectory is None else d.trajectory.to_dict(),
                "users": [np.asarray(u).reshape(-1, 2).tolist() for u in users],
                "power_w": d.power_w.tolist(),
                "rate": float(d.rates_bps_hz.sum()),
            }
        )
    return out


def fly_session(
    req: dict[str, Any],
    decisions: list[dict[str, Any]],
    guidance: str,
    args: argparse.Namespace,
) -> dict[str, Any]:
    """Fly the decisions on a fresh mock on their schedule; the figures of the flight."""
    problem = problem_from_request(req)
    mock = MockAutopilot("tcp:127.0.0.1:0", speedup=args.speedup, boot_time_s=0.0, home=ORIGIN)
    mock.start()
    settings = FlightSettings.from_plan(
        problem,
        speedup=args.speedup,
        position_rate_hz=10.0,
        guidance=guidance,
        max_accel_mps2=args.accel_mps2,
        max_jerk_mps3=args.jerk_mps3,
        stall_slots=50,
    )
    start = (float(problem.start_m[0]), float(problem.start_m[1]))
    rates = FlownRates(req, problem.slot_duration_s, args.speedup)
    try:
        with VehicleLink(mock.connection, settings=TransferSettings()) as link:
            flight = GuidedFlight(link, settings, ORIGIN, start)
            flight.start()
            flight.wait_ready(120.0)
            wait_at_rest(mock, 10.0)
            time.sleep(1.5)  # PX4 would switch to OFFBOARD here; ArduPilot streams a hover
            t1 = time.time()
            previous = start
            for d in decisions:
                # Trajectory guidance keeps an early decision until its window; position
                # guidance flies the latest decision at once, so it gets none (as before).
                lead = args.lead if guidance == "trajectory" else 0.0
                due = t1 + (d["slot"] - 1 - lead) * settings.slot_wall_s
                time.sleep(max(due - time.time(), 0.0))
                flight.decide(
                    d["slot"], d["point"], d["trajectory"] if guidance == "trajectory" else None
                )
                rates.add(
                    SlotPlan(d["slot"], previous, d["point"], d["users"], d["power_w"], d["rate"],
                             d["trajectory"])
                )  # fmt: skip
                previous = d["point"]
            view = flight.wait_state({"done", "failed", "overridden", "stalled"}, 120.0)
            time.sleep(settings.slot_wall_s)  # the last slot's window is flown to its end
            per_slot, totals = rates.view(flight.controller.t1, flight.flown())
            flight.close()
    finally:
        mock.stop()
    targets = view["targets"]
    tolerance_s = args.tolerance * settings.slot_wall_s
    on_time = [t for t in targets if t["late_s"] is not None and t["late_s"] <= tolerance_s]
    return {
        "state": view["state"],
        "on_time": len(on_time) / problem.slots,
        "reached": sum(t["reached_at"] is not None for t in targets),
        "rms": totals["tracking_error_m"]["rms"] if totals["tracking_error_m"] else math.nan,
        "max": totals["tracking_error_m"]["max"] if totals["tracking_error_m"] else math.nan,
        "planned": totals["planned_rate_bps_hz"],
        "path": totals["path_rate_bps_hz"],
        "flown": totals["flown_rate_bps_hz"],
        "complete": sum(1 for f in per_slot.values() if f["complete"]),
        "setpoints": view.get("setpoints_sent", 0),
        "slot_rms": [round(per_slot[n]["tracking_error_m"]["rms"], 1) for n in sorted(per_slot)],
    }


def compare(args: argparse.Namespace) -> int:
    """The issue's benchmark: one session, flown with trajectory and with position guidance."""
    req = kinematic_request(args)
    started = time.perf_counter()
    decisions = decide_session(req, args)
    print(
        f"session: {args.slots} slots of {args.slot_s:g} s, V {args.max_speed_mps:g} m/s, "
        f"A {args.accel_mps2:g} m/s^2, J {args.jerk_mps3:g} m/s^3, greedy, users random way "
        f"point at {args.user_speed_mps:g} m/s (seed {args.seed}); decided in "
        f"{time.perf_counter() - started:.2f} s; mock at speedup {args.speedup:g}; each "
        f"trajectory decision handed over {args.lead:.0%} of a slot before its window"
    )
    for guidance in ("trajectory", "position"):
        r = fly_session(req, decisions, guidance, args)
        print(
            f"{guidance:10s}: {r['state']}, reached within {args.tolerance:.0%} of a slot "
            f"{r['on_time']:.1%} ({r['reached']}/{args.slots} reached), tracking error RMS "
            f"{r['rms']:.2f} m (max {r['max']:.2f} m), flown/path rate "
            f"{r['flown'] / r['path']:.1%} (flown {r['flown']:.2f}, path {r['path']:.2f}, "
            f"breaking points {r['planned']:.2f} bit/s/Hz over {r['complete']} slots)"
            + (f", {r['setpoints']} setpoints" if guidance == "trajectory" else "")
        )
        if args.verbose:
            print(f"  tracking error RMS per slot (m): {r['slot_rms']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
