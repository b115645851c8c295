"""``airspace`` in ``POST /v1/plans`` and ``POST /v1/sessions`` (issue 9, request side)."""

from __future__ import annotations

import copy
from typing import Any

import pytest

from tests.service.conftest import AsgiClient, paper_request, session_request
from tests.utils.airspace_check import assert_path_clear

AIRSPACE: dict[str, Any] = {
    "boundary_m": [[-60, -45], [60, -45], [60, 45], [-60, 45]],
    "no_fly": [
        {"name": "school", "polygon_m": [[-10, -5], [5, -5], [5, 12], [-10, 12]]},
        {"name": "mast", "center_m": [25, 2], "radius_m": 6},
    ],
    "margin_m": 2,
}


def test_plan_with_airspace_goes_around_and_echoes_it(api: AsgiClient) -> None:
    response = api.post("/v1/plans", json={**paper_request(), "airspace": AIRSPACE})
    assert response.status_code == 201, response.text
    result = response.json()
    assert result["airspace"]["no_fly"][1] == {
        "name": "mast",
        "center_m": [25.0, 2.0],
        "radius_m": 6.0,
    }
    assert result["airspace"]["margin_m"] == 2.0
    clearance = assert_path_clear(AIRSPACE, result["breaking_points_m"])
    assert result["airspace_clearance_m"] == pytest.approx(clearance, abs=1e-9)
    stored = api.get(f"/v1/plans/{result['id']}").json()
    assert stored["airspace"] == result["airspace"]


def test_plan_without_airspace_states_null(api: AsgiClient) -> None:
    result = api.post("/v1/plans", json=paper_request()).json()
    assert result["airspace"] is None and result["airspace_clearance_m"] is None


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda a: a["no_fly"][1].update(radius_m=0), "airspace.no_fly[1].radius_m"),
        (lambda a: a.update(margin_m=-1), "airspace.margin_m"),
        (
            lambda a: a["no_fly"][0].update(polygon_m=[[0, 20], [5, 25], [0, 25], [5, 20]]),
            "airspace.no_fly[0].polygon_m",
        ),
        (lambda a: a["no_fly"].append({"center_m": [40, 0], "radius_m": 1}), "uav.end_m"),
    ],
)
def test_bad_airspace_is_422_naming_the_field(api: AsgiClient, change: Any, field: str) -> None:
    airspace = copy.deepcopy(AIRSPACE)
    change(airspace)
    for path, body in (
        ("/v1/plans", {**paper_request(), "airspace": airspace}),
        ("/v1/sessions", {**session_request(), "airspace": airspace}),
    ):
        response = api.post(path, json=body)
        assert response.status_code == 422, response.text
        assert response.json()["field"] == field, response.text


def test_paper_with_airspace_is_422(api: AsgiClient) -> None:
    body = {**paper_request(), "airspace": AIRSPACE, "solver": {"method": "paper"}}
    response = api.post("/v1/plans", json=body)
    assert response.status_code == 422
    assert response.json()["field"] == "solver.method"


def test_unreachable_end_is_422_infeasible_for_plans_and_sessions(api: AsgiClient) -> None:
    wall = {"no_fly": [{"name": "wall", "polygon_m": [[-2, -45], [2, -45], [2, 45], [-2, 45]]}]}
    for path, body in (
        ("/v1/plans", {**paper_request(), "airspace": wall}),
        ("/v1/sessions", {**session_request(), "airspace": wall}),
    ):
        response = api.post(path, json=body)
        assert response.status_code == 422, response.text
        error = response.json()
        assert error["error"] == "infeasible"
        assert "shortest allowed path" in error["detail"] and "N*S_max" in error["detail"]


def test_session_with_airspace_decides_allowed_slots(api: AsgiClient) -> None:
    created = api.post("/v1/sessions", json={**session_request(), "airspace": AIRSPACE})
    assert created.status_code == 201, created.text
    url = f"/v1/sessions/{created.json()['id']}/slots"
    users = [{"name": g["name"], "users": g["users"]} for g in paper_request()["groups"]]
    points = [[-40.0, 0.0]]
    for n in range(1, 7):
        response = api.post(url, json={"slot": n, "groups": users})
        assert response.status_code == 200, response.text
        decision = response.json()
        points.append(decision["breaking_point_m"])
        own = assert_path_clear(AIRSPACE, points[-2:])
        assert decision["airspace_clearance_m"] == pytest.approx(own, abs=1e-9)
    assert points[-1] == [40.0, 0.0]
    clearance = assert_path_clear(AIRSPACE, points)
    history = api.get(f"/v1/sessions/{created.json()['id']}").json()
    assert history["airspace"]["margin_m"] == 2.0
    assert history["airspace_clearance_m"] == pytest.approx(clearance, abs=1e-9)
    assert len(history["slot_clearance_m"]) == 6
