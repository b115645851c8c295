"""Live-flight command latency: slot update posted -> SET_POSITION_TARGET received by the vehicle.

Everything real on loopback: the service under uvicorn (in this process, its
own solver process, a temporary SQLite file), the mock autopilot over MAVLink
on TCP, one flight of a 200-slot greedy session.  Each slot update is posted
over HTTP (keep-alive), decided by the planner, stored, handed to the flight
and sent to the vehicle; the figure is from just before the POST to the
moment the mock took the SET_POSITION_TARGET_GLOBAL_INT off its socket (both
``time.monotonic()`` in this process), so it includes the decision, the
database commit and the MAVLink send.  The next update is posted once the
previous answer is back (updates are never queued behind each other).

Printed: p50, p99 and max over the slots, beside the HTTP round trip of the
same requests and the mean time of the planner's decision (the service's
``skycast_solve_duration_seconds``); the issue's target is p99 <= 25 ms.

The HTTP round trip is the target's latency plus the rest of the answer (the
energy and clearance figures from the decided slots, kept in memory).  It used
to show a p99 of ~140 ms: full garbage collections of the whole process (the
planner, FastAPI and pymavlink loaded: 50-120 ms each, about one a second
here), which the service now avoids by freezing its start-up objects, and a
re-read of every decision with its slot body after each hand-over.  Neither
was the vehicle link: pymavlink's TCP client and the mock set TCP_NODELAY.

    .venv/bin/python bench/bench_flight_latency.py            # 200 slots
    .venv/bin/python bench/bench_flight_latency.py --slots 50 --json
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from mavlink_bridge import MockAutopilot
from mavlink_bridge.mock import DEFAULT_HOME
from service.api.app import create_app
from service.api.server import ServerThread
from service.settings import Settings

EXAMPLE = Path(__file__).resolve().parent.parent / "planner" / "examples" / "paper.json"
SPEEDUP = 20.0
TIMEOUT_S = 10.0


def session_body(slots: int) -> dict[str, Any]:
    """The paper's platform over ``slots`` slots of 5 s at 5 m/s (legs a copter can follow)."""
    req = json.loads(EXAMPLE.read_text(encoding="utf-8"))
    body = {k: copy.deepcopy(req[k]) for k in ("uav", "horizon", "channel")}
    body["uav"]["max_speed_mps"] = 5.0
    body["horizon"] = {"duration_s": 5.0 * slots, "slots": slots}
    body["groups"] = [
        {"name": g["name"], "min_rate_bps_hz": g["min_rate_bps_hz"]} for g in req["groups"]
    ]
    return body


def slot_update(request: dict[str, Any], slot: int) -> dict[str, Any]:
    """The paper's users, still, at ``slot``."""
    groups = [
        {
            "name": g["name"],
            "users": [{"name": u["name"], "position_m": u["position_m"]} for u in g["users"]],
        }
        for g in request["groups"]
    ]
    return {"slot": slot, "groups": groups}


def percentile(values: list[float], q: float) -> float:
    """Nearest-rank percentile."""
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, round(q / 100 * len(ordered)) - 1))]


def wait_for(predicate: Any, what: str) -> None:
    end = time.monotonic() + 60
    while not predicate():
        if time.monotonic() > end:
            raise SystemExit(f"bench_flight_latency: timed out waiting for {what}")
        time.sleep(0.01)


def run(slots: int) -> dict[str, Any]:
    """Fly one session of ``slots`` slots; the latency figures."""
    request = json.loads(EXAMPLE.read_text(encoding="utf-8"))
    origin = {"lat_deg": DEFAULT_HOME.lat_deg, "lon_deg": DEFAULT_HOME.lon_deg,
              "alt_m": DEFAULT_HOME.alt_m}  # fmt: skip
    with (
        tempfile.TemporaryDirectory(prefix="skycast-bench-") as tmp,
        MockAutopilot(listen="tcp:127.0.0.1:0", speedup=SPEEDUP, boot_time_s=0.5) as mock,
    ):
        settings = Settings(
            database_url=f"sqlite:///{tmp}/bench.db",
            vehicles={"uav1": mock.connection},
            api_token=None,
            host="127.0.0.1",
            plan_workers=1,
            slot_workers=1,
            max_slots=max(1000, slots),
        )
        with (
            ServerThread(create_app(settings)) as server,
            httpx.Client(base_url=server.url, timeout=TIMEOUT_S) as client,
        ):
            created = client.post("/v1/sessions", json=session_body(slots))
            created.raise_for_status()
            sid = created.json()["id"]
            flight = client.post(
                f"/v1/sessions/{sid}/flight",
                json={"vehicle": "uav1", "origin": origin, "speedup": SPEEDUP, "stall_slots": 1000},
                timeout=180,
            )
            if flight.status_code != 202:
                raise SystemExit(f"flight refused: {flight.status_code} {flight.text}")
            wait_for(
                lambda: client.get(f"/v1/sessions/{sid}/flight").json()["state"] == "ready",
                "the vehicle at q[0]",
            )
            latencies_s: list[float] = []
            round_trips_s: list[float] = []
            for n in range(1, slots + 1):
                before = len(mock.targets_received())
                body = slot_update(request, n)
                posted = time.monotonic()
                answer = client.post(f"/v1/sessions/{sid}/slots", json=body)
                answered = time.monotonic()
                if answer.status_code != 200:
                    raise SystemExit(f"slot {n}: {answer.status_code} {answer.text}")
                wait_for(lambda b=before: len(mock.targets_received()) > b, f"slot {n}'s target")
                received = mock.targets_received()[before]
                latencies_s.append(received["received_monotonic"] - posted)
                round_trips_s.append(answered - posted)
            view = client.get(f"/v1/sessions/{sid}/flight").json()
            metrics = client.get("/metrics").text
            client.post(f"/v1/sessions/{sid}/flight/abort", json={"action": "land"})

    def metric(prefix: str) -> float:
        return sum(float(line.split()[-1]) for line in metrics.splitlines()
                   if line.startswith(prefix))  # fmt: skip

    counted = metric("skycast_flight_command_latency_seconds_count")
    solves = metric('skycast_solve_duration_seconds_count{kind="slot"')
    solve_s = metric('skycast_solve_duration_seconds_sum{kind="slot"')
    return {
        "slots": slots,
        "targets_sent": sum(1 for t in view["targets"] if t["sent_at"]),
        "posted_to_target_ms": {
            "p50": 1e3 * percentile(latencies_s, 50),
            "p99": 1e3 * percentile(latencies_s, 99),
            "max": 1e3 * max(latencies_s),
            "mean": 1e3 * statistics.fmean(latencies_s),
        },
        "http_round_trip_ms": {
            "p50": 1e3 * percentile(round_trips_s, 50),
            "p99": 1e3 * percentile(round_trips_s, 99),
        },
        "service_histogram_count": counted,
        "decision_solve_mean_ms": 1e3 * solve_s / solves if solves else None,
        "target_p99_ms": 25.0,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--slots", type=int, default=200, help="slot updates (default 200)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)
    if args.slots < 2:
        parser.error("--slots must be at least 2")
    report = run(args.slots)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    lat, rtt = report["posted_to_target_ms"], report["http_round_trip_ms"]
    print(
        f"live flight command latency over {report['slots']} slots "
        f"({report['targets_sent']} targets sent), loopback:"
    )
    print(
        f"  slot update posted -> SET_POSITION_TARGET at the vehicle: p50 {lat['p50']:.1f} ms, "
        f"p99 {lat['p99']:.1f} ms, max {lat['max']:.1f} ms (target p99 <= 25 ms)"
    )
    print(
        f"  HTTP round trip of the same updates: p50 {rtt['p50']:.1f} ms, p99 {rtt['p99']:.1f} ms"
    )
    if report["decision_solve_mean_ms"] is not None:
        print(
            f"  of which the planner's decision (solver process, incl. IPC): mean "
            f"{report['decision_solve_mean_ms']:.1f} ms"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
