"""Fleet sessions over HTTP (issue 25): ``uavs`` + ``fleet`` in, the fleet slot answer out,
the history, a restart that continues the session, a fleet of one equal to today's session,
and bad input named."""

from __future__ import annotations

import copy
import itertools
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.service.conftest import AUTH, AsgiClient, make_settings, session_request, slot_body
from tests.utils.fleet_check import check_fleet_result


def fleet_session(k: int = 3, gap_m: float = 20.0, **fleet: Any) -> dict[str, Any]:
    """The paper's session with K UAVs side by side ``gap_m`` apart (crowded on purpose)."""
    body = session_request(6)
    uav = body.pop("uav")
    body["uavs"] = []
    for i in range(k):
        entry = copy.deepcopy(uav)
        entry["name"] = f"uav{i}"
        entry["start_m"][1] += gap_m * (i - (k - 1) / 2)
        entry["end_m"][1] += gap_m * (i - (k - 1) / 2)
        body["uavs"].append(entry)
    body["fleet"] = {"min_separation_m": 20.0, **fleet}
    return body


def check_history(
    body: dict[str, Any], bodies: list[dict[str, Any]], history: dict[str, Any]
) -> None:
    """fleetplan's independent fleet checker on a complete session: the session as a plan
    request whose users follow the slot bodies (tracks), its history as the result."""
    groups = []
    for group in body["groups"]:
        names = sorted(
            {
                u["name"]
                for b in bodies
                for g in b["groups"]
                if g["name"] == group["name"]
                for u in g["users"]
            }
        )
        users = []
        for name in names:
            track = []
            for b in bodies:
                found = [
                    u["position_m"]
                    for g in b["groups"]
                    if g["name"] == group["name"]
                    for u in g["users"]
                    if u["name"] == name
                ]
                track.append(found[0] if found else None)
            users.append({"name": name, "track_m": track})
        groups.append({**group, "users": users})
    check_fleet_result({**body, "groups": groups}, {**history, "upper_bound_bps_hz": None})


def _separated(before: list[list[float]], after: list[list[float]], d: float) -> None:
    t = np.linspace(0.0, 1.0, 2001)[:, None]
    a0, a1 = np.array(before), np.array(after)
    for i, j in itertools.combinations(range(len(a0)), 2):
        pi = a0[i] + t * (a1[i] - a0[i])
        pj = a0[j] + t * (a1[j] - a0[j])
        assert np.hypot(*(pi - pj).T).min() >= d * (1 - 1e-9)


def test_a_fleet_session_decides_every_uav_in_the_fleet_shape(api: AsgiClient) -> None:
    created = api.post("/v1/sessions", json=fleet_session(reassociate=True))
    assert created.status_code == 201, created.text
    info = created.json()
    assert [u["name"] for u in info["uavs"]] == ["uav0", "uav1", "uav2"]
    assert info["position_m"] == info["uavs"][0]["position_m"]
    sid = info["id"]
    previous = [u["position_m"] for u in info["uavs"]]
    total = 0.0
    for n in range(1, 7):
        response = api.post(f"/v1/sessions/{sid}/slots", json=slot_body(n, shift_m=2.0))
        assert response.status_code == 200, response.text
        answer = response.json()
        assert "breaking_point_m" not in answer and "power_w" not in answer
        points = [u["breaking_point_m"] for u in answer["uavs"]]
        _separated(previous, points, 20.0)
        assert answer["min_separation_m"] >= 20.0 * (1 - 1e-9)
        assert set(answer["association"]) <= {"uav0", "uav1", "uav2"}
        rates = np.zeros(3)
        for u in answer["uavs"]:
            assert sum(u["power_w"]) <= 2.0 * (1 + 1e-9)
            serves = [a == u["name"] for a in answer["association"]]
            assert all(p == 0.0 for p, s in zip(u["power_w"], serves, strict=True) if not s)
            rates += u["rates_bps_hz"]
        np.testing.assert_allclose(answer["rates_bps_hz"], rates)
        assert min(answer["rates_bps_hz"]) >= 0.25 - 1e-9
        total += answer["slot_rate_bps_hz"]
        assert answer["total_rate_bps_hz"] == pytest.approx(total)
        previous = points
    assert answer["end_miss_m"] == 0.0
    history = api.get(f"/v1/sessions/{sid}").json()
    assert history["status"] == "complete" and history["slot"] == 6
    check_history(
        fleet_session(reassociate=True), [slot_body(n, shift_m=2.0) for n in range(1, 7)], history
    )
    assert [u["breaking_points_m"][-1] for u in history["uavs"]] == previous
    assert len(history["association"]) == 6 and len(history["association"][0]) == 3
    assert all(len(u["power_w"]) == 6 for u in history["uavs"])
    assert history["total_rate_bps_hz"] == answer["total_rate_bps_hz"]
    replay = api.post(f"/v1/sessions/{sid}/slots", json=slot_body(6, shift_m=2.0))
    assert replay.json() == answer
    assert api.post(f"/v1/sessions/{sid}/slots", json=slot_body(6)).status_code == 409


def test_a_fixed_association_is_kept(api: AsgiClient) -> None:
    association = {"g1": "uav1", "g2": "uav0", "g3": "uav1"}
    sid = api.post(
        "/v1/sessions", json=fleet_session(k=2, gap_m=40.0, association=association)
    ).json()["id"]
    for n in range(1, 4):
        answer = api.post(f"/v1/sessions/{sid}/slots", json=slot_body(n)).json()
        assert answer["association"] == ["uav1", "uav0", "uav1"]
        assert answer["uavs"][0]["power_w"][0] == 0.0 and answer["uavs"][1]["power_w"][1] == 0.0


def test_a_fleet_of_one_is_todays_session(api: AsgiClient) -> None:
    single = session_request(6)
    one = copy.deepcopy(single)
    one["uavs"] = [{**one.pop("uav"), "name": "solo"}]
    a = api.post("/v1/sessions", json=single).json()
    b = api.post("/v1/sessions", json=one).json()
    assert {k: v for k, v in a.items() if k != "id"} == {k: v for k, v in b.items() if k != "id"}
    for n in range(1, 7):
        ra = api.post(
            f"/v1/sessions/{a['id']}/slots", json=slot_body(n, drop="g2" if n == 3 else None)
        )
        rb = api.post(
            f"/v1/sessions/{b['id']}/slots", json=slot_body(n, drop="g2" if n == 3 else None)
        )
        assert ra.status_code == rb.status_code == 200
        assert ra.json() == rb.json()
    ha, hb = (api.get(f"/v1/sessions/{s['id']}").json() for s in (a, b))
    for h in (ha, hb):
        del h["id"], h["created_at"]
    assert ha == hb


def test_a_restart_continues_a_fleet_session(tmp_path: Path) -> None:
    settings = make_settings(tmp_path)
    client = AsgiClient(settings, headers=AUTH)
    try:
        sid = client.post("/v1/sessions", json=fleet_session()).json()["id"]
        before = [
            client.post(f"/v1/sessions/{sid}/slots", json=slot_body(n)).json() for n in (1, 2, 3)
        ]
    finally:
        client.close()
    client = AsgiClient(settings, headers=AUTH)
    try:
        history = client.get(f"/v1/sessions/{sid}").json()
        assert history["slot"] == 3
        assert [u["breaking_points_m"][1:] for u in history["uavs"]] == [
            [b["uavs"][k]["breaking_point_m"] for b in before] for k in range(3)
        ]
        assert history["association"] == [b["association"] for b in before]
        assert client.post(f"/v1/sessions/{sid}/slots", json=slot_body(3)).json() == before[-1]
        for n in (4, 5, 6):
            response = client.post(f"/v1/sessions/{sid}/slots", json=slot_body(n))
            assert response.status_code == 200, response.text
            # auto without reassociate: slot 1's association kept across the restart
            assert response.json()["association"] == before[0]["association"]
        ends = [u["end_m"] for u in fleet_session()["uavs"]]
        assert [u["breaking_point_m"] for u in response.json()["uavs"]] == ends
    finally:
        client.close()


def _bad(change: Any) -> dict[str, Any]:
    body = fleet_session()
    change(body)
    return body


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda b: b.update(uav=copy.deepcopy(session_request()["uav"])), "uavs"),
        (lambda b: [b.pop("uavs"), b.pop("fleet")], "uav"),
        (lambda b: b["uavs"][2].update(name="uav0"), "uavs[2].name"),
        (lambda b: b["uavs"][1].update(start_m=[-40.0, -5.0]), "uavs[1].start_m"),
        (lambda b: b["uavs"][0].update(max_accel_mps2=-1.0), "uavs[0].max_accel_mps2"),
        (lambda b: b["uavs"][1].update(energy_budget_j=1e4), "uavs[1].energy_budget_j"),
        (lambda b: b["fleet"].update(bands="both"), "fleet.bands"),
        (lambda b: b["fleet"].update(min_separation_m=-1.0), "fleet.min_separation_m"),
        (lambda b: b["fleet"].update(association={"g1": "uav0"}), "fleet.association.g2"),
        (
            lambda b: b["fleet"].update(association={"g1": "x", "g2": "uav0", "g3": "uav0"}),
            "fleet.association.g1",
        ),
        (
            lambda b: b["fleet"].update(
                association={"g1": "uav0", "g2": "uav0", "g3": "uav0"}, reassociate=True
            ),
            "fleet.reassociate",
        ),
        (lambda b: b["uavs"][0].update(nmae="x"), "uavs[0].nmae"),
        (
            lambda b: b.update(airspace={"no_fly": [{"center_m": [0, 0], "radius_m": -1}]}),
            "airspace.no_fly[0].radius_m",
        ),
    ],
)
def test_bad_fleet_sessions_are_422_naming_the_field(
    api: AsgiClient, change: Any, field: str
) -> None:
    response = api.post("/v1/sessions", json=_bad(change))
    assert response.status_code == 422, response.text
    assert response.json()["field"] == field, response.json()


def test_fleet_without_uavs_is_422_naming_fleet(api: AsgiClient) -> None:
    body = session_request()
    body["fleet"] = {"min_separation_m": 5.0}
    response = api.post("/v1/sessions", json=body)
    assert response.status_code == 422 and response.json()["field"] == "fleet"


def _wall_fleet(tmp_path: Path, body: dict[str, Any], timeout_s: float) -> dict[str, Any]:
    """A wall-clock fleet session fed the paper's positions until complete: its history."""
    from tests.service.feeds.helpers import user_positions, wait_until

    client = AsgiClient(make_settings(tmp_path, clock_poll_s=0.05), headers=AUTH)
    try:
        created = client.post("/v1/sessions", json=body)
        assert created.status_code == 201, created.text
        sid = created.json()["id"]
        assert created.json()["clock"]["next_slot"] == 1

        def complete() -> bool:
            positions = [
                {"user": user, "position_m": position}
                for user, position in user_positions().items()
            ]
            client.post(f"/v1/sessions/{sid}/positions", json={"positions": positions})
            return bool(client.get(f"/v1/sessions/{sid}").json()["status"] == "complete")

        assert wait_until(complete, timeout_s=timeout_s, step_s=0.2)
        return dict(client.get(f"/v1/sessions/{sid}").json())
    finally:
        client.close()


def test_a_wall_clock_fleet_session_decides_its_deadlines(tmp_path: Path) -> None:
    from tests.service.feeds.helpers import wall_session

    body = wall_session(slots=4)
    fleet = fleet_session(k=2, gap_m=40.0)
    body.pop("uav")
    body.update(uavs=fleet["uavs"], fleet=fleet["fleet"])
    history = _wall_fleet(tmp_path, body, timeout_s=30)
    assert [len(u["breaking_points_m"]) for u in history["uavs"]] == [5, 5]
    assert history["min_separation_m"] >= 20.0 * (1 - 1e-9)
    assert history["uavs"][1]["breaking_points_m"][-1] == fleet["uavs"][1]["end_m"]


def test_a_shared_band_fleet_session(api: AsgiClient) -> None:
    body = fleet_session(k=2, gap_m=60.0, bands="shared", reassociate=True)
    for group in body["groups"]:
        group["min_rate_bps_hz"] = 0.05
    created = api.post("/v1/sessions", json=body)
    assert created.status_code == 201, created.text
    sid = created.json()["id"]
    for n in range(1, 7):
        response = api.post(f"/v1/sessions/{sid}/slots", json=slot_body(n))
        assert response.status_code == 200, response.text
        answer = response.json()
        assert min(answer["rates_bps_hz"]) >= 0.05 - 1e-9
        np.testing.assert_allclose(
            answer["rates_bps_hz"], np.sum([u["rates_bps_hz"] for u in answer["uavs"]], axis=0)
        )
    history = api.get(f"/v1/sessions/{sid}").json()
    assert history["fleet"]["bands"] == "shared" and history["slot"] == 6
    check_history(body, [slot_body(n) for n in range(1, 7)], history)


def test_the_session_feed_draws_a_fleet(api: AsgiClient) -> None:
    from service.api.online import answer_json
    from service.api.routes.events import snapshot

    sid = api.post("/v1/sessions", json=fleet_session(k=2, gap_m=40.0)).json()["id"]
    answers = [api.post(f"/v1/sessions/{sid}/slots", json=slot_body(n)).json() for n in (1, 2)]
    repo = api.app.state.skycast.repo
    record = repo.get_session(sid)
    decided = repo.decisions_after(record.pk, 0)
    view = snapshot(record, decided)
    assert [u["name"] for u in view["uavs"]] == ["uav0", "uav1"]
    assert view["start_m"] == view["uavs"][0]["breaking_points_m"][0]
    assert answer_json(record.config, [d for d, _ in decided]) == answers[-1]


def _users_sent(body: dict[str, Any], slot: dict[str, Any]) -> list[list[list[float]]]:
    """A slot body's users per group, in the session's group order (absent: empty)."""
    sent = {g["name"]: [u["position_m"] for u in g["users"]] for g in slot["groups"]}
    return [sent.get(g["name"], []) for g in body["groups"]]


def _decide_all(
    api: AsgiClient, body: dict[str, Any], slots: list[dict[str, Any]]
) -> tuple[str, list[dict[str, Any]]]:
    """Create the session and post every slot; its id and the answers (each a 200)."""
    created = api.post("/v1/sessions", json=body)
    assert created.status_code == 201, created.text
    sid = str(created.json()["id"])
    answers = []
    for slot in slots:
        response = api.post(f"/v1/sessions/{sid}/slots", json=slot)
        assert response.status_code == 200, response.text
        answers.append(response.json())
    return sid, answers


def kinematic_fleet_session(**fleet: Any) -> dict[str, Any]:
    body = fleet_session(**fleet)
    body["horizon"]["duration_s"] = 20.0  # 80 m from rest to rest at A = 2.5 m/s^2
    for uav in body["uavs"]:
        uav.update(max_accel_mps2=2.5, max_jerk_mps3=5.0)
    return body


@pytest.mark.parametrize("policy", ["greedy", "receding"])
def test_a_kinematic_fleet_session_over_http(api: AsgiClient, policy: str) -> None:
    from tests.utils.fleet_check import check_fleet_session

    body = kinematic_fleet_session(reassociate=True)
    body["policy"] = policy
    slots = [slot_body(n, shift_m=2.0) for n in range(1, 7)]
    sid, answers = _decide_all(api, body, slots)
    check_fleet_session(body, [_users_sent(body, s) for s in slots], answers)
    assert all("velocity_mps" in u and "trajectory" in u for a in answers for u in a["uavs"])
    # an identical re-send is the stored answer; the restart path reads the stored state
    assert api.post(f"/v1/sessions/{sid}/slots", json=slots[-1]).json() == answers[-1]
    history = api.get(f"/v1/sessions/{sid}").json()
    assert history["status"] == "complete"
    for k, uav in enumerate(history["uavs"]):
        assert uav["velocities_mps"][0] == [0.0, 0.0]
        assert uav["velocities_mps"][1:] == [a["uavs"][k]["velocity_mps"] for a in answers]
        assert uav["trajectories"] == [a["uavs"][k]["trajectory"] for a in answers]
    # propulsion along the trajectories (issue 21): the slot's power is its samples' mean
    assert history["propulsion_power_w"] == [a["propulsion_power_w"] for a in answers]
    still = answers[0]["uavs"][0]["trajectory"]["velocity_mps"][0]
    assert still == [0.0, 0.0]


def test_a_kinematic_fleet_session_resumes_after_a_restart(tmp_path: Path) -> None:
    from tests.utils.fleet_check import check_fleet_session

    body = kinematic_fleet_session()
    slots = [slot_body(n) for n in range(1, 7)]
    settings = make_settings(tmp_path)
    client = AsgiClient(settings, headers=AUTH)
    try:
        sid = client.post("/v1/sessions", json=body).json()["id"]
        answers = [client.post(f"/v1/sessions/{sid}/slots", json=s).json() for s in slots[:3]]
    finally:
        client.close()
    client = AsgiClient(settings, headers=AUTH)
    try:
        for s in slots[3:]:
            response = client.post(f"/v1/sessions/{sid}/slots", json=s)
            assert response.status_code == 200, response.text
            answers.append(response.json())
    finally:
        client.close()
    check_fleet_session(body, [_users_sent(body, s) for s in slots], answers)


def test_an_airspace_fleet_session_keeps_every_uav_clear(api: AsgiClient) -> None:
    from tests.utils.fleet_check import check_fleet_session

    body = kinematic_fleet_session(reassociate=True)
    body["fleet"]["min_separation_m"] = 10.0
    body["airspace"] = {"no_fly": [{"center_m": [0.0, -12.0], "radius_m": 4.0}], "margin_m": 1.0}
    slots = [slot_body(n) for n in range(1, 7)]
    sid, answers = _decide_all(api, body, slots)
    check_fleet_session(body, [_users_sent(body, s) for s in slots], answers)
    assert answers[-1]["airspace_clearance_m"] == min(
        u["airspace_clearance_m"] for u in answers[-1]["uavs"]
    )
    history = api.get(f"/v1/sessions/{sid}").json()
    assert history["airspace"]["no_fly"][0]["radius_m"] == 4.0
    assert len(history["slot_clearance_m"]) == 6
    assert history["airspace_clearance_m"] == min(history["slot_clearance_m"]) >= 1.0 - 1e-9


def test_a_wall_clock_fleet_session_with_kinematics(tmp_path: Path) -> None:
    """Issue 23 with issue 21: the wall scheduler passes each UAV's decided state on."""
    from tests.service.feeds.helpers import wall_session
    from tests.utils.fleet_check import _sampled_pair_least_m, joined_segments_json
    from tests.utils.kinematics_check import check_trajectory

    body = wall_session(slots=4, speedup=8.0)
    body["horizon"]["duration_s"] = 20.0  # 2.5 s of wall time at speedup 8
    fleet = kinematic_fleet_session(k=2, gap_m=40.0)
    body.pop("uav")
    body.update(uavs=fleet["uavs"], fleet=fleet["fleet"])
    history = _wall_fleet(tmp_path, body, timeout_s=60)
    tau = 20.0 / 4
    segments = []
    for spec, uav in zip(body["uavs"], history["uavs"], strict=True):
        assert len(uav["trajectories"]) == 4 and len(uav["velocities_mps"]) == 5
        check_trajectory(
            joined_segments_json(uav["trajectories"]),
            uav["breaking_points_m"],
            uav["velocities_mps"],
            tau,
            spec["max_speed_mps"],
            spec["max_accel_mps2"],
            spec["max_jerk_mps3"],
        )
        assert uav["breaking_points_m"][-1] == spec["end_m"]
        segments.append(uav["trajectories"])
    for a, b in zip(*segments, strict=True):
        gap = _sampled_pair_least_m(
            (a["position_m"], a["velocity_mps"]), (b["position_m"], b["velocity_mps"]), a["dt_s"]
        )
        assert gap >= 20.0 * (1 - 1e-9)
    assert history["min_separation_m"] >= 20.0 * (1 - 1e-9)
