"""A full wall session flown live on the mock autopilot, its users reporting over MQTT:
real uvicorn, real Mosquitto (paho-mqtt publishing), real MAVLink to the mock."""

from __future__ import annotations

import threading
import time
import uuid
from pathlib import Path

import httpx
import pymap3d
import pytest

from service.api.app import create_app
from service.api.server import ServerThread
from tests.service.conftest import AUTH, make_settings, paper_request
from tests.service.feeds.mqtt_helpers import Publisher, shared_broker
from tests.service.flight_helpers import (
    ORIGIN,
    SPEEDUP,
    accepted_targets,
    fleet_mock,
    flight_body,
    flight_session,
    wait_flight,
)


@pytest.mark.timeout(180)
def test_a_wall_session_flies_its_own_deadlines_from_users_over_mqtt(tmp_path: Path) -> None:
    url = shared_broker()
    prefix = f"skycast-flight-{uuid.uuid4().hex[:8]}"
    settings = make_settings(
        tmp_path,
        mqtt_url=url,
        mqtt_topics=[f"{prefix}/+/+"],
        clock_poll_s=0.05,
        flight_arm_timeout_s=3.0,
        flight_poll_s=0.1,
    )
    server = ServerThread(create_app(settings)).start()
    name, mock = fleet_mock(server)
    users = {
        f"{g['name']}-{u['name']}/phone": (g["name"], list(u["position_m"]))
        for g in paper_request()["groups"]
        for u in g["users"]
    }

    def location(position_m: list[float]) -> dict[str, object]:
        lat, lon, _ = pymap3d.enu2geodetic(
            position_m[0], position_m[1], 0.0, ORIGIN["lat_deg"], ORIGIN["lon_deg"], ORIGIN["alt_m"]
        )
        return {
            "_type": "location",
            "lat": float(lat),
            "lon": float(lon),
            "acc": 4,
            "tst": int(time.time()),
            "batt": 90,
            "tid": "fx",
            "conn": "m",
        }

    stop = threading.Event()
    publisher = Publisher()

    def report() -> None:  # every user, five times a second, until the flight is done
        while not stop.is_set():
            for user, (_, position) in users.items():
                publisher.publish(f"{prefix}/{user}", location(position), qos=0)
            time.sleep(0.2)

    reporter = threading.Thread(target=report, daemon=True)
    try:
        with httpx.Client(base_url=server.url, headers=AUTH, timeout=60) as client:
            body = flight_session(6)
            body.update(
                clock="wall",
                clock_speedup=SPEEDUP,  # slots of 0.25 s, the flight's own speed-up
                lead_s=8.0,  # wall seconds to arm and take off before slot 1
                roster=[{"user": u, "group": g} for u, (g, _) in users.items()],
                origin=dict(ORIGIN),
            )
            created = client.post("/v1/sessions", json=body)
            assert created.status_code == 201, created.text
            sid = created.json()["id"]
            reporter.start()
            started = client.post(f"/v1/sessions/{sid}/flight", json=flight_body(name))
            assert started.status_code == 202, started.text
            before = len(accepted_targets(mock))
            done = wait_flight(client, sid, {"done"}, timeout_s=30)
            history = client.get(f"/v1/sessions/{sid}").json()
            view = client.get(f"/v1/sessions/{sid}/feed").json()
        assert history["status"] == "complete"
        assert [len(s["used"]) for s in view["slots"]] == [15] * 6
        assert all(0 <= s["late_s"] < 0.25 for s in view["slots"])  # on the clock's time
        targets = {t["slot"]: t for t in done["targets"]}
        assert sorted(targets) == [1, 2, 3, 4, 5, 6]
        for n in range(1, 7):
            assert targets[n]["target_m"] == history["breaking_points_m"][n]
        assert len(accepted_targets(mock)) - before >= 6
        refused = httpx.post(
            f"{server.url}/v1/sessions/{sid}/slots", json={"slot": 1}, headers=AUTH
        )
        assert refused.status_code == 409
    finally:
        stop.set()
        if reporter.is_alive():
            reporter.join(5)
        publisher.close()
        mock.stop()
        server.stop()
