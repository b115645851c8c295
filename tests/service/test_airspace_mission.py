"""Airspace through the API: the .plan geoFence, and the fence uploaded beside the mission.

A plan with airspace is stored by hand (a result with the planner's
``airspace`` echo), so these tests pin the service and the bridge whatever
the planner does; the vehicle is the bridge's mock autopilot over real
MAVLink on loopback, standing at the plan's q[0].
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from typing import Any

import pymap3d
import pytest

from mavlink_bridge import MockAutopilot, Origin
from tests.service.conftest import AsgiClient, make_settings, paper_request

ORIGIN = {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0}
QUERY = {"lat": ORIGIN["lat_deg"], "lon": ORIGIN["lon_deg"], "alt": ORIGIN["alt_m"]}
AIRSPACE: dict[str, Any] = {
    "boundary_m": [[-60, -40], [60, -40], [60, 40], [-60, 40]],
    "no_fly": [
        {"name": "school", "polygon_m": [[-10, -5], [5, -5], [5, 12], [-10, 12]]},
        {"name": "mast", "center_m": [25, 10], "radius_m": 6},
    ],
    "margin_m": 2,
}
AROUND = [[-50.0, -20.0], [-20.0, -20.0], [20.0, -20.0], [40.0, 0.0], [50.0, 30.0]]


def result_with(airspace: dict[str, Any] | None) -> dict[str, Any]:
    result: dict[str, Any] = {
        "status": "optimal",
        "method": "global",
        "breaking_points_m": AROUND,
        "slot_duration_s": 2.0,
        "altitude_m": 10.0,
        "power_w": [1.0] * 5,
    }
    if airspace is not None:
        result["airspace"] = airspace
        result["airspace_clearance_m"] = 2.0
    return result


def local_m(lat_lon: list[float]) -> tuple[float, float]:
    east, north, _ = pymap3d.geodetic2enu(
        lat_lon[0], lat_lon[1], 0.0, ORIGIN["lat_deg"], ORIGIN["lon_deg"], 0.0
    )
    return float(east), float(north)


@pytest.fixture(scope="module")
def mock() -> Iterator[MockAutopilot]:
    lat, lon, _ = pymap3d.enu2geodetic(*AROUND[0], 0.0, ORIGIN["lat_deg"], ORIGIN["lon_deg"], 0.0)
    home = Origin(float(lat), float(lon), ORIGIN["alt_m"])
    with MockAutopilot("tcp:127.0.0.1:0", speedup=20.0, boot_time_s=0.0, home=home) as vehicle:
        yield vehicle


@pytest.fixture(scope="module")
def api(mock: MockAutopilot, tmp_path_factory: pytest.TempPathFactory) -> Iterator[AsgiClient]:
    settings = make_settings(
        tmp_path_factory.mktemp("airspace"), vehicles={"uav1": mock.connection}
    )
    client = AsgiClient(settings, headers={"Authorization": f"Bearer {settings.token}"})
    yield client
    client.close()


def store(api: AsgiClient, result: dict[str, Any], request: dict[str, Any] | None = None) -> str:
    repo = api.app.state.skycast.repo
    return str(repo.create_plan("global", request or {}, result).id)


def test_qgc_plan_export_carries_the_geofence(api: AsgiClient) -> None:
    plan_id = store(api, result_with(AIRSPACE))
    response = api.get(f"/v1/plans/{plan_id}/mission", params={**QUERY, "format": "qgc-plan"})
    assert response.status_code == 200, response.text
    geofence = response.json()["geoFence"]
    assert geofence["version"] == 2
    boundary, school = geofence["polygons"]
    assert (boundary["inclusion"], school["inclusion"]) == (True, False)
    for section, expected in ((boundary, AIRSPACE["boundary_m"]),
                              (school, AIRSPACE["no_fly"][0]["polygon_m"])):  # fmt: skip
        assert [len(v) for v in section["polygon"]] == [2] * len(expected)
        for lat_lon, point in zip(section["polygon"], expected, strict=True):
            assert math.dist(local_m(lat_lon), point) < 0.02
    (mast,) = geofence["circles"]
    assert mast["inclusion"] is False and mast["circle"]["radius"] == 6
    assert math.dist(local_m(mast["circle"]["center"]), (25, 10)) < 0.02
    # The mission itself is unchanged by the fence.
    plain = api.get(f"/v1/plans/{plan_id}/mission", params={**QUERY, "format": "items"}).json()
    assert all(item["mission_type"] == 0 for item in plain)
    off = api.get(f"/v1/plans/{plan_id}/mission", params={**QUERY, "format": "qgc-plan",
                                                          "fence": "false"})  # fmt: skip
    assert off.json()["geoFence"] == {"circles": [], "polygons": [], "version": 2}


def test_geofence_comes_from_the_stored_request_when_the_result_has_no_echo(
    api: AsgiClient,
) -> None:
    plan_id = store(api, result_with(None), request={"airspace": AIRSPACE})
    geofence = api.get(
        f"/v1/plans/{plan_id}/mission", params={**QUERY, "format": "qgc-plan"}
    ).json()["geoFence"]
    assert len(geofence["polygons"]) == 2 and len(geofence["circles"]) == 1


def test_wpl_export_warns_that_it_drops_the_fence(api: AsgiClient) -> None:
    with_fence = store(api, result_with(AIRSPACE))
    response = api.get(f"/v1/plans/{with_fence}/mission", params={**QUERY, "format": "wpl"})
    assert response.status_code == 200 and response.text.startswith("QGC WPL 110")
    assert "no geofence: 9 fence items" in response.headers["x-skycast-warning"]
    without = store(api, result_with(None))
    plain = api.get(f"/v1/plans/{without}/mission", params={**QUERY, "format": "wpl"})
    assert "x-skycast-warning" not in plain.headers


def test_bad_stored_airspace_is_422_naming_the_field(api: AsgiClient) -> None:
    bad = {"no_fly": [AIRSPACE["no_fly"][0], {"name": "m", "center_m": [0, 0], "radius_m": 0}]}
    plan_id = store(api, result_with(bad))
    response = api.get(f"/v1/plans/{plan_id}/mission", params={**QUERY, "format": "qgc-plan"})
    assert response.status_code == 422
    assert response.json()["field"] == "airspace.no_fly[1].radius_m"


def test_upload_sends_the_fence_and_the_flight_never_breaches(
    api: AsgiClient, mock: MockAutopilot
) -> None:
    plan_id = store(api, result_with(AIRSPACE))
    body = {"plan_id": plan_id, "origin": ORIGIN, "fence": False}
    skipped = api.post("/v1/vehicles/uav1/mission", json=body, timeout=60)
    assert skipped.status_code == 200, skipped.text
    assert (skipped.json()["fence_items_sent"], skipped.json()["fence_verified"]) == (0, None)
    assert mock.fence() == []
    response = api.post(
        "/v1/vehicles/uav1/mission", json={"plan_id": plan_id, "origin": ORIGIN}, timeout=60
    )
    assert response.status_code == 200, response.text
    report = response.json()
    assert report["verified"] is True and report["items_sent"] == len(mock.mission())
    assert (report["fence_items_sent"], report["fence_verified"]) == (9, True)
    assert [i.command for i in mock.fence()] == [5001] * 4 + [5002] * 4 + [5004]
    assert api.get("/v1/vehicles/uav1").json()["last_upload"]["fence_items_sent"] == 9
    assert api.post("/v1/vehicles/uav1/start", timeout=60).status_code == 200
    last = report["items_sent"] - 1
    deadline = time.monotonic() + 30
    status: dict[str, Any] = {}
    while time.monotonic() < deadline:
        status = api.get("/v1/vehicles/uav1").json()
        if last in status["reached_items"] and status["fence_breach_count"] is not None:
            break
        time.sleep(0.2)
    assert last in status["reached_items"], status
    assert (status["fence_breached"], status["fence_breach_count"]) == (False, 0)
    assert mock.fence_status()["breach_count"] == 0


# -- end to end: the planner's plan with airspace, flown by the mock -----------------------------

PLANNED_AIRSPACE: dict[str, Any] = {
    "boundary_m": [[-60, -40], [60, -40], [60, 40], [-60, 40]],
    "no_fly": [
        {"name": "school", "polygon_m": [[-5, -8], [5, -8], [5, 8], [-5, 8]]},
        {"name": "mast", "center_m": [22, -4], "radius_m": 4},
    ],
    "margin_m": 1,
}


@pytest.fixture
def mock_at_start() -> Iterator[MockAutopilot]:
    """A fresh mock standing at the paper's start (-40, 0), where its plans begin.

    Fresh for each flight: a vehicle left hovering at the end of one plan would
    fly straight back to the next plan's q[0] -- through the school, a real
    breach that no plan covers.
    """
    lat, lon, _ = pymap3d.enu2geodetic(-40.0, 0.0, 0.0, ORIGIN["lat_deg"], ORIGIN["lon_deg"], 0.0)
    home = Origin(float(lat), float(lon), ORIGIN["alt_m"])
    with MockAutopilot("tcp:127.0.0.1:0", speedup=20.0, boot_time_s=0.0, home=home) as vehicle:
        yield vehicle


@pytest.mark.parametrize("method", ["asm", "global"])
def test_planned_airspace_plan_is_uploaded_with_its_fence_and_flown_without_breach(
    mock_at_start: MockAutopilot, tmp_path: Any, method: str
) -> None:
    settings = make_settings(tmp_path, vehicles={"uav1": mock_at_start.connection})
    api = AsgiClient(settings, headers={"Authorization": f"Bearer {settings.token}"})
    try:
        request = paper_request()
        request["solver"] = {"method": method}
        request["airspace"] = PLANNED_AIRSPACE
        created = api.post("/v1/plans", json=request, timeout=120)
        assert created.status_code == 201, created.text
        plan = created.json()
        assert plan["airspace"]["no_fly"][1] == PLANNED_AIRSPACE["no_fly"][1]  # the echo
        assert plan["airspace_clearance_m"] >= 1 - 1e-6
        geofence = api.get(
            f"/v1/plans/{plan['id']}/mission", params={**QUERY, "format": "qgc-plan"}
        ).json()["geoFence"]
        assert [p["inclusion"] for p in geofence["polygons"]] == [True, False]
        assert [c["circle"]["radius"] for c in geofence["circles"]] == [4]
        body = {"plan_id": plan["id"], "origin": ORIGIN}
        report = api.post("/v1/vehicles/uav1/mission", json=body, timeout=60).json()
        assert (report["verified"], report["fence_items_sent"], report["fence_verified"]) == (
            True, 9, True,
        )  # fmt: skip
        assert api.post("/v1/vehicles/uav1/start", timeout=60).status_code == 200
        last = report["items_sent"] - 1
        deadline = time.monotonic() + 30
        status: dict[str, Any] = {}
        while time.monotonic() < deadline:
            status = api.get("/v1/vehicles/uav1").json()
            if last in status["reached_items"] and status["fence_breach_count"] is not None:
                break
            time.sleep(0.2)
        assert last in status["reached_items"], status
        assert (status["fence_breached"], status["fence_breach_count"]) == (False, 0)
    finally:
        api.close()


def test_live_flight_target_check_comes_from_the_session_airspace() -> None:
    from service.api.flights import target_check_for

    assert target_check_for({"uav": {}}) is None
    check = target_check_for({"airspace": AIRSPACE})
    assert check is not None
    assert check((-20.0, -20.0), (20.0, -20.0)) is None
    assert "enters no-fly zone 'school'" in (check((-20.0, 0.0), (20.0, 0.0)) or "")
