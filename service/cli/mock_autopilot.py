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
        help="WPNAV_ACCEL in m/s^2: acceleration and braking of guided legs (2.5)",
    )
    limits = p.add_argument_group(
        "guided parameters (answered to PARAM_REQUEST_READ, used by the motion)"
    )
    limits.add_argument(
        "--wpnav-speed", type=float, default=1000.0, metavar="CM_S",
        help="WPNAV_SPEED, cm/s: the speed GUIDED starts with and the position correction's "
        "cap (1000)",
    )  # fmt: skip
    limits.add_argument(
        "--wpnav-accel", type=float, metavar="CM_S2",
        help="WPNAV_ACCEL, cm/s^2 (250; the same as --acceleration-mps2 x 100)",
    )  # fmt: skip
    limits.add_argument(
        "--psc-jerk-xy", type=float, default=5.0, metavar="M_S3", help="PSC_JERK_XY, m/s^3 (5)"
    )
    limits.add_argument(
        "--angle-max", type=float, default=4500.0, metavar="CDEG",
        help="ANGLE_MAX, centidegrees (4500)",
    )  # fmt: skip
    limits.add_argument(
        "--guid-options", type=int, default=0, metavar="BITS",
        help="GUID_OPTIONS (0; bit 6 = 64: waypoint navigation for position targets)",
    )  # fmt: skip
    limits.add_argument(
        "--param-names", choices=("4.6", "4.7", "px4", "none"),
        help="spelling answered: ArduCopter <= 4.6 (WPNAV_SPEED cm/s ..., the ardupilot "
        "default), 4.7+ (WP_SPD m/s, WP_ACC m/s^2, PSC_NE_JERK, ATC_ANGLE_MAX deg), PX4 "
        "(MPC_XY_VEL_MAX ..., the px4 default) or none (no parameter answers)",
    )  # fmt: skip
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
        "--vehicles",
        type=int,
        default=1,
        metavar="K",
        help="run K independent vehicles (default 1): vehicle i (1-based) has MAVLink system "
        "id i and listens on the --listen port + (i-1) (port 0: each its own free port); "
        "each is printed as one vehicle is",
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


_PARAM_FLAGS = {
    "wpnav_speed_mps": "--wpnav-speed",
    "acceleration_mps2": "--wpnav-accel",
    "jerk_mps3": "--psc-jerk-xy",
    "angle_max_deg": "--angle-max",
    "guid_options": "--guid-options",
}


def _acceleration_mps2(args: argparse.Namespace) -> float:
    if args.acceleration_mps2 is not None and args.wpnav_accel is not None:
        raise CliError(
            "--wpnav-accel: give it or --acceleration-mps2, not both (the same WPNAV_ACCEL)",
            EXIT_BAD_INPUT,
        )
    if args.wpnav_accel is not None:
        return float(args.wpnav_accel) / 100.0
    return 2.5 if args.acceleration_mps2 is None else float(args.acceleration_mps2)


def _listen_of(listen: str, index: int) -> str:
    """Vehicle ``index``'s (0-based) address: the --listen port + index (0 stays 0)."""
    scheme, sep, rest = listen.partition(":")
    host, colon, port = rest.rpartition(":")
    if not (sep and colon and port.isdigit()):
        return listen  # malformed: the mock's own check names it
    number = int(port)
    if number and number + index > 65535:
        raise CliError(
            f"--vehicles: port {number} + {index} is beyond 65535", EXIT_BAD_INPUT
        )
    return f"{scheme}:{host}:{number + index if number else 0}"


def _mock(args: argparse.Namespace, listen: str, system_id: int) -> Any:
    from mavlink_bridge import BridgeInputError, FaultConfig, MockAutopilot

    acceleration = _acceleration_mps2(args)
    try:
        faults = FaultConfig(
            drop=args.drop,
            duplicate=args.duplicate,
            reorder=args.reorder,
            delay_ms=args.delay_ms,
            seed=args.seed,
        )
        mock = MockAutopilot(
            listen,
            args.flavor,
            args.speedup,
            faults,
            args.boot_time_s,
            home=_home(args.home),
            fence_capacity=args.fence_capacity,
            ekf_settle_s=args.ekf_settle_s,
            max_speed_mps=args.max_speed_mps,
            acceleration_mps2=acceleration,
            target_echo=args.target_echo,
            wpnav_speed_mps=args.wpnav_speed / 100.0,
            jerk_mps3=args.psc_jerk_xy,
            angle_max_deg=args.angle_max / 100.0,
            guid_options=args.guid_options,
            param_names=args.param_names,
            system_id=system_id,
        )
    except BridgeInputError as exc:
        flag = _PARAM_FLAGS.get(exc.field, f"--{exc.field.replace('_', '-')}")
        if exc.field == "acceleration_mps2" and args.wpnav_accel is None:
            flag = "--acceleration-mps2"
        raise CliError(f"{flag}: {exc.message}", EXIT_BAD_INPUT) from exc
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
    return mock


def _summary(args: argparse.Namespace, mock: Any, label: str) -> None:
    from mavlink_bridge.mock.params import SPELLINGS

    limits = {row[0] for row in SPELLINGS[mock.params.spelling]}
    values = [
        f"{m.param_id}={m.param_value:g}" for m in mock.params.read_all() if m.param_id in limits
    ]
    print(
        f"{label}parameters ({mock.params.spelling}): {', '.join(values) or 'none'}",
        file=sys.stderr,
        flush=True,
    )
    fence = mock.fence_status()
    if fence["active"]:
        print(
            f"{label}geofence: {len(mock.fence())} items, {fence['breach_count']} breach(es)",
            file=sys.stderr,
        )


def _run(args: argparse.Namespace) -> int:
    if not 1 <= args.vehicles <= 255:
        raise CliError(
            f"--vehicles: must be between 1 and 255 (MAVLink system ids), got {args.vehicles}",
            EXIT_BAD_INPUT,
        )
    mocks = [_mock(args, _listen_of(args.listen, i), i + 1) for i in range(args.vehicles)]
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    started: list[Any] = []
    try:
        for mock in mocks:
            mock.start()
            started.append(mock)
            # One vehicle prints exactly as before; K of them say which is which.
            label = ""
            if len(mocks) > 1:
                label = f"vehicle {mock.system_id} (system id {mock.system_id}): "
            print(
                f"{label}mock autopilot ({args.flavor}) listening on "
                f"{args.listen.split(':')[0]}:{mock.host}:{mock.port}; connect with "
                f"{mock.connection}",
                file=sys.stderr,
                flush=True,
            )
        try:
            stop.wait(args.duration_s)
        except KeyboardInterrupt:
            pass
        finally:
            signal.signal(signal.SIGTERM, previous)
        for mock in mocks:
            _summary(args, mock, f"vehicle {mock.system_id}: " if len(mocks) > 1 else "")
    finally:
        for mock in started:
            mock.stop()
    return 0
