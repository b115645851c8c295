"""``skycast demo``: the whole system on one machine, in about half a minute.

Starts a mock ArduPilot autopilot and the service in-process (SQLite in a
temporary directory, unless ``--database-url``), then, over real HTTP:
plans the paper's scenario, runs an online session against users moving by
the paper's random way point model, uploads the plan to the mock as a
verified mission, flies it (sped up), then flies a second online session
live, slot by slot, on a second mock (:mod:`service.cli.demo_live`) and
prints a short report.

With ``--url`` it drives a service that already runs (``make run``) instead,
with its configured vehicle, pausing ``--slot-delay-s`` between slots, so that
the session and the flight can be watched on that service's dashboard.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from importlib import resources
from typing import Any

from service.cli import EXIT_VEHICLE, CliError
from service.cli.demo_live import describe, fly_live

DEMO_TIMEOUT_S = 120.0
LIVE_VEHICLE = "demo-live"


def register(subparsers: Any) -> None:
    """Add the ``demo`` sub-command."""
    p = subparsers.add_parser(
        "demo", help="plan, run online, upload and fly against a mock autopilot"
    )
    p.add_argument(
        "--speedup",
        type=float,
        default=None,
        help="mock flight speed-up (default 10; with --url 5, make run's mock)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated users")
    p.add_argument("--database-url", help="keep the demo's data here instead of a temporary SQLite")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument(
        "--url",
        help="drive this running service (e.g. http://127.0.0.1:8000, token from "
        "SKYCAST_API_TOKEN) instead of starting one; watch it on URL/ui/",
    )
    p.add_argument(
        "--vehicle", help="with --url: the configured vehicle to fly (default: the first one)"
    )
    p.add_argument(
        "--slot-delay-s",
        type=float,
        default=None,
        help="pause between slots (default 0.5 s with --url, else 0)",
    )
    p.set_defaults(handler=_demo)


def _check(response: Any, expected: int, what: str) -> dict[str, Any]:
    if response.status_code != expected:
        raise CliError(f"{what}: HTTP {response.status_code}: {response.text}", EXIT_VEHICLE)
    body: dict[str, Any] = response.json()
    return body


def _online(
    client: Any, request: dict[str, Any], seed: int, slot_delay_s: float = 0.0, watch: str = ""
) -> dict[str, Any]:
    import numpy as np

    from planner.simulation.mobility import Area, rwp_step

    session = {k: request[k] for k in ("uav", "horizon", "channel")}
    session["groups"] = [
        {"name": g["name"], "min_rate_bps_hz": g["min_rate_bps_hz"]} for g in request["groups"]
    ]
    created = _check(client.post("/v1/sessions", json=session), 201, "create session")
    if watch:
        print(
            f"skycast demo: watch the session at {watch}/ui/#/sessions/{created['id']}",
            flush=True,
        )
    rng = np.random.default_rng(seed)
    area = Area(np.zeros(2), 50.0)
    users = [
        np.array([u["position_m"] for u in g["users"]], dtype=float) for g in request["groups"]
    ]
    slot_s = request["horizon"]["duration_s"] / request["horizon"]["slots"]
    latencies, decision = [], {}
    for n in range(1, created["slots"] + 1):
        body = {
            "slot": n,
            "groups": [
                {
                    "name": g["name"],
                    "users": [
                        {"name": f"u{i + 1}", "position_m": p.tolist()} for i, p in enumerate(pos)
                    ],
                }
                for g, pos in zip(request["groups"], users, strict=True)
            ],
        }
        started = time.perf_counter()
        decision = _check(
            client.post(f"/v1/sessions/{created['id']}/slots", json=body), 200, f"slot {n}"
        )
        latencies.append(time.perf_counter() - started)
        users = [rwp_step(rng, p, (0.0, 3.0), slot_s, area) for p in users]
        time.sleep(slot_delay_s)
    return {
        "session": created["id"],
        "slots": created["slots"],
        "total_rate_bps_hz": decision["total_rate_bps_hz"],
        "reached_end": decision["breaking_point_m"] == request["uav"]["end_m"],
        "median_slot_ms": 1e3 * sorted(latencies)[len(latencies) // 2],
    }


def _fly(
    client: Any, plan: dict[str, Any], speedup: float, vehicle: str = "demo"
) -> dict[str, Any]:
    from mavlink_bridge.mock import DEFAULT_HOME

    origin = {
        "lat_deg": DEFAULT_HOME.lat_deg,
        "lon_deg": DEFAULT_HOME.lon_deg,
        "alt_m": DEFAULT_HOME.alt_m,
    }
    upload = _check(
        client.post(
            f"/v1/vehicles/{vehicle}/mission", json={"plan_id": plan["id"], "origin": origin}
        ),
        200,
        "upload",
    )
    _check(client.post(f"/v1/vehicles/{vehicle}/start"), 200, "start")
    last = upload["items_sent"] - 1
    flight_s = len(plan["power_w"]) * plan["slot_duration_s"]
    deadline = time.monotonic() + 3 * flight_s / speedup + 30
    started = time.monotonic()
    status: dict[str, Any] = {}
    while time.monotonic() < deadline:
        status = _check(client.get(f"/v1/vehicles/{vehicle}"), 200, "status")
        if last in status["reached_items"]:
            break
        time.sleep(0.1)
    else:
        raise CliError(f"the mock did not reach item {last} in time: {status}", EXIT_VEHICLE)
    return {
        "items_sent": upload["items_sent"],
        "verified": upload["verified"],
        "upload_s": upload["elapsed_s"],
        "reached_items": len(status["reached_items"]),
        "flight_wall_s": time.monotonic() - started,
        "speedup": speedup,
    }


def _demo(args: argparse.Namespace) -> int:
    import httpx

    from mavlink_bridge import MockAutopilot
    from service.api.app import create_app
    from service.api.server import ServerThread
    from service.settings import Settings

    request = json.loads(resources.files("planner").joinpath("examples/paper.json").read_text())
    if args.url:
        if args.speedup is None:
            args.speedup = 5.0  # skycast serve --mock-vehicle's default (make run)
        return _demo_remote(args, request)
    if args.speedup is None:
        args.speedup = 10.0
    with (
        tempfile.TemporaryDirectory(prefix="skycast-demo-") as tmp,
        MockAutopilot(listen="tcp:127.0.0.1:0", speedup=args.speedup, boot_time_s=1.0) as mock,
        MockAutopilot(listen="tcp:127.0.0.1:0", speedup=args.speedup, boot_time_s=1.0) as live,
    ):
        settings = Settings(
            database_url=args.database_url or f"sqlite:///{tmp}/demo.db",
            vehicles={"demo": mock.connection, LIVE_VEHICLE: live.connection},
            api_token=None,
            host="127.0.0.1",
            plan_workers=1,
            slot_workers=1,
        )
        with (
            ServerThread(create_app(settings)) as server,
            httpx.Client(base_url=server.url, timeout=DEMO_TIMEOUT_S) as client,
        ):
            print(
                f"skycast demo: service at {server.url} (docs {server.url}/docs), "
                f"mock autopilot at {mock.connection}"
            )
            plan = _check(client.post("/v1/plans", json=request), 201, "plan")
            online = _online(client, request, args.seed, args.slot_delay_s or 0.0)
            flight = _fly(client, plan, args.speedup)
            flown = fly_live(client, request, LIVE_VEHICLE, args.speedup, args.seed)
    _report(args, plan, online, flight, flown)
    return 0


def _demo_remote(args: argparse.Namespace, request: dict[str, Any]) -> int:
    """The same tour against a running service (``--url``), watchable on its dashboard."""
    import os

    import httpx

    url = str(args.url).rstrip("/")
    token = os.environ.get("SKYCAST_API_TOKEN")
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    delay = 0.5 if args.slot_delay_s is None else args.slot_delay_s
    try:
        with httpx.Client(base_url=url, headers=headers, timeout=DEMO_TIMEOUT_S) as client:
            vehicles = _check(client.get("/v1/vehicles"), 200, "vehicles")["items"]
            names = [v["name"] for v in vehicles]
            vehicle = args.vehicle or (names[0] if names else None)
            if vehicle is not None and vehicle not in names:
                raise CliError(f"--vehicle: {vehicle!r} is not configured there ({names})")
            print(f"skycast demo: driving {url} (dashboard {url}/ui/)")
            plan = _check(client.post("/v1/plans", json=request), 201, "plan")
            print(f"skycast demo: plan at {url}/ui/#/plans/{plan['id']}")
            online = _online(client, request, args.seed, delay, watch=url)
            flight = flown = None
            if vehicle is not None:

                def announce(sid: str) -> None:
                    print(
                        f"skycast demo: flying a session live on {vehicle!r}: "
                        f"watch it at {url}/ui/#/sessions/{sid}",
                        flush=True,
                    )

                flown = fly_live(client, request, vehicle, args.speedup, args.seed, announce)
                print(f"skycast demo: flying the plan as a mission: {url}/ui/#/vehicles")
                flight = _fly(client, plan, args.speedup, vehicle)
    except httpx.HTTPError as exc:
        raise CliError(f"--url: {url}: {exc}") from exc
    _report(args, plan, online, flight, flown)
    return 0


def _report(
    args: argparse.Namespace,
    plan: dict[str, Any],
    online: dict[str, Any],
    flight: dict[str, Any] | None,
    live: dict[str, Any] | None = None,
) -> None:
    report = {
        "plan": {
            "id": plan["id"],
            "method": plan["method"],
            "total_rate_bps_hz": plan["total_rate_bps_hz"],
            "upper_bound_bps_hz": plan["upper_bound_bps_hz"],
            "solve_time_s": plan["solve_time_s"],
        },
        "online": online,
        "flight": flight,
        "live": live,
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print_report(report)


def _print_report(report: dict[str, Any]) -> None:
    plan, online, flight = report["plan"], report["online"], report["flight"]
    bound = plan["upper_bound_bps_hz"]
    print(
        f"plan     {plan['method']}: {plan['total_rate_bps_hz']:.3f} bit/s/Hz"
        + (f" (upper bound {bound:.3f})" if bound is not None else "")
        + f" in {plan['solve_time_s'] * 1e3:.0f} ms"
    )
    print(
        f"online   {online['slots']} slots with moving users: "
        f"{online['total_rate_bps_hz']:.3f} bit/s/Hz, "
        f"end point {'reached' if online['reached_end'] else 'MISSED'}, "
        f"median slot round trip {online['median_slot_ms']:.1f} ms"
    )
    if flight is None:
        print("mission  not flown: the service has no vehicle configured")
        return
    print(
        f"mission  {flight['items_sent']} items uploaded and verified in "
        f"{flight['upload_s']:.2f} s; "
        f"flown at {flight['speedup']:g}x: {flight['reached_items']} items reached in "
        f"{flight['flight_wall_s']:.1f} s wall time"
    )
    if report.get("live") is not None:
        print(describe(report["live"]))
