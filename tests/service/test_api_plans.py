"""``/v1/plans`` over httpx's ASGI transport: solve, store, list, export, and every error."""

from __future__ import annotations

import copy
import json

import pytest

from tests.service.conftest import AsgiClient, paper_request


@pytest.fixture(scope="module")
def plan(api: AsgiClient) -> dict:
    response = api.post("/v1/plans", json=paper_request())
    assert response.status_code == 201, response.text
    return response.json()


def test_post_plan_returns_id_and_every_result_field(plan: dict) -> None:
    assert plan["id"]
    for name in (
        "status",
        "method",
        "breaking_points_m",
        "power_w",
        "rates_bps_hz",
        "total_rate_bps_hz",
        "upper_bound_bps_hz",
        "slot_duration_s",
        "altitude_m",
        "groups",
        "iterations",
        "solve_time_s",
    ):
        assert name in plan, name
    assert plan["method"] == "asm"
    assert len(plan["breaking_points_m"]) == 7
    assert plan["breaking_points_m"][0] == [-40.0, 0.0]
    assert plan["breaking_points_m"][-1] == [40.0, 0.0]
    assert len(plan["power_w"]) == 6 and len(plan["power_w"][0]) == 3
    assert plan["total_rate_bps_hz"] == pytest.approx(sum(map(sum, plan["rates_bps_hz"])), rel=1e-9)


def test_get_plan_returns_the_stored_plan(api: AsgiClient, plan: dict) -> None:
    response = api.get(f"/v1/plans/{plan['id']}")
    assert response.status_code == 200
    assert response.json()["breaking_points_m"] == plan["breaking_points_m"]


def test_list_is_newest_first_and_paged(api: AsgiClient, plan: dict) -> None:
    newer = api.post("/v1/plans", json=paper_request()).json()
    page = api.get("/v1/plans", params={"limit": 1}).json()
    assert page["items"][0]["id"] == newer["id"]
    assert page["total"] >= 2 and page["limit"] == 1 and page["next_offset"] == 1
    second = api.get("/v1/plans", params={"limit": 1, "offset": 1}).json()
    assert second["items"][0]["id"] == plan["id"]


def test_unknown_plan_is_404(api: AsgiClient) -> None:
    response = api.get("/v1/plans/nope")
    assert response.status_code == 404
    assert response.json()["error"] == "not_found"


def test_bad_track_is_422_naming_the_field(api: AsgiClient) -> None:
    request = paper_request()
    request["groups"][0]["users"][1] = {"name": "u2", "track_m": [[0, 0], [1, 0]]}
    response = api.post("/v1/plans", json=request)
    assert response.status_code == 422
    body = response.json()
    assert body["field"] == "groups[0].users[1].track_m"
    assert body["detail"].startswith("groups[0].users[1].track_m:")


def test_wrong_type_is_422_naming_the_field(api: AsgiClient) -> None:
    request = paper_request()
    request["uav"]["altitude_m"] = "high"
    response = api.post("/v1/plans", json=request)
    assert response.status_code == 422
    assert response.json()["field"] == "uav.altitude_m"
    assert "traceback" not in response.text.lower()


def test_unreachable_end_is_422_from_the_planner(api: AsgiClient) -> None:
    request = paper_request()
    request["uav"]["end_m"] = [4000, 0]
    response = api.post("/v1/plans", json=request)
    assert response.status_code == 422
    assert response.json()["field"] == "uav.end_m"


def test_infeasible_qos_is_422_with_the_diagnosis(api: AsgiClient) -> None:
    request = paper_request()
    for group in request["groups"]:
        group["min_rate_bps_hz"] = 6.0
    response = api.post("/v1/plans", json=request)
    assert response.status_code == 422, response.text
    body = response.json()
    assert body["error"] == "infeasible"
    assert body["infeasible"]["slots"], body
    assert {"slot", "groups", "required_power_w"} <= set(body["infeasible"]["slots"][0])
    assert 0 <= body["infeasible"]["max_common_min_rate_bps_hz"] < 6.0
    assert "largest common minimum rate" in body["detail"]


def test_not_json_is_422(api: AsgiClient) -> None:
    response = api.post("/v1/plans", content=b"{nope", headers={"content-type": "application/json"})
    assert response.status_code == 422


def test_nan_is_rejected(api: AsgiClient) -> None:
    text = json.dumps(paper_request()).replace('"altitude_m": 25', '"altitude_m": NaN')
    response = api.post("/v1/plans", content=text, headers={"content-type": "application/json"})
    assert response.status_code == 422
    assert response.json()["field"] == "uav.altitude_m"


@pytest.mark.parametrize(
    "headers", [{}, {"Authorization": "Bearer wrong"}, {"Authorization": "Basic x"}]
)
def test_v1_routes_need_the_token(api: AsgiClient, headers: dict) -> None:
    for method, url in (
        ("GET", "/v1/plans"),
        ("POST", "/v1/plans"),
        ("GET", "/v1/vehicles"),
        ("POST", "/v1/sessions"),
        ("GET", "/v1/sessions/x"),
    ):
        response = api.run(api.client.request(method, url, headers={"Authorization": ""} | headers))
        assert response.status_code == 401, (method, url)
        assert response.headers["www-authenticate"] == "Bearer"


def test_health_routes_need_no_token(api: AsgiClient) -> None:
    assert api.get("/healthz", headers={"Authorization": ""}).status_code == 200
    ready = api.get("/readyz", headers={"Authorization": ""})
    assert ready.status_code == 200, ready.text
    assert ready.json()["status"] == "ready"


def test_mission_export_in_three_formats(api: AsgiClient, plan: dict) -> None:
    where = {"lat": 47.397742, "lon": 8.545594, "alt": 488.0}
    items = api.get(f"/v1/plans/{plan['id']}/mission", params={**where, "format": "items"})
    assert items.status_code == 200, items.text
    assert isinstance(items.json(), list) and len(items.json()) >= 8
    qgc = api.get(f"/v1/plans/{plan['id']}/mission", params={**where, "format": "qgc-plan"})
    assert qgc.status_code == 200 and qgc.json()["fileType"] == "Plan"
    wpl = api.get(f"/v1/plans/{plan['id']}/mission", params={**where, "format": "wpl"})
    assert wpl.status_code == 200 and wpl.text.startswith("QGC WPL 110")
    assert wpl.headers["content-type"].startswith("text/plain")


def test_mission_export_errors(api: AsgiClient, plan: dict) -> None:
    url = f"/v1/plans/{plan['id']}/mission"
    assert api.get(url, params={"lat": 91, "lon": 0, "alt": 0}).json()["field"] == "lat"
    assert api.get(url, params={"lat": 0, "lon": 0, "alt": 0, "format": "kml"}).status_code == 422
    assert api.get(url, params={"lon": 0, "alt": 0}).json()["field"] == "lat"
    assert api.get(url, params={"lat": 0, "lon": 0}).json()["field"] == "alt"  # no silent 0
    where = {"lat": 0, "lon": 0, "alt": 0}
    assert api.get("/v1/plans/nope/mission", params=where).status_code == 404


def test_body_over_the_limit_is_413(small_api: AsgiClient) -> None:
    request = paper_request()
    request["padding"] = "x" * 5000
    response = small_api.post("/v1/plans", json=request)
    assert response.status_code == 413
    assert response.json()["error"] == "payload_too_large"


def test_chunked_body_over_the_limit_is_413(small_api: AsgiClient) -> None:
    async def chunks():  # no Content-Length: the limit is enforced while reading
        yield b'{"padding": "'
        for _ in range(10):
            yield b"x" * 1000
        yield b'"}'

    response = small_api.post(
        "/v1/plans", content=chunks(), headers={"content-type": "application/json"}
    )
    assert response.status_code == 413


def test_limits_are_422_naming_the_field(small_api: AsgiClient) -> None:
    request = paper_request()
    request["horizon"]["slots"] = 9
    assert small_api.post("/v1/plans", json=request).json()["field"] == "horizon.slots"
    request = paper_request()
    response = small_api.post("/v1/plans", json=request)  # 3 groups > 2
    assert response.status_code == 422 and response.json()["field"] == "groups"
    request["groups"] = request["groups"][:2]
    response = small_api.post("/v1/plans", json=request)  # 5 users > 3
    assert response.status_code == 422 and response.json()["field"] == "groups[0].users"


def test_plan_over_the_time_limit_is_504_and_the_pool_recovers(small_api: AsgiClient) -> None:
    request = paper_request()
    request["groups"] = [dict(g, users=g["users"][:3]) for g in request["groups"][:2]]
    request["solver"] = {"method": "paper"}  # seconds: far over the 0.2 s limit
    response = small_api.post("/v1/plans", json=request)
    assert response.status_code == 504, response.text
    assert "0.2 s limit" in response.json()["detail"]
    quick = copy.deepcopy(request)
    quick["horizon"]["slots"] = 1
    quick["solver"] = {"method": "asm"}
    for _ in range(50):  # the killed worker is replaced; a quick plan fits the limit again
        if small_api.post("/v1/plans", json=quick).status_code == 201:
            break
    else:
        pytest.fail("the plan pool did not recover after a timeout")
