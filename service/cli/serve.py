"""``skycast serve [--host --port] [--mock-vehicle NAME]``: the HTTP service under uvicorn.

This is the one entry point of every deployment: ``make run``, the container
command and the systemd unit all run it, and the restart tests start it as a
subprocess.  Settings come from the environment (``SKYCAST_*``); ``--host``
and ``--port`` override ``SKYCAST_HOST`` / ``SKYCAST_PORT``.  With
``--mock-vehicle NAME`` a mock ArduPilot autopilot runs in-process on a
loopback port and is added to the configured vehicles as ``NAME``; the option
is repeatable (``--mock-vehicle uav1 --mock-vehicle uav2``: one independent
mock each, the i-th with MAVLink system id i, on a free port of its own), as
a fleet flight needs one vehicle per UAV.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from service.cli import EXIT_BAD_INPUT, CliError


def register(subparsers: Any) -> None:
    """Add the ``serve`` sub-command."""
    p = subparsers.add_parser("serve", help="run the HTTP planning service (uvicorn)")
    p.add_argument("--host", help="bind address (default SKYCAST_HOST or 127.0.0.1)")
    p.add_argument(
        "--port", type=int, help="port (default SKYCAST_PORT or 8000; 0 = any free port)"
    )
    p.add_argument(
        "--mock-vehicle",
        metavar="NAME",
        action="append",
        default=[],
        help="also run a mock autopilot in-process, configured as vehicle NAME (repeatable: "
        "one mock per NAME, the i-th with MAVLink system id i)",
    )
    p.add_argument(
        "--mock-speedup",
        type=float,
        default=5.0,
        metavar="X",
        help="flight speed-up of the mock vehicles (default 5)",
    )
    p.add_argument(
        "--root-path",
        default="",
        metavar="PREFIX",
        help="path prefix a reverse proxy serves skycast under and strips, e.g. /skycast",
    )
    p.add_argument(
        "--log-level", default="info", choices=("critical", "error", "warning", "info", "debug")
    )
    p.set_defaults(handler=_serve)


def _check_schema(settings: Any) -> None:
    """Refuse (exit 2) a database whose schema is behind, unless SKYCAST_DB_AUTO_UPGRADE=1;
    create an empty one at head (the lifespan checks again: an embedding app does too)."""
    from service.db import make_engine
    from service.db.schema import SchemaError, prepare

    engine = make_engine(settings.database_url, sqlite_synchronous=settings.sqlite_synchronous)
    try:
        state = prepare(engine, auto_upgrade=settings.db_auto_upgrade)
    except SchemaError as exc:
        raise CliError(str(exc), EXIT_BAD_INPUT) from exc
    finally:
        engine.dispose()
    print(f"skycast: database schema {state.describe()}", flush=True)


def _serve(args: argparse.Namespace) -> int:
    from service.api.app import create_app
    from service.api.server import bind, serve_forever
    from service.settings import SettingsProblem, check_settings, load_settings

    try:
        settings = load_settings()
        check_settings(settings)
    except SettingsProblem as exc:
        raise CliError(str(exc), EXIT_BAD_INPUT) from exc
    _check_schema(settings)
    host = args.host or settings.host
    port = settings.port if args.port is None else args.port
    root_path = args.root_path.rstrip("/")
    if root_path and not root_path.startswith("/"):
        raise CliError(f"--root-path: must start with '/', got {args.root_path!r}")
    if not 0 <= port <= 65535:
        raise CliError(f"--port: must be between 0 and 65535, got {port}")
    vehicles = dict(settings.vehicles)
    if len(set(args.mock_vehicle)) != len(args.mock_vehicle):
        raise CliError(f"--mock-vehicle: names must differ, got {args.mock_vehicle}")
    mocks: list[Any] = []
    if args.mock_vehicle:
        from mavlink_bridge import MockAutopilot

        for index, name in enumerate(args.mock_vehicle):
            mock = MockAutopilot(
                listen="tcp:127.0.0.1:0", speedup=args.mock_speedup, system_id=index + 1
            ).start()
            mocks.append(mock)
            vehicles[name] = mock.connection
    try:
        sock = bind(host, port)
    except OSError as exc:
        for mock in mocks:
            mock.stop()
        raise CliError(f"cannot listen on {host}:{port}: {exc.strerror}", EXIT_BAD_INPUT) from exc
    settings = settings.model_copy(
        update={"host": host, "port": sock.getsockname()[1], "vehicles": vehicles}
    )

    def started(url: str) -> None:
        print(
            f"skycast: serving on {url}  (dashboard: {url}/ui/, API docs: {url}/docs)"
            + (f"; behind a proxy at {root_path}/" if root_path else ""),
            flush=True,
        )
        for name, connection in sorted(vehicles.items()):
            print(f"skycast: vehicle {name!r} at {connection}", flush=True)
        if settings.token is None:
            print(
                "skycast: no SKYCAST_API_TOKEN set: /v1 routes are open",
                file=sys.stderr,
                flush=True,
            )

    try:
        serve_forever(
            create_app(settings),
            sock,
            started,
            log_level=args.log_level,
            root_path=root_path,
            loop=settings.event_loop,
        )
    finally:
        sock.close()
        for mock in mocks:
            mock.stop()
    return 0
