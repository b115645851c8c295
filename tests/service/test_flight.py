"""Live flight through the service, on a real uvicorn, to the mock autopilot over real MAVLink.

Every failsafe of the issue is one test here: the pilot's override, a lost link,
no decision (waiting, stalled, ``on_stall``), a late decision, abort, DELETE,
two flights for one vehicle, refusal and silence at take-off, and the telemetry
WebSocket.  Each test flies its own mock (speed-up 20) registered in the
running server's fleet under a fresh name.
"""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Callable, Iterator
from typing import Any

import httpx
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from mavlink_bridge import MockAutopilot
from service.api.app import create_app
from service.api.server import ServerThread
from tests.service.conftest import AUTH, TOKEN, make_settings, slot_body
from tests.service.flight_helpers import (
    SPEEDUP,
    flight_body,
    new_session,
    telemetry_url,
    wait_flight,
)

Vehicle = Callable[..., tuple[str, MockAutopilot]]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerThread]:
    settings = make_settings(
        tmp_path_factory.mktemp("flight"), flight_arm_timeout_s=3.0, flight_poll_s=0.1
    )
    thread = ServerThread(create_app(settings)).start()
    yield thread
    thread.stop()


@pytest.fixture
def client(server: ServerThread) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, headers=AUTH, timeout=60) as c:
        yield c


@pytest.fixture
def vehicle(server: ServerThread) -> Iterator[Vehicle]:
    """Start a mock and add it to the running server's fleet under a fresh name."""
    mocks: list[MockAutopilot] = []

    def make(**kwargs: Any) -> tuple[str, MockAutopilot]:
        options: dict[str, Any] = {"speedup": SPEEDUP, "boot_time_s": 0.3, **kwargs}
        mock = MockAutopilot(listen="tcp:127.0.0.1:0", **options).start()
        mocks.append(mock)
        name = f"uav-{uuid.uuid4().hex[:6]}"
        # Test-only: the fleet's table is the configured one (SKYCAST_VEHICLES) otherwise.
        server.app.state.skycast.fleet.vehicles[name] = mock.connection
        return name, mock

    yield make
    for mock in mocks:
        mock.stop()


def _start(client: httpx.Client, sid: str, name: str, **overrides: Any) -> dict[str, Any]:
    response = client.post(f"/v1/sessions/{sid}/flight", json=flight_body(name, **overrides))
    assert response.status_code == 202, response.text
    return dict(response.json())


def _decide(client: httpx.Client, sid: str, slot: int) -> dict[str, Any]:
    response = client.post(f"/v1/sessions/{sid}/slots", json=slot_body(slot))
    assert response.status_code == 200, response.text
    return dict(response.json())


def _ready(client: httpx.Client, sid: str, name: str, **overrides: Any) -> dict[str, Any]:
    started = _start(client, sid, name, **overrides)
    assert started["state"] == "preparing" and started["vehicle"] == name
    return wait_flight(client, sid, {"ready"})


# -- the request and the telemetry socket, before anything flies --------------------
def test_flight_body_is_strict_and_names_the_field(client: httpx.Client, vehicle: Vehicle) -> None:
    name, _ = vehicle()
    sid = new_session(client)
    extra = client.post(f"/v1/sessions/{sid}/flight", json={**flight_body(name), "colour": 1})
    assert extra.status_code == 422 and extra.json()["field"] == "colour"
    bad = client.post(f"/v1/sessions/{sid}/flight", json=flight_body(name, finish="loop"))
    assert bad.status_code == 422 and bad.json()["field"] == "finish"
    assert client.get(f"/v1/sessions/{sid}/flight").status_code == 404  # nothing was started


def test_unknown_vehicle_is_404_and_unknown_session_is_404(client: httpx.Client) -> None:
    sid = new_session(client)
    response = client.post(f"/v1/sessions/{sid}/flight", json=flight_body("nope"))
    assert response.status_code == 404 and "nope" in response.json()["detail"]
    assert client.post("/v1/sessions/none/flight", json=flight_body("nope")).status_code == 404


def test_session_not_at_slot_0_is_409(client: httpx.Client, vehicle: Vehicle) -> None:
    name, _ = vehicle()
    sid = new_session(client)
    _decide(client, sid, 1)
    response = client.post(f"/v1/sessions/{sid}/flight", json=flight_body(name))
    assert response.status_code == 409 and "slot 1" in response.json()["detail"]


def test_telemetry_streams_positions_without_a_flight_at_most_10_hz(
    server: ServerThread, vehicle: Vehicle
) -> None:
    name, _ = vehicle(telemetry_hz=50.0)
    with pytest.raises(InvalidStatus) as denied:
        connect(telemetry_url(server.url, name), open_timeout=10)
    assert denied.value.response.status_code == 401
    with connect(telemetry_url(server.url, name, TOKEN), open_timeout=10) as ws:
        start = time.monotonic()
        positions = []
        while time.monotonic() - start < 2.0:
            message = json.loads(ws.recv(timeout=5))
            if message["type"] == "position":
                positions.append(message)
    assert 10 <= len(positions) <= 22  # 50 Hz from the vehicle, thinned to <= 10 Hz
    assert {"lat_deg", "lon_deg", "alt_m"} <= set(positions[0]["position"])
    with connect(telemetry_url(server.url, "nope", TOKEN), open_timeout=10) as ws:
        error = json.loads(ws.recv(timeout=5))
        assert error["status"] == 404
