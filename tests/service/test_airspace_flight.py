"""A live flight of a session with airspace: fence first, every target checked, no breach.

A real uvicorn, the mock autopilot over real MAVLink on loopback (speed-up
20), the online planner deciding every slot around a zone across the
straight line.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from mavlink_bridge import MockAutopilot
from service.api.server import ServerThread
from tests.service.flight_helpers import (
    decide,
    fleet_mock,
    flight_body,
    flight_client,
    flight_server,
    flight_session,
    reached,
    wait_flight,
    wait_until,
)

# A zone across the straight line from (-40, 0) to (40, 0), clear of the take-off
# at the origin and of the transit from there to the start.
AIRSPACE: dict[str, Any] = {
    "boundary_m": [[-80, -60], [80, -60], [80, 60], [-80, 60]],
    "no_fly": [
        {"name": "school", "polygon_m": [[15, -6], [25, -6], [25, 6], [15, 6]]},
        {"name": "mast", "center_m": [-20, -12], "radius_m": 4},
    ],
    "margin_m": 1,
}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerThread]:
    yield from flight_server(tmp_path_factory.mktemp("airspace-flight"))


@pytest.fixture
def client(server: ServerThread) -> Iterator[httpx.Client]:
    yield from flight_client(server)


@pytest.fixture
def mock(server: ServerThread) -> Iterator[tuple[str, MockAutopilot]]:
    name, vehicle = fleet_mock(server)
    yield name, vehicle
    vehicle.stop()


def test_live_flight_with_airspace_uploads_the_fence_and_never_breaches(
    client: httpx.Client, mock: tuple[str, MockAutopilot]
) -> None:
    name, vehicle = mock
    session = flight_session(6)
    session["airspace"] = AIRSPACE
    created = client.post("/v1/sessions", json=session)
    assert created.status_code == 201, created.text
    sid = created.json()["id"]
    # stall_slots=200: slow pacing on a loaded machine is not a stalled stream.
    started = client.post(f"/v1/sessions/{sid}/flight", json=flight_body(name, stall_slots=200))
    assert started.status_code == 202, started.text
    # The fence was uploaded and verified before take-off.
    assert [i.command for i in vehicle.fence()] == [5001] * 4 + [5002] * 4 + [5004]
    wait_flight(client, sid, {"ready"})
    for n in range(1, 7):
        decide(client, sid, n)
        flight = wait_flight(client, sid, {"flying", "waiting", "finishing", "done", "failed"})
        assert flight["state"] != "failed", flight["reason"]  # no planned target was refused
        wait_until(lambda n=n: reached(client, sid, n), what=f"slot {n} reached")
    done = wait_flight(client, sid, {"done"})
    assert done["targets"][-1]["target_m"] == [40.0, 0.0]
    status = vehicle.fence_status()
    assert status["active"] and status["breach_count"] == 0, status["breaches"]
    seen = client.get(f"/v1/vehicles/{name}").json()
    assert (seen["fence_breached"], seen["fence_breach_count"]) == (False, 0)


def test_live_flight_fence_false_leaves_the_fence_alone(
    client: httpx.Client, mock: tuple[str, MockAutopilot]
) -> None:
    name, vehicle = mock
    session = flight_session(6)
    session["airspace"] = AIRSPACE
    sid = client.post("/v1/sessions", json=session).json()["id"]
    body = flight_body(name, fence=False, stall_slots=200)
    started = client.post(f"/v1/sessions/{sid}/flight", json=body)
    assert started.status_code == 202, started.text
    assert vehicle.fence() == []
    assert client.delete(f"/v1/sessions/{sid}").status_code == 200  # ends the flight
