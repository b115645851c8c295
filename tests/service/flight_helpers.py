"""Shared pieces of the live-flight tests: a flyable session, the flight body, bounded waits."""

from __future__ import annotations

import atexit
import math
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from mavlink_bridge import MockAutopilot
from mavlink_bridge.mock import DEFAULT_HOME
from service.api.app import create_app
from service.api.server import ServerThread
from tests.service.conftest import AUTH, make_settings, session_request, slot_body

SPEEDUP = 20.0
PG_URL = "postgresql+psycopg://postgres@127.0.0.1:5432/test?connect_timeout=3"
ORIGIN = {
    "lat_deg": DEFAULT_HOME.lat_deg,
    "lon_deg": DEFAULT_HOME.lon_deg,
    "alt_m": DEFAULT_HOME.alt_m,
}


def flight_session(slots: int = 6) -> dict[str, Any]:
    """The paper's session with 5 s slots and 5 m/s: legs a multicopter can follow."""
    body = session_request(slots)
    body["horizon"]["duration_s"] = 5.0 * slots
    body["uav"]["max_speed_mps"] = 5.0
    return body


def flight_body(vehicle: str, **overrides: Any) -> dict[str, Any]:
    """A ``POST .../flight`` body at the mock's home, at the tests' speed-up."""
    body: dict[str, Any] = {
        "vehicle": vehicle,
        "origin": dict(ORIGIN),
        "takeoff": True,
        "finish": "hover",
        "acceptance_radius_m": 2,
        "on_stall": "hold",
        "speedup": SPEEDUP,
    }
    body.update(overrides)
    return body


def new_session(client: httpx.Client, slots: int = 6, *, kinematics: bool = False) -> str:
    """A new :func:`flight_session` (with ``kinematics``: A 2.5 m/s², J 5 m/s³); its id."""
    body = flight_session(slots)
    if kinematics:
        body["uav"].update({"max_accel_mps2": 2.5, "max_jerk_mps3": 5.0})
    response = client.post("/v1/sessions", json=body, headers=AUTH)
    assert response.status_code == 201, response.text
    return str(response.json()["id"])


def wait_flight(
    client: httpx.Client, sid: str, states: set[str], timeout_s: float = 30.0
) -> dict[str, Any]:
    """Poll ``GET .../flight`` until its state is one of ``states`` (bounded)."""
    return wait_state(client, f"/v1/sessions/{sid}/flight", states, timeout_s)


def wait_state(
    client: httpx.Client, path: str, states: set[str], timeout_s: float = 30.0
) -> dict[str, Any]:
    """Poll ``GET path`` (a flight's view) until its state is one of ``states`` (bounded)."""
    end = time.monotonic() + timeout_s
    flight: dict[str, Any] = {}
    while time.monotonic() < end:
        response = client.get(path, headers=AUTH)
        assert response.status_code == 200, response.text
        flight = response.json()
        if flight["state"] in states:
            return flight
        time.sleep(0.05)
    raise AssertionError(f"flight never reached {sorted(states)}: {flight}")


def wait_until(predicate: Any, timeout_s: float = 20.0, what: str = "condition") -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def accepted_targets(mock: MockAutopilot) -> list[dict[str, Any]]:
    """The position targets the mock flew (not ignored), oldest first."""
    return [t for t in mock.targets_received() if t["accepted"]]


def distance_m(a: list[float], b: list[float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def telemetry_url(server_url: str, name: str, token: str | None = None) -> str:
    """``ws://.../v1/vehicles/{name}/telemetry`` (with ``?token=`` when given)."""
    query = f"?token={token}" if token else ""
    return server_url.replace("http://", "ws://") + f"/v1/vehicles/{name}/telemetry{query}"


def flight_server(path: Path) -> Iterator[ServerThread]:
    """A real uvicorn for the live-flight tests (arming waited 3 s, flights polled at 10 Hz)."""
    settings = make_settings(path, flight_arm_timeout_s=3.0, flight_poll_s=0.1)
    thread = ServerThread(create_app(settings)).start()
    try:
        yield thread
    finally:
        thread.stop()


def flight_client(server: ServerThread) -> Iterator[httpx.Client]:
    """An authorised client of ``server``."""
    with httpx.Client(base_url=server.url, headers=AUTH, timeout=60) as client:
        yield client


def fleet_mock(server: ServerThread, **options: Any) -> tuple[str, MockAutopilot]:
    """Start a mock (speed-up 20) and add it to the running server's fleet under a fresh name.

    The caller stops the mock.
    """
    mock = MockAutopilot(
        listen="tcp:127.0.0.1:0", **{"speedup": SPEEDUP, "boot_time_s": 0.3, **options}
    ).start()
    name = f"uav-{uuid.uuid4().hex[:6]}"
    # Test-only: the fleet's table is the configured one (SKYCAST_VEHICLES) otherwise.
    server.app.state.skycast.fleet.vehicles[name] = mock.connection
    return name, mock


Vehicle = Callable[..., tuple[str, MockAutopilot]]


def fleet_mocks(server: ServerThread) -> Iterator[Vehicle]:
    """A ``vehicle`` fixture's body: start mocks in the server's fleet, stop them after."""
    mocks: list[MockAutopilot] = []

    def make(**kwargs: Any) -> tuple[str, MockAutopilot]:
        name, mock = fleet_mock(server, **kwargs)
        mocks.append(mock)
        return name, mock

    yield make
    for mock in mocks:
        mock.stop()


@pytest.fixture(scope="module", name="server")
def flight_server_fixture(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerThread]:
    """``server``: a module's :func:`flight_server` (import it into the test module)."""
    yield from flight_server(tmp_path_factory.mktemp("flights"))


@pytest.fixture(name="client")
def flight_client_fixture(server: ServerThread) -> Iterator[httpx.Client]:
    """``client``: :func:`flight_client` of the module's ``server``."""
    yield from flight_client(server)


@pytest.fixture(name="vehicle")
def fleet_mocks_fixture(server: ServerThread) -> Iterator[Vehicle]:
    """``vehicle``: :func:`fleet_mocks` of the module's ``server``."""
    yield from fleet_mocks(server)


def reached(client: httpx.Client, sid: str, slot: int) -> bool:
    """Slot ``slot``'s target has a ``reached_at``."""
    targets = client.get(f"/v1/sessions/{sid}/flight").json()["targets"]
    return any(t["slot"] == slot and t["reached_at"] for t in targets)


def decide(client: httpx.Client, sid: str, slot: int) -> dict[str, Any]:
    """``POST .../slots`` for ``slot`` (200 expected); the decision."""
    response = client.post(f"/v1/sessions/{sid}/slots", json=slot_body(slot))
    assert response.status_code == 200, response.text
    return dict(response.json())


def postgres_url() -> str:
    """The machine's PostgreSQL test database, or skip when there is none."""
    pytest.importorskip("psycopg")
    from sqlalchemy import create_engine, text

    engine = create_engine(PG_URL)
    try:
        with engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    except Exception as exc:
        pytest.skip(f"no PostgreSQL at 127.0.0.1:5432/test: {exc}")
    finally:
        engine.dispose()
    return PG_URL


_SCHEMAS: list[str] = []


def postgres_schema_url() -> str:
    """A schema of its own in the machine's PostgreSQL (``search_path``), or skip.

    The shared ``test`` database's public schema may hold any other checkout's
    revision; a test that migrates or claims must not depend on it.  The schemas are
    dropped when the test process exits.
    """
    base = postgres_url()
    from sqlalchemy import create_engine, text

    name = f"skycast_test_{uuid.uuid4().hex[:10]}"
    admin = create_engine(base)
    with admin.begin() as conn:
        conn.execute(text(f'CREATE SCHEMA "{name}"'))
    admin.dispose()
    if not _SCHEMAS:
        atexit.register(_drop_schemas, base)
    _SCHEMAS.append(name)
    return f"{base}&options=-csearch_path%3D{name}"


def _drop_schemas(base: str) -> None:
    from sqlalchemy import create_engine, text

    admin = create_engine(base)
    try:
        with admin.begin() as conn:
            for name in _SCHEMAS:
                conn.execute(text(f'DROP SCHEMA IF EXISTS "{name}" CASCADE'))
    except Exception:  # the server went away: nothing left to tidy
        pass
    finally:
        admin.dispose()
