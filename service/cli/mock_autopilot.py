"""``skycast mock-autopilot``: a loopback MAVLink autopilot for tests and demos."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from typing import Any

from service.cli import EXIT_BAD_INPUT, CliError


def register(subparsers: Any) -> None:
    """Add the ``mock-autopilot`` sub-command."""
    p = subparsers.add_parser(
        "mock-autopilot", help="run a mock ArduPilot/PX4 autopilot on a loopback socket"
    )
    p.add_argument(
        "--listen",
        default="tcp:127.0.0.1:5760",
        metavar="ADDR",
        help="tcp:HOST:PORT or udp:HOST:PORT (default tcp:127.0.0.1:5760; port 0 = any)",
    )
    p.add_argument("--flavor", choices=("ardupilot", "px4"), default="ardupilot")
    p.add_argument("--speedup", type=float, default=1.0, help="vehicle clock / wall clock")
    p.add_argument(
        "--boot-time-s",
        type=float,
        default=1.0,
        help="seconds in MAV_STATE_BOOT from the first client's connection (1); a mode set "
        "meanwhile is reset to "
        "STABILIZE at its end with 'ArduPilot Ready', as ArduCopter does",
    )
    p.add_argument(
        "--target-echo",
        choices=("on_request", "never", "refused"),
        default="on_request",
        help="POSITION_TARGET_GLOBAL_INT: to a link that asks (ArduCopter), never sent, or "
        "its request refused (default on_request)",
    )
    p.add_argument(
        "--ekf-settle-s",
        type=float,
        default=0.0,
        help="seconds after boot during which arming is still refused, as SITL's EKF (0)",
    )
    p.add_argument(
        "--max-speed-mps", type=float, default=15.0, help="the vehicle's speed cap (15 m/s)"
    )
    p.add_argument(
        "--acceleration-mps2",
        type=float,
        default=2.5,
        help="acceleration and braking of guided legs (2.5 m/s^2, ArduCopter-like)",
    )
    p.add_argument("--home", metavar="LAT,LON,ALT", help="home position (deg, deg, m AMSL)")
    p.add_argument(
        "--drop",
        type=float,
        default=0.0,
        metavar="P",
        help="probability of dropping a message, each direction",
    )
    p.add_argument(
        "--duplicate",
        type=float,
        default=0.0,
        metavar="P",
        help="probability of duplicating a message",
    )
    p.add_argument(
        "--reorder",
        type=float,
        default=0.0,
        metavar="P",
        help="probability of swapping a message with the next one",
    )
    p.add_argument(
        "--delay-ms", type=float, default=0.0, metavar="MS", help="extra latency of every message"
    )
    p.add_argument("--seed", type=int, help="seed of the fault generator")
    p.add_argument(
        "--fence-capacity",
        type=int,
        metavar="N",
        help="largest geofence upload accepted, beyond it NO_SPACE (default 255; px4 64)",
    )
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set one of the vehicle's parameters (repeatable), e.g. FENCE_ACTION=4 (brake on "
        "a breach) or FENCE_ENABLE=1; the names a vehicle of the flavour has (ArduPilot "
        "FENCE_*, PX4 GF_*)",
    )
    p.add_argument(
        "--duration-s", type=float, help="stop after this many seconds (default: run until Ctrl-C)"
    )
    p.set_defaults(handler=_run)


def _home(text: str | None) -> Any:
    from mavlink_bridge import Origin
    from mavlink_bridge.mock import DEFAULT_HOME

    if text is None:
        return DEFAULT_HOME
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
        return Origin(lat, lon, alt)
    except ValueError as exc:
        raise CliError(
            f"--home: expected LAT,LON,ALT, got {text!r} ({exc})", EXIT_BAD_INPUT
        ) from exc


def _run(args: argparse.Namespace) -> int:
    from mavlink_bridge import BridgeInputError, FaultConfig, MockAutopilot

    try:
        faults = FaultConfig(
            drop=args.drop,
            duplicate=args.duplicate,
            reorder=args.reorder,
            delay_ms=args.delay_ms,
            seed=args.seed,
        )
        mock = MockAutopilot(
            args.listen,
            args.flavor,
            args.speedup,
            faults,
            args.boot_time_s,
            home=_home(args.home),
            fence_capacity=args.fence_capacity,
            ekf_settle_s=args.ekf_settle_s,
            max_speed_mps=args.max_speed_mps,
            acceleration_mps2=args.acceleration_mps2,
            target_echo=args.target_echo,
        )
    except BridgeInputError as exc:
        raise CliError(f"--{exc.field.replace('_', '-')}: {exc.message}", EXIT_BAD_INPUT) from exc
    for text in args.param:
        name, _, value = text.partition("=")
        try:
            number = float(value)
        except ValueError:
            number = float("nan")
        if not mock.params.set(name, number):
            known = ", ".join(mock.params.names())
            raise CliError(
                f"--param: expected NAME=VALUE with a known NAME ({known}) and a finite "
                f"number, got {text!r}",
                EXIT_BAD_INPUT,
            )
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with mock:
        print(
            f"mock autopilot ({args.flavor}) listening on {args.listen.split(':')[0]}:"
            f"{mock.host}:{mock.port}; connect with {mock.connection}",
            file=sys.stderr,
            flush=True,
        )
        try:
            stop.wait(args.duration_s)
        except KeyboardInterrupt:
            pass
        finally:
            signal.signal(signal.SIGTERM, previous)
        fence = mock.fence_status()
        if fence["active"]:
            print(
                f"geofence: {len(mock.fence())} items, {fence['breach_count']} breach(es)",
                file=sys.stderr,
            )
    return 0
