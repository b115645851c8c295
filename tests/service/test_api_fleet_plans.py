"""Issue 25: fleet plans over HTTP (the real app, a real SQLite file): solve, store, list."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from service.cli import main
from tests.planner.fleet.requests import fleet_request
from tests.service.conftest import AsgiClient, paper_request
from tests.utils.fleet_check import check_fleet_result

FLEET_KEYS = {"uavs", "association", "min_separation_m", "fleet"}


@pytest.fixture(scope="module")
def request_body() -> dict:
    return fleet_request(2, 3, seed=7, fleet={"bands": "shared", "min_separation_m": 12.0})


@pytest.fixture(scope="module")
def plan(api: AsgiClient, request_body: dict) -> dict:
    response = api.post("/v1/plans", json=request_body)
    assert response.status_code == 201, response.text
    return response.json()


def test_a_fleet_plan_is_solved_and_returned_in_the_fleet_shape(
    plan: dict, request_body: dict
) -> None:
    assert plan["id"] and plan["created_at"]
    result = {k: v for k, v in plan.items() if k not in ("id", "created_at")}
    check_fleet_result(request_body, result)
    assert set(plan) >= FLEET_KEYS
    assert not {"breaking_points_m", "power_w", "altitude_m"} & set(plan)
    assert plan["fleet"]["bands"] == "shared"


def test_a_fleet_plan_is_stored_and_listed(api: AsgiClient, plan: dict) -> None:
    got = api.get(f"/v1/plans/{plan['id']}")
    assert got.status_code == 200
    assert json.dumps(got.json(), sort_keys=True) == json.dumps(plan, sort_keys=True)
    items = api.get("/v1/plans", params={"limit": 50}).json()["items"]
    mine = next(item for item in items if item["id"] == plan["id"])
    assert mine["uavs"] == ["uav1", "uav2"]
    assert mine["slots"] == len(plan["rates_bps_hz"])


def test_a_single_uav_plan_keeps_todays_shape(api: AsgiClient) -> None:
    single = api.post("/v1/plans", json=paper_request()).json()
    assert not FLEET_KEYS & set(single)
    items = api.get("/v1/plans", params={"limit": 50}).json()["items"]
    assert "uavs" not in next(item for item in items if item["id"] == single["id"])


def test_a_fleet_of_one_over_http_is_todays_plan(api: AsgiClient) -> None:
    request = paper_request()
    fleet = copy.deepcopy(request)
    fleet["uavs"] = [{"name": "solo", **fleet.pop("uav")}]
    a = api.post("/v1/plans", json=request).json()
    b = api.post("/v1/plans", json=fleet).json()
    for doc in (a, b):
        for key in ("id", "created_at", "solve_time_s", "kernel_load_s"):
            doc.pop(key, None)
    assert json.dumps(a) == json.dumps(b)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda r: r.update(uav={k: v for k, v in r["uavs"][0].items() if k != "name"}), "uavs"),
        (lambda r: r["uavs"][1].update(name="uav1"), "uavs[1].name"),
        (lambda r: r["uavs"][1].update(start_m=[-40.0, -15.0]), "uavs[1].start_m"),
        (lambda r: r.update(fleet={"association": {"g1": "uav1"}}), "fleet.association.g2"),
        (lambda r: r.update(fleet={"bands": "tdma"}), "fleet.bands"),
        (lambda r: r.update(solver={"method": "paper"}), "solver.method"),
        (lambda r: r["solver"].update(rate_model="path"), "solver.rate_model"),
    ],
)
def test_fleet_errors_are_422_naming_the_field(
    api: AsgiClient, request_body: dict, change: object, field: str
) -> None:
    body = copy.deepcopy(request_body)
    change(body)  # type: ignore[operator]
    response = api.post("/v1/plans", json=body)
    assert response.status_code == 422, response.text
    assert response.json()["field"] == field, response.json()


def test_skycast_plan_plans_a_fleet_and_refuses_paper_with_exit_2(
    tmp_path: Path, request_body: dict, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "fleet.json"
    path.write_text(json.dumps(request_body))
    out = tmp_path / "result.json"
    assert main(["plan", str(path), "-o", str(out)]) == 0
    check_fleet_result(request_body, json.loads(out.read_text()))
    paper = copy.deepcopy(request_body)
    paper["solver"] = {"method": "paper"}
    path.write_text(json.dumps(paper))
    assert main(["plan", str(path), "-o", str(out)]) == 2
    assert "solver.method" in capsys.readouterr().err


def test_a_fleet_plans_mission_is_per_uav(api: AsgiClient, plan: dict) -> None:
    url = f"/v1/plans/{plan['id']}/mission"
    where = {"lat": 47.397742, "lon": 8.545594, "alt": 488.0}
    missing = api.get(url, params=where)
    assert missing.status_code == 422 and missing.json()["field"] == "uav"
    assert "uav1, uav2" in missing.json()["detail"]
    for name in ("uav1", "uav2"):
        items = api.get(url, params={**where, "uav": name})
        assert items.status_code == 200, items.text
        assert len(items.json()) >= len(plan["rates_bps_hz"]) + 1
    single = api.post("/v1/plans", json=paper_request()).json()
    wrong = api.get(f"/v1/plans/{single['id']}/mission", params={**where, "uav": "uav1"})
    assert wrong.status_code == 422 and wrong.json()["field"] == "uav"


def test_a_mixed_kinematic_fleet_asm_plan_is_solved_stored_and_checked(api: AsgiClient) -> None:
    body = fleet_request(2, 3, seed=1, method="asm", fleet={"bands": "orthogonal"})
    body["horizon"] = {"duration_s": 16.0, "slots": 8}
    body["uavs"][0]["max_accel_mps2"] = 2.5  # the other UAV flies chords
    response = api.post("/v1/plans", json=body)
    assert response.status_code == 201, response.text
    plan = response.json()
    check_fleet_result(body, {k: v for k, v in plan.items() if k not in ("id", "created_at")})
    assert "trajectory" in plan["uavs"][0] and "trajectory" not in plan["uavs"][1]
    assert api.get(f"/v1/plans/{plan['id']}").json() == plan
