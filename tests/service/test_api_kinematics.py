"""Issue 21 over HTTP: sessions with kinematics answer velocity_mps and the slot trajectory."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tests.service.conftest import AsgiClient, paper_request, session_request, slot_body
from tests.utils.kinematics_check import check_trajectory


def _kin_session(**uav: object) -> dict:
    body = session_request(slots=6)
    body["horizon"]["duration_s"] = 20.0  # 80 m from rest to rest at 2.5 m/s^2 needs > 12 s
    body["uav"].update({"max_accel_mps2": 2.5, **uav})
    return body


def test_slot_answers_carry_velocity_and_trajectory(api: AsgiClient) -> None:
    created = api.post("/v1/sessions", json=_kin_session(max_jerk_mps3=5.0))
    assert created.status_code == 201, created.text
    url = f"/v1/sessions/{created.json()['id']}/slots"
    answers = []
    for n in range(1, 7):
        response = api.post(url, json=slot_body(n, shift_m=1.0))
        assert response.status_code == 200, response.text
        answers.append(response.json())
    again = api.post(url, json=slot_body(6, shift_m=1.0))  # idempotent re-send
    assert again.status_code == 200 and again.json() == answers[-1]
    segments = [a["trajectory"] for a in answers]
    tau = 20.0 / 6
    traj = {
        "dt_s": segments[0]["dt_s"],
        "position_m": segments[0]["position_m"][:1]
        + [p for s in segments for p in s["position_m"][1:]],
        "velocity_mps": segments[0]["velocity_mps"][:1]
        + [v for s in segments for v in s["velocity_mps"][1:]],
        "acceleration_mps2": [a for s in segments for a in s["acceleration_mps2"][:-1]]
        + segments[-1]["acceleration_mps2"][-1:],
    }
    q = [[-40.0, 0.0]] + [a["breaking_point_m"] for a in answers]
    vel = [[0.0, 0.0]] + [a["velocity_mps"] for a in answers]
    check_trajectory(traj, q, vel, tau, 10.0, 2.5, 5.0)
    history = api.get(f"/v1/sessions/{created.json()['id']}").json()
    assert history["velocities_mps"] == vel
    assert history["trajectories"] == segments
    assert len(history["propulsion_power_w"]) == 6
    for prev, nxt in itertools.pairwise(segments):  # C2 across the answers
        np.testing.assert_allclose(
            nxt["acceleration_mps2"][0], prev["acceleration_mps2"][-1], atol=1e-6
        )


def test_without_kinematics_no_new_key(api: AsgiClient) -> None:
    created = api.post("/v1/sessions", json=session_request(slots=6))
    url = f"/v1/sessions/{created.json()['id']}/slots"
    answer = api.post(url, json=slot_body(1)).json()
    assert "velocity_mps" not in answer and "trajectory" not in answer


def test_bad_and_infeasible_kinematics_are_422(api: AsgiClient) -> None:
    bad = api.post("/v1/sessions", json=_kin_session(max_accel_mps2=-2.0))
    assert bad.status_code == 422 and "max_accel_mps2" in bad.text
    fast = api.post("/v1/sessions", json=_kin_session(start_velocity_mps=[20.0, 0.0]))
    assert fast.status_code == 422, fast.text
    assert "start_velocity_mps" in fast.text
    far = api.post("/v1/sessions", json=_kin_session(max_accel_mps2=0.5))
    assert far.status_code == 422 and "uav.end_m" in far.text
    assert far.json()["infeasible"]["field"] == "uav.end_m"
    # a plan (solved in a worker process): the same diagnosis crosses the process boundary
    plan = {**_kin_session(max_accel_mps2=0.5), "solver": {"method": "asm"}}
    plan.pop("policy")
    plan["groups"] = [{"name": "g1", "min_rate_bps_hz": 0.1, "users": [{"position_m": [0.0, 0.0]}]}]
    far_plan = api.post("/v1/plans", json=plan)
    assert far_plan.status_code == 422, far_plan.text
    assert far_plan.json()["error"] == "infeasible"
    assert far_plan.json()["infeasible"]["field"] == "uav.end_m"
    assert far_plan.json()["detail"].startswith("infeasible kinematics: uav.end_m")
    body = {
        **_kin_session(),
        "groups": [{"name": "g1", "min_rate_bps_hz": 0.1, "users": [{"position_m": [0.0, 0.0]}]}],
        "solver": {"method": "paper"},
    }
    body.pop("policy")
    paper = api.post("/v1/plans", json=body)
    assert paper.status_code == 422 and "solver.method" in paper.text


@pytest.mark.parametrize(
    ("accel", "code", "words"), [(2.5, 3, "uav.end_m"), (-2.5, 2, "uav.max_accel_mps2")]
)
def test_cli_plan_exit_codes(tmp_path, capsys, accel: float, code: int, words: str) -> None:  # type: ignore[no-untyped-def]
    import json

    from service.cli import main

    request = paper_request()
    request["uav"]["max_accel_mps2"] = accel  # 80 m from rest to rest in 10 s: infeasible
    path = tmp_path / "request.json"
    path.write_text(json.dumps(request))
    assert main(["plan", str(path)]) == code
    assert words in capsys.readouterr().err


def test_kinematic_infeasibility_crosses_the_worker_boundary() -> None:
    from planner.errors import KinematicsInfeasible
    from service.api.tasks import decode_error, encode_error

    exc = KinematicsInfeasible("uav.start_velocity_mps", "its speed 12 m/s is above 10 m/s")
    back = decode_error(*encode_error(exc))
    assert isinstance(back, KinematicsInfeasible)
    assert (back.field_name, back.reason, str(back)) == (exc.field_name, exc.reason, str(exc))


def test_session_with_airspace_and_kinematics_keeps_every_point_clear(api: AsgiClient) -> None:
    from tests.utils.kinematics_check import check_clearance

    zone = {"center_m": [0.0, 0.0], "radius_m": 8.0}
    body = _kin_session(max_jerk_mps3=5.0)
    body["airspace"] = {"no_fly": [zone], "margin_m": 1.0}
    created = api.post("/v1/sessions", json=body)
    assert created.status_code == 201, created.text  # 422 before
    url = f"/v1/sessions/{created.json()['id']}/slots"
    for n in range(1, 7):
        response = api.post(url, json=slot_body(n, shift_m=1.0))
        assert response.status_code == 200, response.text
        answer = response.json()
        seg = answer["trajectory"]
        sag = 2.5 * seg["dt_s"] ** 2 / 8
        assert check_clearance(seg["position_m"], [zone], sag) >= 1.0 - 1e-6
        assert answer["airspace_clearance_m"] >= 1.0 - 1e-9
    assert answer["breaking_point_m"] == body["uav"]["end_m"]
