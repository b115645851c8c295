"""``skycast demo``'s live-flight leg: an online session flown slot by slot on the demo's mock.

Over the same real HTTP as the rest of the demo: a session on the paper's
platform with 5 s slots at 5 m/s (legs a multicopter can follow), ``POST
.../flight`` on the mock (GUIDED, arm, take off, q[0]), then one slot update
per slot at its due time t1 + (n-1)·tau/speedup with users moving by random
way point; the finish lands the vehicle.  The report is the flight's own
account (``GET .../flight``): targets reached, lateness, miss distance, and
the service's command-latency histogram.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from service.cli import EXIT_VEHICLE, CliError

SLOT_S = 5.0
MAX_SPEED_MPS = 5.0
READY_TIMEOUT_S = 90.0


def _ok(response: Any, expected: int, what: str) -> dict[str, Any]:
    if response.status_code != expected:
        raise CliError(f"{what}: HTTP {response.status_code}: {response.text}", EXIT_VEHICLE)
    body: dict[str, Any] = response.json()
    return body


def _flight(client: Any, sid: str) -> dict[str, Any]:
    return _ok(client.get(f"/v1/sessions/{sid}/flight"), 200, "flight")


def _wait(client: Any, sid: str, states: set[str], timeout_s: float) -> dict[str, Any]:
    end = time.monotonic() + timeout_s
    flight = _flight(client, sid)
    while flight["state"] not in states:
        if time.monotonic() > end or flight["state"] in ("failed", "aborted", "overridden"):
            raise CliError(
                f"live flight: state {flight['state']} ({flight.get('reason')}), "
                f"expected {'/'.join(sorted(states))}",
                EXIT_VEHICLE,
            )
        time.sleep(0.05)
        flight = _flight(client, sid)
    return flight


def _metric(text: str, prefix: str) -> float:
    return sum(float(line.split()[-1]) for line in text.splitlines() if line.startswith(prefix))


def fly_live(
    client: Any,
    request: dict[str, Any],
    vehicle: str,
    speedup: float,
    seed: int,
    announce: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Fly one online session live on ``vehicle``; the leg's report.

    ``announce`` is called with the session id as soon as it exists (``demo --url``
    prints where to watch it).
    """
    import numpy as np

    from mavlink_bridge.mock import DEFAULT_HOME
    from planner.simulation.mobility import Area, rwp_step

    slots = int(request["horizon"]["slots"])
    session: dict[str, Any] = {k: dict(request[k]) for k in ("uav", "horizon", "channel")}
    session["uav"]["max_speed_mps"] = MAX_SPEED_MPS
    session["horizon"] = {"duration_s": SLOT_S * slots, "slots": slots}
    session["groups"] = [
        {"name": g["name"], "min_rate_bps_hz": g["min_rate_bps_hz"]} for g in request["groups"]
    ]
    sid = _ok(client.post("/v1/sessions", json=session), 201, "live session")["id"]
    if announce is not None:
        announce(sid)
    origin = {"lat_deg": DEFAULT_HOME.lat_deg, "lon_deg": DEFAULT_HOME.lon_deg,
              "alt_m": DEFAULT_HOME.alt_m}  # fmt: skip
    body = {"vehicle": vehicle, "origin": origin, "finish": "land", "speedup": speedup}
    started = time.monotonic()
    _ok(client.post(f"/v1/sessions/{sid}/flight", json=body), 202, "start the live flight")
    _wait(client, sid, {"ready"}, READY_TIMEOUT_S)
    ready_s = time.monotonic() - started
    rng = np.random.default_rng(seed)
    area = Area(np.zeros(2), 50.0)
    users = [
        np.array([u["position_m"] for u in g["users"]], dtype=float) for g in request["groups"]
    ]
    slot_wall_s = SLOT_S / speedup
    t1 = time.monotonic()
    for n in range(1, slots + 1):
        time.sleep(max(0.0, t1 + (n - 1) * slot_wall_s - time.monotonic()))
        update = {
            "slot": n,
            "groups": [
                {"name": g["name"],
                 "users": [{"name": f"u{i + 1}", "position_m": p.tolist()}
                           for i, p in enumerate(pos)]}
                for g, pos in zip(request["groups"], users, strict=True)
            ],
        }  # fmt: skip
        _ok(client.post(f"/v1/sessions/{sid}/slots", json=update), 200, f"live slot {n}")
        users = [rwp_step(rng, p, (0.0, 3.0), SLOT_S, area) for p in users]
    flight = _wait(client, sid, {"done"}, 10 * slots * slot_wall_s + 60)
    metrics = client.get("/metrics").text
    count = _metric(metrics, f'skycast_flight_command_latency_seconds_count{{vehicle="{vehicle}"')
    total = _metric(metrics, f'skycast_flight_command_latency_seconds_sum{{vehicle="{vehicle}"')
    targets = [t for t in flight["targets"] if t["slot"] >= 1]
    late = [t["late_s"] for t in targets if t["late_s"] is not None]
    misses = [t["miss_m"] for t in targets if t["miss_m"] is not None]
    return {
        "session": sid,
        "vehicle": vehicle,
        "state": flight["state"],
        "slots": slots,
        "slot_s": SLOT_S,
        "speedup": speedup,
        "targets_sent": sum(1 for t in targets if t["sent_at"]),
        "targets_reached": sum(1 for t in targets if t["reached_at"]),
        "worst_late_s": max(late) if late else None,
        "worst_miss_m": max(misses) if misses else None,
        "mean_command_latency_ms": 1e3 * total / count if count else None,
        "ready_wall_s": ready_s,
        "flight_wall_s": time.monotonic() - started,
    }


def describe(live: dict[str, Any]) -> str:
    """One report line."""
    late = live["worst_late_s"]
    latency = live["mean_command_latency_ms"]
    return (
        f"live     {live['slots']} slots of {live['slot_s']:g} s flown slot by slot at "
        f"{live['speedup']:g}x: {live['targets_reached']}/{live['targets_sent']} targets reached"
        + (f", worst {late:+.2f} s after schedule (wall)" if late is not None else "")
        + (f", mean command latency {latency:.1f} ms" if latency is not None else "")
        + f", state {live['state']}"
    )
