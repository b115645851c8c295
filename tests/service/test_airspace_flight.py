"""A live flight of a session with airspace: fence first, every target checked, no breach.

A real uvicorn, the mock autopilot over real MAVLink on loopback (speed-up
20), the online planner deciding every slot around a zone across the
straight line.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import httpx
import pymap3d
import pytest

from mavlink_bridge import MockAutopilot
from mavlink_bridge.mock import DEFAULT_HOME
from service.api.server import ServerThread
from tests.service.flight_helpers import (
    accepted_targets,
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
from tests.utils.airspace_check import segment_clearances_m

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


# --- issue 24 §3: planned transits, the fence enabled and read back, a breach ------------

# A hall across the hop from the take-off (the mock's home, the origin) to q[0] = (-40, 0),
# and the school across the straight way home from the end (40, 0).
DETOUR: dict[str, Any] = {
    "boundary_m": [[-80, -60], [80, -60], [80, 60], [-80, 60]],
    "no_fly": [
        {"name": "hall", "polygon_m": [[-28, -6], [-12, -6], [-12, 6], [-28, 6]]},
        {"name": "school", "polygon_m": [[15, -6], [25, -6], [25, 6], [15, 6]]},
    ],
    "margin_m": 1,
}


def sent_path_m(vehicle: MockAutopilot) -> list[list[float]]:
    """Every position target the vehicle flew, in the order sent, as [east, north] m of home."""
    path = []
    for target in accepted_targets(vehicle):
        east, north, _ = pymap3d.geodetic2enu(
            target["lat_e7"] / 1e7,
            target["lon_e7"] / 1e7,
            0.0,
            DEFAULT_HOME.lat_deg,
            DEFAULT_HOME.lon_deg,
            0.0,
        )
        path.append([float(east), float(north)])
    return path


def fly_all_slots(client: httpx.Client, sid: str, slots: int) -> None:
    wait_flight(client, sid, {"ready"}, timeout_s=60)
    for n in range(1, slots + 1):
        decide(client, sid, n)
        flight = wait_flight(client, sid, {"flying", "waiting", "finishing", "done", "failed"})
        assert flight["state"] != "failed", flight["reason"]
        wait_until(lambda n=n: reached(client, sid, n), what=f"slot {n} reached")


def start_fenced(
    client: httpx.Client, name: str, airspace: dict[str, Any], **body: Any
) -> tuple[str, httpx.Response]:
    """A 6-slot session with ``airspace`` and its flight request: (session id, the answer)."""
    session = flight_session(6)
    session["airspace"] = airspace
    sid = client.post("/v1/sessions", json=session).json()["id"]
    return sid, client.post(f"/v1/sessions/{sid}/flight", json=flight_body(name, **body))


def test_transits_detour_around_zones_and_rtl_is_the_planned_path_then_land(
    client: httpx.Client, mock: tuple[str, MockAutopilot]
) -> None:
    name, vehicle = mock
    sid, started = start_fenced(client, name, DETOUR, finish="rtl", stall_slots=200)
    assert started.status_code == 202, started.text
    # The fence was enabled before take-off, and the view says what the vehicle read back.
    fence = started.json()["fence"]
    assert fence["mode"] == "enable" and fence["enabled"] is True, fence
    assert (fence["type"], fence["action"]) == (7, 1)
    assert fence["parameters"] == {"FENCE_ENABLE": 1.0, "FENCE_TYPE": 7.0, "FENCE_ACTION": 1.0}
    assert vehicle.params.get("FENCE_ENABLE") == 1.0
    fly_all_slots(client, sid, 6)
    done = wait_flight(client, sid, {"done", "failed", "overridden"}, timeout_s=90)
    assert done["state"] == "done", done["reason"]
    assert vehicle.state()["mode"] == "LAND" and not vehicle.state()["armed"]
    # Both transits went round a zone: more than one leg each, and longer than straight.
    transits = done["transits"]
    hop, home = transits["hop"], transits["home"]
    assert hop["legs"] > 1 and hop["length_m"] > 40.0 + 1.0, hop
    assert home["legs"] > 1 and home["length_m"] > 40.0 + 1.0, home
    assert hop["path_m"][-1] == [-40.0, 0.0] and home["path_m"][-1] == [0.0, 0.0]
    # Independently of the flight's own checks: every leg the vehicle was sent, from the
    # take-off point on, keeps clear of the zones as the request states them (no margin
    # claimed: the transits are planned with it and fall back to the zones as uploaded).
    path = [[0.0, 0.0], *sent_path_m(vehicle)]
    assert len(path) >= 1 + hop["legs"] + 6 + home["legs"] - 1
    clearances = segment_clearances_m(DETOUR, path)
    assert min(clearances) >= 0.0, list(zip(path[1:], clearances, strict=True))
    # The way home was flown as targets (GUIDED), not as the autopilot's straight RTL.
    modes = {t["mode"] for t in accepted_targets(vehicle)}
    assert modes == {"GUIDED"}
    assert vehicle.fence_status()["breach_count"] == 0


def test_no_allowed_transit_is_a_409_naming_the_leg_before_anything_is_sent(
    client: httpx.Client, mock: tuple[str, MockAutopilot]
) -> None:
    name, vehicle = mock
    # The take-off point (the origin) stands in a zone: no allowed hop to q[0].
    pad = {"no_fly": [{"name": "pad", "center_m": [0, 0], "radius_m": 5}], "margin_m": 1}
    sid, refused = start_fenced(client, name, pad)
    assert refused.status_code == 409, refused.text
    body = refused.json()
    assert body["leg"] == "transit.hop" and "no allowed path" in body["detail"], body
    assert vehicle.fence() == [] and not vehicle.state()["armed"]
    assert accepted_targets(vehicle) == []
    assert client.get(f"/v1/sessions/{sid}/flight").json()["state"] == "failed"


def test_upload_only_uploads_and_reads_back_without_enabling(
    client: httpx.Client, mock: tuple[str, MockAutopilot]
) -> None:
    name, vehicle = mock
    sid, started = start_fenced(client, name, AIRSPACE, fence="upload_only", stall_slots=200)
    assert started.status_code == 202, started.text
    assert len(vehicle.fence()) == 9
    fence = client.get(f"/v1/sessions/{sid}/flight").json()["fence"]
    assert fence["mode"] == "upload_only" and fence["enabled"] is False, fence
    assert fence["parameters"]["FENCE_ENABLE"] == 0.0 and "FENCE_ENABLE reads 0" in fence["reason"]
    assert vehicle.params.get("FENCE_ENABLE") == 0.0
    assert client.delete(f"/v1/sessions/{sid}").status_code == 200


@pytest.mark.parametrize(
    ("param", "value", "said"),
    [("FENCE_TYPE", 3, "FENCE_TYPE 3 lacks the polygon"), ("FENCE_ACTION", 0, "report only")],
)
def test_a_read_back_that_does_not_show_the_fence_acting_refuses_take_off(
    client: httpx.Client, mock: tuple[str, MockAutopilot], param: str, value: int, said: str
) -> None:
    name, vehicle = mock
    assert vehicle.params.set(param, value)
    sid, refused = start_fenced(client, name, AIRSPACE)
    assert refused.status_code == 409, refused.text
    assert said in refused.json()["detail"] and "not taking off" in refused.json()["detail"]
    assert not vehicle.state()["armed"]
    stored = client.get(f"/v1/sessions/{sid}/flight").json()
    assert stored["state"] == "failed" and said in stored["reason"]


@pytest.mark.parametrize(("action", "mode"), [(1, "RTL"), (2, "LAND"), (4, "BRAKE")])
def test_a_breach_on_purpose_ends_the_flight_overridden_by_the_vehicle(
    client: httpx.Client, mock: tuple[str, MockAutopilot], action: int, mode: str
) -> None:
    name, vehicle = mock
    assert vehicle.params.set("FENCE_ACTION", action)
    sid, started = start_fenced(client, name, AIRSPACE, stall_slots=200)
    assert started.status_code == 202, started.text
    assert started.json()["fence"]["action"] == action
    wait_flight(client, sid, {"ready"}, timeout_s=60)
    decide(client, sid, 1)
    # A gust the vehicle cannot hold against carries it west out of the boundary at -80 m.
    vehicle.gust(-30.0, 0.0, 2.0)
    ended = wait_flight(client, sid, {"overridden", "failed", "done"}, timeout_s=30)
    assert ended["state"] == "overridden", ended
    assert ended["reason"].startswith(f"mode changed to {mode} by the vehicle: fence breached")
    assert "breach_type boundary" in ended["reason"]
    status = vehicle.fence_status()
    assert status["breach_count"] >= 1 and min(b[1] for b in status["breaches"]) < -79.0
    assert vehicle.state()["mode"] == mode
