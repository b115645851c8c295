"""``skycast simulate ... --fly CONN``: the online simulation flown in closed loop on a vehicle.

Each slot's decision becomes the vehicle's next target the moment it is made
(:class:`~mavlink_bridge.flight.guided.GuidedFlight` over one
:class:`~mavlink_bridge.link.VehicleLink`); the simulation then waits for the
slot's real time, tau / speedup, before deciding the next one, exactly as a
live session would.  One progress line per slot goes to standard error; the
printed JSON gains ``flight``, shaped like ``GET /v1/sessions/{id}/flight``.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from typing import Any

from service.cli import EXIT_BAD_INPUT, EXIT_VEHICLE, CliError

END_STATES = {"done", "failed", "overridden", "aborted", "stalled"}


def add_arguments(s: argparse.ArgumentParser) -> None:
    """The ``--fly`` options of ``skycast simulate``."""
    s.add_argument(
        "--fly",
        metavar="CONN",
        help="fly each decision on a vehicle (tcp:HOST:PORT, udpin:..., udpout:...)",
    )
    s.add_argument(
        "--origin",
        metavar="LAT,LON,ALT",
        help="geodetic origin of the request's east-north frame (with --fly)",
    )
    s.add_argument(
        "--speedup",
        type=float,
        default=1.0,
        help="the vehicle's clock rate (SITL/mock --speedup): slots last tau / K (1)",
    )
    s.add_argument("--finish", choices=("hover", "land", "rtl"), default="hover")
    s.add_argument("--acceptance-radius-m", type=float, default=2.0)
    s.add_argument("--arm-timeout-s", type=float, default=120.0)


def _origin(text: str | None) -> Any:
    from mavlink_bridge import BridgeInputError, Origin

    if text is None:
        raise CliError("--origin: required with --fly (LAT,LON,ALT)", EXIT_BAD_INPUT)
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
        return Origin(lat, lon, alt)
    except ValueError as exc:
        raise CliError(f"--origin: expected LAT,LON,ALT, got {text!r}", EXIT_BAD_INPUT) from exc
    except BridgeInputError as exc:
        raise CliError(f"--{exc}", EXIT_BAD_INPUT) from exc


def fly(
    args: argparse.Namespace, problem: Any, run: Callable[..., dict[str, Any]]
) -> dict[str, Any]:
    """Run ``run(on_slot=...)`` (the simulation) while flying its decisions; add ``flight``."""
    from rich.console import Console

    from mavlink_bridge import BridgeError, BridgeInputError, VehicleLink
    from mavlink_bridge.flight import FlightSettings, GuidedFlight

    origin = _origin(args.origin)
    for name in ("speedup", "acceptance_radius_m", "arm_timeout_s"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            raise CliError(f"--{name.replace('_', '-')}: must be > 0, got {value!r}")
    try:
        settings = FlightSettings.from_plan(
            problem,
            speedup=args.speedup,
            acceptance_radius_m=args.acceptance_radius_m,
            finish=args.finish,
            arm_timeout_s=args.arm_timeout_s,
            position_rate_hz=10.0,
        )
        link = VehicleLink(args.fly)
    except BridgeInputError as exc:
        raise CliError(f"--fly: {exc}", EXIT_BAD_INPUT) from exc
    console = Console(stderr=True)
    start = (float(problem.start_m[0]), float(problem.start_m[1]))
    # Compile (or load) the planner's kernels before the vehicle is armed, so that no
    # slot's decision waits for the compiler while it flies.
    from planner import warm_up

    warm_up()
    with link:
        flight = GuidedFlight(link, settings, origin, start)
        try:
            flight.start()
            console.print(f"taking off to {settings.altitude_m:g} m, then q[0] {list(start)}")
            flight.wait_ready(settings.arm_timeout_s + settings.takeoff_timeout_s)
            clock = _SlotClock(settings.slot_wall_s)

            def on_slot(decision: Any) -> None:
                clock.wait(decision.slot)
                target = (float(decision.breaking_point_m[0]), float(decision.breaking_point_m[1]))
                flight.decide(decision.slot, target)
                console.print(_progress(flight.view(), decision.slot, settings.slots, target))

            document = run(on_slot=on_slot)
            end = settings.slot_wall_s * (settings.stall_slots + 1) + 60.0
            try:
                flight.wait_state(END_STATES, end)
            except BridgeError as exc:
                console.print(f"flight did not finish: {exc}", markup=False)
            view = flight.view()
        except BridgeError as exc:
            raise CliError(f"--fly {args.fly}: {exc}", EXIT_VEHICLE) from exc
        finally:
            flight.close()
    view["vehicle"] = args.fly
    reached = [t for t in view["targets"] if t["reached_at"] is not None]
    late = [t["late_s"] for t in reached]
    console.print(
        f"flight {view['state']}: {len(reached)}/{len(view['targets'])} targets reached"
        + (f", worst late {max(late):+.2f} s" if late else ""),
        markup=False,
    )
    document["flight"] = view
    return document


class _SlotClock:
    """Slot n is decided at t1 + (n - 1) tau / speedup, t1 being slot 1's decision."""

    def __init__(self, slot_wall_s: float) -> None:
        self.slot_wall_s = slot_wall_s
        self.t1: float | None = None

    def wait(self, slot: int) -> None:
        if self.t1 is None:
            self.t1 = time.time() - (slot - 1) * self.slot_wall_s
            return
        delay = self.t1 + (slot - 1) * self.slot_wall_s - time.time()
        if delay > 0:
            time.sleep(delay)


def _progress(view: dict[str, Any], slot: int, slots: int, target: tuple[float, float]) -> str:
    """``slot 3/30  target [12.3, -4.5] m  to go 9.8 m  slot 2 late -0.12 s  flying``."""
    position = view.get("position_m")
    to_go = "?" if position is None else f"{math.dist(position, target):.1f}"
    rows = {t["slot"]: t for t in view["targets"]}
    previous = rows.get(slot - 1)
    if previous is None:
        late = ""
    elif previous["late_s"] is None:
        late = f"  slot {slot - 1} not reached yet"
    else:
        late = f"  slot {slot - 1} late {previous['late_s']:+.2f} s"
    return (
        f"slot {slot}/{slots}  target [{target[0]:.1f}, {target[1]:.1f}] m  "
        f"to go {to_go} m{late}  {view['state']}"
    )
