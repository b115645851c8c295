"""Issue 12 over HTTP: propulsion energy in plans, slot answers and session history; bad input."""

from __future__ import annotations

import math

import pytest

from planner.energy import DEFAULT_PROPULSION
from tests.service.conftest import AsgiClient, paper_request, session_request, slot_body


def _power(speed_mps: float) -> float:
    return float(DEFAULT_PROPULSION.power_w(speed_mps))


def test_plan_reports_propulsion_energy(api: AsgiClient) -> None:
    response = api.post("/v1/plans", json=paper_request())
    assert response.status_code == 201, response.text
    plan = response.json()
    q, tau = plan["breaking_points_m"], plan["slot_duration_s"]
    expected = [_power(math.dist(q[n], q[n - 1]) / tau) for n in range(1, len(q))]
    assert plan["propulsion_power_w"] == pytest.approx(expected, rel=1e-9)
    assert plan["propulsion_energy_j"] == pytest.approx(tau * sum(expected), rel=1e-9)
    stored = api.get(f"/v1/plans/{plan['id']}").json()
    assert stored["propulsion_energy_j"] == plan["propulsion_energy_j"]


def test_session_slots_and_history_report_propulsion(api: AsgiClient) -> None:
    created = api.post("/v1/sessions", json=session_request())
    assert created.status_code == 201, created.text
    sid = created.json()["id"]
    previous, energy = [-40.0, 0.0], 0.0
    tau = 10.0 / 6
    for n in range(1, 4):
        answer = api.post(f"/v1/sessions/{sid}/slots", json=slot_body(n)).json()
        slot_power = _power(math.dist(previous, answer["breaking_point_m"]) / tau)
        energy += tau * slot_power
        assert answer["propulsion_power_w"] == pytest.approx(slot_power, rel=1e-9)
        assert answer["propulsion_energy_j"] == pytest.approx(energy, rel=1e-9)  # cumulative
        previous = answer["breaking_point_m"]
    replay = api.post(f"/v1/sessions/{sid}/slots", json=slot_body(2)).json()
    assert replay["propulsion_energy_j"] < energy  # slot 2's cumulative value, not the latest
    history = api.get(f"/v1/sessions/{sid}").json()
    assert len(history["propulsion_power_w"]) == 3
    assert history["propulsion_energy_j"] == pytest.approx(energy, rel=1e-9)


def test_bad_propulsion_is_422_naming_the_field(api: AsgiClient) -> None:
    request = paper_request()
    request["uav"]["propulsion"] = {"weight_n": -3.0}
    response = api.post("/v1/plans", json=request)
    assert response.status_code == 422
    assert "uav.propulsion.weight_n" in response.json()["field"]


def test_paper_with_energy_budget_is_422(api: AsgiClient) -> None:
    request = paper_request()
    request["solver"] = {"method": "paper"}
    request["uav"]["energy_budget_j"] = 3000.0
    response = api.post("/v1/plans", json=request)
    assert response.status_code == 422
    assert response.json()["field"] == "uav.energy_budget_j"


def test_budget_below_least_energy_is_422_infeasible_with_the_least_energy(
    api: AsgiClient,
) -> None:
    request = paper_request()
    request["uav"]["energy_budget_j"] = 1000.0  # least: 10 s at about 126 W
    response = api.post("/v1/plans", json=request)
    assert response.status_code == 422
    body = response.json()
    assert body["error"] == "infeasible"
    assert body["infeasible"]["least_energy_j"] == pytest.approx(1260.2, abs=0.5)
    assert "least propulsion energy" in body["detail"]


def test_cli_plan_with_infeasible_budget_exits_3(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    import json

    from service.cli import main

    request = paper_request()
    request["uav"]["energy_budget_j"] = 1000.0
    path = tmp_path / "req.json"
    path.write_text(json.dumps(request))
    assert main(["plan", str(path)]) == 3
    assert "least propulsion energy" in capsys.readouterr().err


def test_los_channel_plan_and_session(api: AsgiClient) -> None:
    request = paper_request()
    request["channel"].update({"model": "probabilistic_los", "environment": "suburban"})
    response = api.post("/v1/plans", json=request)
    assert response.status_code == 201, response.text
    free = api.post("/v1/plans", json=paper_request()).json()
    assert response.json()["total_rate_bps_hz"] < free["total_rate_bps_hz"]
    session = session_request()
    session["channel"].update({"model": "probabilistic_los", "environment": "suburban"})
    created = api.post("/v1/sessions", json=session)
    assert created.status_code == 201, created.text
    answer = api.post(f"/v1/sessions/{created.json()['id']}/slots", json=slot_body(1))
    assert answer.status_code == 200, answer.text


def test_unknown_environment_is_422(api: AsgiClient) -> None:
    request = paper_request()
    request["channel"].update({"model": "probabilistic_los", "environment": "rural"})
    response = api.post("/v1/plans", json=request)
    assert response.status_code == 422
    assert response.json()["field"] == "channel.environment"


def test_altitude_range_plan_over_http(api: AsgiClient) -> None:
    request = paper_request()
    request["uav"]["altitude_m"] = {"min": 20.0, "max": 120.0}
    request["channel"].update({"model": "probabilistic_los", "environment": "urban"})
    response = api.post("/v1/plans", json=request)
    assert response.status_code == 201, response.text
    plan = response.json()
    assert len(plan["altitudes_m"]) == len(plan["breaking_points_m"])
    assert plan["altitude_m"] == plan["altitudes_m"][0]
    plain = api.post("/v1/plans", json=paper_request()).json()
    assert "altitudes_m" not in plain


def test_altitude_range_for_paper_is_422(api: AsgiClient) -> None:
    request = paper_request()
    request["solver"] = {"method": "paper"}
    request["uav"]["altitude_m"] = {"min": 20.0, "max": 120.0}
    response = api.post("/v1/plans", json=request)
    assert response.status_code == 422
    assert response.json()["field"] == "uav.altitude_m"


def test_mission_of_an_altitude_range_plan_flies_its_altitudes(api: AsgiClient) -> None:
    request = paper_request()
    request["uav"]["altitude_m"] = {"min": 20.0, "max": 120.0}
    request["channel"].update({"model": "probabilistic_los", "environment": "dense_urban"})
    request["groups"] = [dict(g, min_rate_bps_hz=0.05) for g in request["groups"]]
    plan = api.post("/v1/plans", json=request).json()
    response = api.get(
        f"/v1/plans/{plan['id']}/mission",
        params={"format": "items", "lat": 47.397742, "lon": 8.545594, "alt": 488},
    )
    assert response.status_code == 200, response.text
    body = response.json()
    items = body["items"] if isinstance(body, dict) else body
    waypoints = [i for i in items[1:] if i["command"] == 16]
    assert {w["z"] for w in waypoints} <= set(plan["altitudes_m"])
    assert waypoints[0]["z"] == plan["altitudes_m"][0]
