"""Issue 21 through the service: the flown rate of a session flight on the mock.

A 6-slot session is flown live, without kinematics (position guidance) and
with them (trajectory guidance, the default then); every target row
of ``GET .../flight`` and every telemetry ``reached`` message carries the
slot's planned, path and flown rates and its tracking error, and the view has
the totals.  ``guidance: trajectory`` without kinematics is a 422.
"""

from __future__ import annotations

import itertools
import json
import math
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from websockets.sync.client import connect

from service.api.server import ServerThread
from tests.service.conftest import AUTH, paper_request
from tests.service.flight_helpers import (
    Vehicle,
    decide,
    fleet_mocks,
    flight_body,
    flight_client,
    flight_server,
    flight_session,
    new_session,
    telemetry_url,
    wait_flight,
)

SLOT_KEYS = {"planned_rate_bps_hz", "path_rate_bps_hz", "flown_rate_bps_hz", "tracking_error_m"}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerThread]:
    yield from flight_server(tmp_path_factory.mktemp("flown"))


@pytest.fixture
def client(server: ServerThread) -> Iterator[httpx.Client]:
    yield from flight_client(server)


@pytest.fixture
def vehicle(server: ServerThread) -> Iterator[Vehicle]:
    yield from fleet_mocks(server)


def test_trajectory_guidance_without_kinematics_is_422(
    client: httpx.Client, vehicle: Vehicle
) -> None:
    name, _ = vehicle()
    sid = new_session(client)
    response = client.post(
        f"/v1/sessions/{sid}/flight", json=flight_body(name, guidance="trajectory")
    )
    assert response.status_code == 422, response.text
    assert response.json()["field"] == "guidance"
    response = client.post(f"/v1/sessions/{sid}/flight", json=flight_body(name, setpoint_rate_hz=1))
    assert response.status_code == 422, response.text


def test_session_flight_reports_planned_path_and_flown_rate_per_slot_and_in_total(
    client: httpx.Client, server: ServerThread, vehicle: Vehicle
) -> None:
    name, _ = vehicle(speedup=10.0)
    sid = new_session(client)
    body = flight_body(name, speedup=10.0, stall_slots=50)
    with connect(telemetry_url(server.url, name), additional_headers=AUTH, open_timeout=10) as ws:
        response = client.post(f"/v1/sessions/{sid}/flight", json=body)
        assert response.status_code == 202, response.text
        ready = wait_flight(client, sid, {"ready"})
        assert ready["flown_rate_bps_hz"] is None  # nothing flown yet
        decisions = []
        t1 = time.time()
        for n in range(1, 7):  # on the session's schedule: slot n at t1 + (n-1) tau
            time.sleep(max(t1 + (n - 1) * 0.5 - time.time(), 0.0))
            decisions.append(decide(client, sid, n))
        done = wait_flight(client, sid, {"done"}, timeout_s=30.0)
        reached_messages: list[dict[str, Any]] = []
        end = time.monotonic() + 5
        while time.monotonic() < end and len(reached_messages) < 6:
            message = json.loads(ws.recv(timeout=5))
            if message["type"] == "reached" and message.get("slot", 0) > 0:
                reached_messages.append(message)
    time.sleep(0.6)  # a slot reached early is complete half a slot later
    view = client.get(f"/v1/sessions/{sid}/flight").json()
    rows = {t["slot"]: t for t in view["targets"]}
    assert sorted(rows) == [1, 2, 3, 4, 5, 6], done
    for n, decision in enumerate(decisions, start=1):
        row = rows[n]
        assert set(row) >= SLOT_KEYS, row
        assert row["planned_rate_bps_hz"] == pytest.approx(decision["slot_rate_bps_hz"])
        assert math.isfinite(row["path_rate_bps_hz"]) and row["path_rate_bps_hz"] > 0
        assert math.isfinite(row["flown_rate_bps_hz"]) and row["flown_rate_bps_hz"] > 0
        error = row["tracking_error_m"]
        assert 0 <= error["rms"] <= error["max"]
    complete = [rows[n] for n in rows if rows[n]["complete"]]
    assert len(complete) >= 5
    assert view["planned_rate_bps_hz"] == pytest.approx(
        sum(r["planned_rate_bps_hz"] for r in complete)
    )
    assert view["flown_rate_bps_hz"] == pytest.approx(sum(r["flown_rate_bps_hz"] for r in complete))
    assert view["tracking_error_m"]["max"] == pytest.approx(
        max(r["tracking_error_m"]["max"] for r in complete)
    )
    assert reached_messages, "telemetry reached messages"
    for message in reached_messages:
        assert set(message) >= SLOT_KEYS, message
    with_figures = [m for m in reached_messages if m["flown_rate_bps_hz"] is not None]
    assert with_figures
    for message in with_figures:
        assert message["planned_rate_bps_hz"] == pytest.approx(
            decisions[message["slot"] - 1]["slot_rate_bps_hz"]
        )


def test_kinematic_session_is_flown_as_a_trajectory_stream_by_default(
    client: httpx.Client, vehicle: Vehicle
) -> None:
    name, mock = vehicle(speedup=10.0)
    body = flight_session(6)
    body["horizon"]["duration_s"] = 30.0
    body["uav"].update({"max_accel_mps2": 2.5, "max_jerk_mps3": 5.0})
    created = client.post("/v1/sessions", json=body)
    assert created.status_code == 201, created.text
    sid = created.json()["id"]
    response = client.post(
        f"/v1/sessions/{sid}/flight", json=flight_body(name, speedup=10.0, stall_slots=50)
    )
    assert response.status_code == 202, response.text
    wait_flight(client, sid, {"ready"})
    time.sleep(0.3)
    t1 = time.time()
    decisions = []
    for n in range(1, 7):
        time.sleep(max(t1 + (n - 1) * 0.5 - time.time(), 0.0))
        decisions.append(decide(client, sid, n))
        assert "trajectory" in decisions[-1]
    wait_flight(client, sid, {"done"}, timeout_s=30.0)
    time.sleep(0.6)
    view = client.get(f"/v1/sessions/{sid}/flight").json()
    assert view["guidance"] == "trajectory" and view["setpoints_sent"] > 100
    streamed = [t for t in mock.targets_received() if t.get("type_mask") == 3072]
    assert len(streamed) >= 100 and all(t["frame"] == 6 for t in streamed)
    rows = {t["slot"]: t for t in view["targets"]}
    assert all(rows[n]["reached_at"] for n in range(1, 7)), view["targets"]
    assert view["tracking_error_m"]["rms"] < 3.0
    assert view["flown_rate_bps_hz"] == pytest.approx(view["path_rate_bps_hz"], rel=0.05)


@pytest.mark.parametrize("kinematics", [False, True])
def test_an_offline_plan_is_flown_on_its_schedule_through_the_session_machinery(
    client: httpx.Client, vehicle: Vehicle, kinematics: bool
) -> None:
    name, mock = vehicle(speedup=10.0)
    request = paper_request()
    request["horizon"]["duration_s"] = 30.0  # 6 slots of 5 s: legs a multicopter can fly
    if kinematics:
        request["uav"].update({"max_accel_mps2": 2.5, "max_jerk_mps3": 5.0})
    created = client.post("/v1/plans", json=request)
    assert created.status_code == 201, created.text
    plan = created.json()
    pid = plan["id"]
    assert client.get(f"/v1/plans/{pid}/flight").status_code == 404  # not flown yet
    response = client.post(
        f"/v1/plans/{pid}/flight", json=flight_body(name, speedup=10.0, stall_slots=50)
    )
    assert response.status_code == 202, response.text
    started = response.json()
    assert started["plan"] == pid and started["state"] == "preparing"
    again = client.post(f"/v1/plans/{pid}/flight", json=flight_body(name, speedup=10.0))
    assert again.status_code == 409, again.text
    end = time.monotonic() + 40
    view = started
    while time.monotonic() < end and view["state"] != "done":
        view = client.get(f"/v1/plans/{pid}/flight").json()
        time.sleep(0.1)
    assert view["state"] == "done", view
    time.sleep(0.6)
    view = client.get(f"/v1/plans/{pid}/flight").json()
    if kinematics:
        assert view["guidance"] == "trajectory"
    rows = {t["slot"]: t for t in view["targets"]}
    assert sorted(rows) == [1, 2, 3, 4, 5, 6]
    for n in range(1, 7):
        assert rows[n]["target_m"] == plan["breaking_points_m"][n]
        assert rows[n]["planned_rate_bps_hz"] == pytest.approx(sum(plan["rates_bps_hz"][n - 1]))
        # Position guidance stops at each target: legs of up to V tau are not all reached.
        assert rows[n]["reached_at"] is not None or not kinematics
    # On the plan's schedule: slot n was sent half a second (tau / speedup) after slot n-1.
    sent = [rows[n]["sent_at"] for n in range(1, 7)]
    gaps = [(_iso(b) - _iso(a)) for a, b in itertools.pairwise(sent)]
    assert all(0.4 <= g <= 0.8 for g in gaps), gaps
    assert view["flown_rate_bps_hz"] is not None
    if kinematics:
        assert view["setpoints_sent"] > 100
        assert any(t.get("type_mask") == 3072 for t in mock.targets_received())
    session = client.get(f"/v1/sessions/{view['session']}/flight").json()
    assert session["id"] == view["id"]


def _iso(text: str) -> float:
    from datetime import datetime

    return datetime.fromisoformat(text.replace("Z", "+00:00")).timestamp()
