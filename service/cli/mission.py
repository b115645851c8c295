"""``skycast mission upload|download|export|fly``: plans onto a vehicle over MAVLink."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from service.cli import EXIT_BAD_INPUT, EXIT_VEHICLE, CliError, write_output

if TYPE_CHECKING:
    from mavlink_bridge import Fence, Mission, TransferSettings

MISSION_TYPES = {"mission": 0, "fence": 1, "rally": 2}


def register(subparsers: Any) -> None:
    """Add ``mission`` and its sub-commands."""
    parser = subparsers.add_parser("mission", help="upload, download, export and fly missions")
    sub = parser.add_subparsers(dest="mission_command", required=True, metavar="ACTION")

    def mission_options(p: argparse.ArgumentParser) -> None:
        p.add_argument("result", help="plan result JSON file ('-' for standard input)")
        p.add_argument(
            "--origin",
            required=True,
            metavar="LAT,LON,ALT",
            help="geodetic origin of the plan's east-north frame (deg, deg, m)",
        )
        p.add_argument("--no-takeoff", action="store_true", help="omit MAV_CMD_NAV_TAKEOFF")
        p.add_argument(
            "--finish",
            choices=("hover", "land", "rtl"),
            default="hover",
            help="what to do after the last breaking point (default hover)",
        )
        p.add_argument("--no-home", action="store_true", help="no home placeholder at seq 0 (PX4)")
        p.add_argument(
            "--no-fence",
            action="store_true",
            help="leave out the plan's airspace geofence (uploaded / exported by default)",
        )

    def link_options(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--connect",
            required=True,
            metavar="CONN",
            help="tcp:HOST:PORT, udpin:HOST:PORT or udpout:HOST:PORT",
        )
        p.add_argument("--timeout-s", type=float, default=1.5, help="protocol timeout (1.5 s)")
        p.add_argument("--retries", type=int, default=5, help="resends before giving up (5)")

    up = sub.add_parser(
        "upload",
        help="upload a plan as a mission (and its airspace as the geofence), verified by read-back",
    )
    mission_options(up)
    link_options(up)
    up.add_argument(
        "--replace-active",
        action="store_true",
        help="replace the mission of a vehicle that is armed and flying one (refused otherwise)",
    )
    up.add_argument(
        "--max-origin-offset-m",
        type=float,
        default=None,
        metavar="M",
        help="refuse an origin farther than M from the vehicle's home "
        "(default SKYCAST_MAX_ORIGIN_OFFSET_M or 500)",
    )
    up.add_argument(
        "--allow-origin-offset",
        action="store_true",
        help="accept an origin however far from the vehicle's home",
    )
    up.set_defaults(handler=_upload)

    down = sub.add_parser(
        "download", help="download the vehicle's mission, geofence or rally points as JSON items"
    )
    link_options(down)
    down.add_argument(
        "--type",
        choices=tuple(MISSION_TYPES),
        default="mission",
        dest="mission_type",
        help="which store: mission (0, default), fence (1) or rally (2)",
    )
    down.add_argument("-o", "--output", help="write the JSON here instead of standard output")
    down.set_defaults(handler=_download)

    exp = sub.add_parser("export", help="write a plan as a QGroundControl .plan or WPL file")
    mission_options(exp)
    exp.add_argument("--format", required=True, choices=("qgc-plan", "wpl"), dest="file_format")
    exp.add_argument("-o", "--output", required=True, help="file to write ('-': standard output)")
    exp.set_defaults(handler=_export)

    fly = sub.add_parser("fly", help="arm, start the uploaded mission and follow it")
    link_options(fly)
    fly.add_argument(
        "--max-time-s",
        type=float,
        default=3600.0,
        help="give up after this long without the last item reached (3600 s)",
    )
    fly.add_argument("--no-arm", action="store_true", help="do not send the arm command")
    fly.add_argument(
        "--arm-timeout-s",
        type=float,
        default=120.0,
        help="wait this long for the vehicle to become armable, showing its reasons (120 s)",
    )
    fly.set_defaults(handler=_fly)


def _read_json(path: str) -> Any:
    try:
        text = sys.stdin.read() if path == "-" else Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise CliError(f"{path}: cannot read: {exc.strerror}", EXIT_BAD_INPUT) from exc
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise CliError(
            f"{path}: not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}"
        ) from exc


def _write(text: str, output: str | None) -> None:
    if not output:
        sys.stdout.write(text)
        return
    write_output(text, output)


def _origin(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise CliError(f"--origin: expected LAT,LON,ALT (three numbers), got {text!r}")
    return values[0], values[1], values[2]


def _mission(args: argparse.Namespace) -> tuple[Mission, Fence | None]:
    """The plan's mission and, unless ``--no-fence``, its airspace geofence (or None)."""
    from mavlink_bridge import BridgeInputError, Origin, build_mission, fence_for_result

    try:
        origin = Origin(*_origin(args.origin))
        result = _read_json(args.result)
        if (
            isinstance(result, dict)
            and "breaking_points_m" not in result
            and {"uav", "horizon"} <= set(result)
        ):
            raise CliError(
                f"{args.result}: this is a plan request, not a plan result; plan it first "
                f"(skycast plan {args.result} -o result.json) and give the result"
            )
        mission = build_mission(
            result,
            origin,
            takeoff=not args.no_takeoff,
            finish=args.finish,
            include_home=not args.no_home,
        )
        fence = None if args.no_fence else fence_for_result(result, origin)
    except BridgeInputError as exc:
        raise CliError(
            f"{args.result}: {exc}" if not exc.field.startswith("origin") else f"--{exc}",
            EXIT_BAD_INPUT,
        ) from exc
    return mission, fence


def _settings(args: argparse.Namespace) -> TransferSettings:
    from mavlink_bridge import BridgeInputError, TransferSettings

    try:
        return TransferSettings(timeout_s=args.timeout_s, retries=args.retries)
    except BridgeInputError as exc:
        option = exc.field.removeprefix("settings.").replace("_", "-")
        raise CliError(f"--{option}: {exc.message}", EXIT_BAD_INPUT) from exc


def _link(args: argparse.Namespace, settings: Any = None) -> Any:
    from mavlink_bridge import BridgeInputError, VehicleLink

    try:
        return VehicleLink(args.connect, settings=settings or _settings(args))
    except BridgeInputError as exc:
        raise CliError(f"--connect: {exc.message}", EXIT_BAD_INPUT) from exc


def _max_origin_offset_m(args: argparse.Namespace) -> float:
    if args.max_origin_offset_m is not None:
        value, name = float(args.max_origin_offset_m), "--max-origin-offset-m"
    else:
        raw = os.environ.get("SKYCAST_MAX_ORIGIN_OFFSET_M", "500")
        name = "SKYCAST_MAX_ORIGIN_OFFSET_M"
        try:
            value = float(raw)
        except ValueError:
            value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise CliError(f"{name}: must be a positive number of metres")
    return value


def _check_upload_safety(args: argparse.Namespace, link: Any, mission: Mission) -> None:
    """Exit 5 before replacing a mission being flown or anchoring one far from home."""
    import pymap3d

    status = link.wait_heartbeat()
    if status.flying_mission and not args.replace_active:
        raise CliError(
            f"the vehicle is armed and flying a mission in {status.mode}: uploading would "
            "replace the mission it is flying; add --replace-active to do so",
            EXIT_VEHICLE,
        )
    limit = _max_origin_offset_m(args)
    home = link.home()
    if home is None or args.allow_origin_offset:
        return
    origin = mission.origin
    east, north, _ = pymap3d.geodetic2enu(
        origin.lat_deg, origin.lon_deg, origin.alt_m, home.lat_deg, home.lon_deg, home.alt_m
    )
    offset = math.hypot(east, north)
    if offset > limit:
        raise CliError(
            f"--origin ({origin.lat_deg:.7f}, {origin.lon_deg:.7f}, {origin.alt_m:g} m) is "
            f"{offset:.0f} m from the vehicle's home ({home.lat_deg:.7f}, {home.lon_deg:.7f}, "
            f"{home.alt_m:g} m), more than {limit:g} m; check the origin, or add "
            "--allow-origin-offset",
            EXIT_VEHICLE,
        )


def _upload(args: argparse.Namespace) -> int:
    mission, fence = _mission(args)
    with _link(args) as link:
        _check_upload_safety(args, link, mission)
        report = link.upload(mission, fence)
    out = report.to_dict()
    out["max_hold_rounding_error_s"] = mission.max_hold_error_s
    out["fence"] = fence.summary() if fence is not None else None
    _write(json.dumps(out, indent=2) + "\n", None)
    return 0


def _download(args: argparse.Namespace) -> int:
    with _link(args) as link:
        items = link.download(MISSION_TYPES[args.mission_type])
    _write(json.dumps([item.to_dict() for item in items], indent=2) + "\n", args.output)
    return 0


def _export(args: argparse.Namespace) -> int:
    from mavlink_bridge import to_qgc_plan, to_wpl

    mission, fence = _mission(args)
    if args.file_format == "qgc-plan":
        text = json.dumps(to_qgc_plan(mission, fence), indent=2) + "\n"
    else:
        text = to_wpl(mission)
        if fence is not None:
            sys.stderr.write(
                f"skycast: the WPL format has no geofence: {fence.summary()} not written "
                "(use --format qgc-plan, or `skycast mission upload`, to keep it)\n"
            )
    _write(text, None if args.output == "-" else args.output)
    return 0


def _fly(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from mavlink_bridge import BridgeInputError, TransferSettings
    from mavlink_bridge.mission.timeline import breaking_point_timeline, nav_reached

    if not (math.isfinite(args.arm_timeout_s) and args.arm_timeout_s > 0):
        raise CliError(f"--arm-timeout-s: must be > 0, got {args.arm_timeout_s!r}")
    try:
        # A vehicle still booting is waited for as long as arming is.
        settings = TransferSettings(
            timeout_s=args.timeout_s,
            retries=args.retries,
            ready_timeout_s=max(10.0, args.arm_timeout_s),
        )
    except BridgeInputError as exc:
        option = exc.field.removeprefix("settings.").replace("_", "-")
        raise CliError(f"--{option}: {exc.message}", EXIT_BAD_INPUT) from exc
    console = Console(stderr=True)
    with _link(args, settings) as link:
        items = link.download()
        if len(items) < 2:
            raise CliError("the vehicle holds no mission to fly; upload one first", 5)
        last = len(items) - 1
        first = 1 if link.wait_heartbeat().autopilot == "ardupilot" else 0
        _request_streams(link, console)
        # Only NAV commands (ids below 100) are ever reported as reached.
        navigation = [i.seq for i in items if i.command < 100 and i.seq >= first]

        def refused(reason: str) -> None:
            console.print(f"waiting for the vehicle to be armable: {reason}", markup=False)

        link.start(arm=not args.no_arm, arm_timeout_s=args.arm_timeout_s, on_refusal=refused)
        columns = (
            TextColumn("{task.description}"),
            BarColumn(),
            TextColumn("item {task.fields[seq]}"),
            TimeElapsedColumn(),
        )
        with Progress(*columns, console=console) as bar:
            task = bar.add_task("flying", total=len(navigation), seq="-")

            def show(status: Any) -> None:
                # ArduCopter names a waypoint by the DO command after it (nav_reached).
                reached = [s for s in nav_reached(items, status.reached_at_s) if s in navigation]
                bar.update(
                    task,
                    completed=len(reached),
                    seq=status.current_item,
                    description=f"{status.mode} {'armed' if status.armed else 'disarmed'}",
                )

            status = link.wait_reached(last, args.max_time_s, on_status=show)
    timeline = breaking_point_timeline(items, status.reached_at_s, first_seq=first)
    for row in timeline:
        reached = "not reached" if row["reached_s"] is None else f"reached {row['reached_s']:.2f} s"
        late = "" if row["late_s"] is None else f" (late {row['late_s']:+.2f} s)"
        where = f"q[{row['n']}] item {row['seq']}"
        console.print(
            f"{where}: scheduled {row['scheduled_s']:.2f} s, {reached}{late}", markup=False
        )
    if status.fence_breach_count:
        console.print(
            f"geofence: {status.fence_breach_count} breach(es) reported (FENCE_STATUS)",
            markup=False,
        )
    summary = {
        "reached_items": list(status.reached_items),
        "last_item": last,
        "mode": status.mode,
        "breaking_points": timeline,
        # FENCE_STATUS as last heard (null: the vehicle sent none, e.g. no fence stored).
        "fence_breached": status.fence_breached,
        "fence_breach_count": status.fence_breach_count,
    }
    _write(json.dumps(summary) + "\n", None)
    return 0


# What `mission fly` reads, asked for on its own link: ArduCopter streams a
# message on a link only when that link asked (GLOBAL_POSITION_INT stamps the
# reached items with the vehicle clock; MISSION_CURRENT feeds the progress).
FLY_STREAMS = ((33, "GLOBAL_POSITION_INT", 100_000.0), (42, "MISSION_CURRENT", 1_000_000.0))


def _request_streams(link: Any, console: Any) -> None:
    from mavlink_bridge import BridgeError

    for message_id, name, interval_us in FLY_STREAMS:
        try:
            link.command(511, [message_id, interval_us], f"SET_MESSAGE_INTERVAL {name}")
        except BridgeError as exc:
            console.print(f"{name} not requested: {exc}", markup=False)
