"""Live flight through the service, on a real uvicorn, to the mock autopilot over real MAVLink.

Every failsafe of the issue is one test here: the pilot's override, a lost link,
no decision (waiting, stalled, ``on_stall``), a late decision, abort, DELETE,
two flights for one vehicle, refusal and silence at take-off, and the telemetry
WebSocket.  Each test flies its own mock (speed-up 20) registered in the
running server's fleet under a fresh name.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from mavlink_bridge import MockAutopilot
from mavlink_bridge.flight.limits import VehicleLimits
from service.api.flights import limits_check_for
from service.api.server import ServerThread
from tests.service.conftest import AUTH, TOKEN, paper_request, slot_body
from tests.service.flight_helpers import (
    ORIGIN,
    SPEEDUP,
    Vehicle,
    accepted_targets,
    decide,
    distance_m,
    fleet_mocks,
    flight_body,
    flight_client,
    flight_server,
    flight_session,
    new_session,
    reached,
    telemetry_url,
    wait_flight,
    wait_until,
)


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerThread]:
    yield from flight_server(tmp_path_factory.mktemp("flight"))


@pytest.fixture
def client(server: ServerThread) -> Iterator[httpx.Client]:
    yield from flight_client(server)


@pytest.fixture
def vehicle(server: ServerThread) -> Iterator[Vehicle]:
    """Start a mock and add it to the running server's fleet under a fresh name."""
    yield from fleet_mocks(server)


def _start(client: httpx.Client, sid: str, name: str, **overrides: Any) -> dict[str, Any]:
    response = client.post(f"/v1/sessions/{sid}/flight", json=flight_body(name, **overrides))
    assert response.status_code == 202, response.text
    return dict(response.json())


def _wait_targets(mock: MockAutopilot, count: int) -> None:
    """Wait (bounded) until the mock has flown ``count`` targets; never more than that."""
    wait_until(lambda: len(accepted_targets(mock)) >= count, what=f"{count} targets flown")
    assert len(accepted_targets(mock)) == count


def _ready(client: httpx.Client, sid: str, name: str, **overrides: Any) -> dict[str, Any]:
    started = _start(client, sid, name, **overrides)
    assert started["state"] == "preparing" and started["vehicle"] == name
    return wait_flight(client, sid, {"ready"})


# -- the request and the telemetry socket, before anything flies --------------------
def test_flight_body_is_strict_and_names_the_field(client: httpx.Client, vehicle: Vehicle) -> None:
    name, _ = vehicle()
    sid = new_session(client)
    extra = client.post(f"/v1/sessions/{sid}/flight", json={**flight_body(name), "colour": 1})
    assert extra.status_code == 422 and extra.json()["field"] == "colour"
    bad = client.post(f"/v1/sessions/{sid}/flight", json=flight_body(name, finish="loop"))
    assert bad.status_code == 422 and bad.json()["field"] == "finish"
    assert client.get(f"/v1/sessions/{sid}/flight").status_code == 404  # nothing was started


def test_unknown_vehicle_is_404_and_unknown_session_is_404(client: httpx.Client) -> None:
    sid = new_session(client)
    response = client.post(f"/v1/sessions/{sid}/flight", json=flight_body("nope"))
    assert response.status_code == 404 and "nope" in response.json()["detail"]
    assert client.post("/v1/sessions/none/flight", json=flight_body("nope")).status_code == 404


def test_session_not_at_slot_0_is_409(client: httpx.Client, vehicle: Vehicle) -> None:
    name, _ = vehicle()
    sid = new_session(client)
    decide(client, sid, 1)
    response = client.post(f"/v1/sessions/{sid}/flight", json=flight_body(name))
    assert response.status_code == 409 and "slot 1" in response.json()["detail"]


def test_telemetry_streams_positions_without_a_flight_at_most_10_hz(
    server: ServerThread, vehicle: Vehicle
) -> None:
    name, _ = vehicle(telemetry_hz=50.0)
    with pytest.raises(InvalidStatus) as denied:
        connect(telemetry_url(server.url, name), open_timeout=10)
    assert denied.value.response.status_code == 401
    with connect(telemetry_url(server.url, name, TOKEN), open_timeout=10) as ws:
        start = time.monotonic()
        positions = []
        while time.monotonic() - start < 2.0:
            message = json.loads(ws.recv(timeout=5))
            if message["type"] == "position":
                positions.append(message)
    assert 10 <= len(positions) <= 22  # 50 Hz from the vehicle, thinned to <= 10 Hz
    assert {"lat_deg", "lon_deg", "alt_m"} <= set(positions[0]["position"])
    with connect(telemetry_url(server.url, "nope", TOKEN), open_timeout=10) as ws:
        error = json.loads(ws.recv(timeout=5))
        assert error["status"] == 404


# -- the request -------------------------------------------------------------------
def test_a_vehicle_that_refuses_to_arm_is_409_with_its_own_words(
    client: httpx.Client, vehicle: Vehicle
) -> None:
    # Booted, but refusing to arm while its estimator settles, as ArduCopter SITL does.
    name, _ = vehicle(ekf_settle_s=600.0)
    sid = new_session(client)
    response = client.post(f"/v1/sessions/{sid}/flight", json=flight_body(name))
    assert response.status_code == 409, response.text
    body = response.json()
    assert body["error"] == "vehicle_error" and "Arm:" in body["detail"]
    flight = client.get(f"/v1/sessions/{sid}/flight").json()
    assert flight["state"] == "failed" and "Arm:" in flight["reason"]
    assert client.get(f"/v1/vehicles/{name}").json()["controlled_by"] is None


def test_a_vehicle_that_does_not_answer_is_504(client: httpx.Client, vehicle: Vehicle) -> None:
    name, mock = vehicle()
    mock.go_silent()
    sid = new_session(client)
    response = client.post(f"/v1/sessions/{sid}/flight", json=flight_body(name))
    assert response.status_code == 504, response.text
    assert client.get(f"/v1/vehicles/{name}").json()["controlled_by"] is None


def test_a_flight_started_while_the_vehicle_boots_is_no_override(
    client: httpx.Client, vehicle: Vehicle
) -> None:
    """Issue 19: ArduCopter's end of boot sets STABILIZE again; the flight waits for it."""
    name, mock = vehicle(boot_time_s=1.5)
    sid = new_session(client)
    ready = _ready(client, sid, name)
    assert mock.state()["mode"] == "GUIDED" and mock.state()["armed"]
    events = ready["events"]
    assert any(
        e["type"] == "flight"
        and e["reason"] == "waiting for the vehicle to boot (HEARTBEAT system_status BOOT)"
        for e in events
    )
    assert any(e["type"] == "status" and e.get("text") == "ArduPilot Ready" for e in events)
    assert ready["target_confirmation"]["by"] == "echo"


# -- flying ------------------------------------------------------------------------
def test_every_decided_slot_is_flown_once_andreached(
    client: httpx.Client, server: ServerThread, vehicle: Vehicle
) -> None:
    name, mock = vehicle()
    sid = new_session(client)
    ready = _ready(client, sid, name, stall_slots=200)  # paced below: never stalled
    assert ready["slot"] == 0 and distance_m(ready["position_m"], [-40.0, 0.0]) <= 2.0
    status = client.get(f"/v1/vehicles/{name}").json()
    assert status["controlled_by"] == sid and status["flight"]["state"] == "ready"
    before = len(accepted_targets(mock))
    ws_url = server.url.replace("http://", "ws://") + f"/v1/sessions/{sid}/stream"
    decisions = []
    with connect(ws_url, additional_headers=AUTH, open_timeout=10) as ws:
        for n in range(1, 7):
            if n % 2:
                decisions.append(decide(client, sid, n))
            else:
                ws.send(json.dumps(slot_body(n)))
                decisions.append(json.loads(ws.recv(timeout=15)))
            # The stored decision was sent as the next target before the answer went out
            # (the live view says so at once); the mock reads it off its socket in its own
            # thread, so the vehicle's side is waited for, bounded.
            sent_view = client.get(f"/v1/sessions/{sid}/flight").json()
            assert any(t["slot"] == n and t["sent_at"] for t in sent_view["targets"])
            _wait_targets(mock, before + n)
            flight = wait_flight(client, sid, {"flying", "waiting", "finishing", "done"})
            assert flight["slot"] == n
            # Paced like an operator who waits for each breaking point (the legs take
            # longer than a slot at this speed-up), so that every one can be reached.
            wait_until(lambda n=n: reached(client, sid, n), what=f"slot {n} reached")
    assert decide(client, sid, 3) == decisions[2]  # a re-sent slot is answered, not re-flown
    done = wait_flight(client, sid, {"done"})
    assert len(accepted_targets(mock)) == before + 6
    targets = {t["slot"]: t for t in done["targets"]}
    for n, decision in enumerate(decisions, start=1):
        target = targets[n]
        assert target["target_m"] == decision["breaking_point_m"]
        assert target["sent_at"] and target["scheduled_at"] and target["reached_at"]
        assert target["miss_m"] is not None and target["miss_m"] <= 2.0
        assert isinstance(target["late_s"], float)
    assert done["targets"][-1]["target_m"] == [40.0, 0.0]
    assert client.get(f"/v1/vehicles/{name}").json()["controlled_by"] is None
    metrics = httpx.get(f"{server.url}/metrics").text
    assert f'skycast_flight_targets_sent_total{{vehicle="{name}"}}' in metrics
    assert f'skycast_flight_command_latency_seconds_count{{vehicle="{name}"}} 6.0' in metrics


def test_a_second_flight_for_the_vehicle_is_409_naming_the_holder(
    client: httpx.Client, vehicle: Vehicle
) -> None:
    name, _ = vehicle()
    first, second = new_session(client), new_session(client)
    _start(client, first, name)
    response = client.post(f"/v1/sessions/{second}/flight", json=flight_body(name))
    assert response.status_code == 409
    assert response.json()["session"] == first and first in response.json()["detail"]
    again = client.post(f"/v1/sessions/{first}/flight", json=flight_body(name))
    assert again.status_code == 409
    client.post(f"/v1/sessions/{first}/flight/abort", json={"action": "land"})


def test_pilot_override_stops_every_target_and_the_session_goes_on(
    client: httpx.Client, vehicle: Vehicle
) -> None:
    name, mock = vehicle()
    sid = new_session(client)
    _ready(client, sid, name, stall_slots=200)  # a stall would put it in LOITER itself
    before = len(accepted_targets(mock))
    decide(client, sid, 1)
    _wait_targets(mock, before + 1)  # slot 1 is at the vehicle, then the pilot takes over
    mock.switch_mode("LOITER")
    flight = wait_flight(client, sid, {"overridden"})
    sent = len(mock.targets_received())
    for n in (2, 3):
        decide(client, sid, n)  # still decided and stored
    time.sleep(0.5)
    assert len(mock.targets_received()) == sent  # never fight the pilot
    assert mock.state()["mode"] == "LOITER"
    assert flight["reason"]
    assert client.get(f"/v1/sessions/{sid}").json()["slot"] == 3


def test_link_loss_and_recovery_resend_the_latest_target(
    client: httpx.Client, vehicle: Vehicle
) -> None:
    name, mock = vehicle()
    sid = new_session(client)
    # A slot is 0.25 s here and the link counts as lost after 3 s: no stall meanwhile.
    _ready(client, sid, name, stall_slots=200)
    before = len(accepted_targets(mock))
    decide(client, sid, 1)
    _wait_targets(mock, before + 1)  # flown, then the link drops
    mock.go_silent(4.0)
    wait_flight(client, sid, {"link_lost"}, timeout_s=10)
    decision = decide(client, sid, 2)  # recorded while the link is down
    flight = wait_flight(client, sid, {"flying", "waiting"}, timeout_s=15)
    assert flight["slot"] == 2
    last = accepted_targets(mock)[-1]
    assert (last["lat_e7"], last["lon_e7"]) != (0, 0)
    wait_until(lambda: mock.state()["mode"] == "GUIDED", what="GUIDED after recovery")
    targets = {t["slot"]: t for t in flight["targets"]}
    assert targets[2]["target_m"] == decision["breaking_point_m"]


def test_no_decision_waits_then_stalls_and_runs_on_stall(
    client: httpx.Client, vehicle: Vehicle
) -> None:
    name, mock = vehicle()
    sid = new_session(client)
    _ready(client, sid, name, on_stall="land", stall_slots=2)
    decide(client, sid, 1)
    wait_flight(client, sid, {"waiting"}, timeout_s=10)
    stalled = wait_flight(client, sid, {"stalled"}, timeout_s=10)
    assert stalled["reason"]
    wait_until(lambda: mock.state()["mode"] == "LAND", what="LAND on stall")


def test_a_late_decision_after_waiting_is_flown_with_its_lateness(
    client: httpx.Client, server: ServerThread, vehicle: Vehicle
) -> None:
    name, mock = vehicle()
    sid = new_session(client)
    _ready(client, sid, name, stall_slots=200)  # slots are 0.25 s: no stall on a busy machine
    decide(client, sid, 1)
    wait_flight(client, sid, {"waiting"}, timeout_s=10)
    sent = len(accepted_targets(mock))
    decide(client, sid, 2)
    _wait_targets(mock, sent + 1)
    wait_until(
        lambda: client.get(f"/v1/sessions/{sid}/flight").json()["targets"][-1]["reached_at"],
        what="slot 2 reached",
    )
    flight = client.get(f"/v1/sessions/{sid}/flight").json()
    late = {t["slot"]: t for t in flight["targets"]}[2]
    assert late["late_s"] > 0  # decided after its deadline, so reached after its schedule
    # The late counter counts the targets reached more than 0.15 of a (0.25 s) slot late.
    tolerance_s = 0.15 * 5.0 / SPEEDUP
    expected = sum(
        1 for t in flight["targets"] if t["late_s"] is not None and t["late_s"] > tolerance_s
    )
    metrics = httpx.get(f"{server.url}/metrics").text
    line = f'skycast_flight_targets_late_total{{vehicle="{name}"}} {float(expected)}'
    assert expected >= 1 and line in metrics


def test_abort_hands_the_vehicle_back_and_frees_it(client: httpx.Client, vehicle: Vehicle) -> None:
    name, mock = vehicle()
    sid = new_session(client)
    _ready(client, sid, name)
    decide(client, sid, 1)
    response = client.post(f"/v1/sessions/{sid}/flight/abort", json={"action": "rtl"})
    assert response.status_code == 200, response.text
    assert response.json()["state"] == "aborted"
    wait_until(lambda: mock.state()["mode"] == "RTL", what="RTL")
    # The claim is released in the transaction that stores the final state, which the
    # flight's own thread writes just after the abort answer: a bounded wait, not a sleep.
    wait_until(
        lambda: client.get(f"/v1/vehicles/{name}").json()["controlled_by"] is None,
        what="claim released",
    )
    assert client.post(f"/v1/sessions/{sid}/flight/abort", json={}).status_code == 409
    bad = client.post(f"/v1/sessions/{sid}/flight/abort", json={"action": "loop"})
    assert bad.status_code == 422 and bad.json()["field"] == "action"


def test_delete_of_a_flying_session_holds_first(client: httpx.Client, vehicle: Vehicle) -> None:
    name, mock = vehicle()
    sid = new_session(client)
    _ready(client, sid, name)
    decide(client, sid, 1)
    assert client.delete(f"/v1/sessions/{sid}").status_code == 200
    wait_until(lambda: mock.state()["mode"] == "LOITER", what="hold (LOITER)")
    assert client.get(f"/v1/vehicles/{name}").json()["controlled_by"] is None
    assert client.get(f"/v1/sessions/{sid}/flight").status_code == 404


# -- telemetry ---------------------------------------------------------------------
def test_telemetry_carries_flight_target_and_reached_messages(
    client: httpx.Client, server: ServerThread, vehicle: Vehicle
) -> None:
    name, _ = vehicle()
    sid = new_session(client)
    with connect(telemetry_url(server.url, name), additional_headers=AUTH, open_timeout=10) as ws:
        _ready(client, sid, name)
        decide(client, sid, 1)
        seen: dict[str, list[dict[str, Any]]] = {}
        end = time.monotonic() + 20
        while time.monotonic() < end and not (
            any(m.get("slot") == 1 for m in seen.get("reached", []))
        ):
            message = json.loads(ws.recv(timeout=5))
            seen.setdefault(message["type"], []).append(message)
    assert {"position", "flight", "target", "reached"} <= set(seen)
    assert any(m["state"] == "ready" for m in seen["flight"])
    assert any(m.get("slot") == 1 for m in seen["target"])
    assert all("position_m" in m for m in seen["position"][-3:])  # the flight's frame
    client.post(f"/v1/sessions/{sid}/flight/abort", json={"action": "hold"})


def test_mission_upload_and_start_are_409_while_a_live_flight_controls_the_vehicle(
    client: httpx.Client, vehicle: Vehicle
) -> None:
    name, _ = vehicle()
    sid = new_session(client)
    _ready(client, sid, name)
    plan = client.post("/v1/plans", json=paper_request())
    assert plan.status_code == 201, plan.text
    upload = client.post(
        f"/v1/vehicles/{name}/mission", json={"plan_id": plan.json()["id"], "origin": ORIGIN}
    )
    assert upload.status_code == 409 and upload.json()["session"] == sid
    start = client.post(f"/v1/vehicles/{name}/start")
    assert start.status_code == 409 and sid in start.json()["detail"]
    client.post(f"/v1/sessions/{sid}/flight/abort", json={"action": "land"})


# -- the vehicle's limits, read before take-off ------------------------------------
def test_the_vehicle_limits_are_read_before_take_off_in_the_view(
    client: httpx.Client, vehicle: Vehicle
) -> None:
    name, _ = vehicle(param_names="4.7", wpnav_speed_mps=8.0)
    sid = new_session(client)
    started = _start(client, sid, name)
    limits = started["vehicle_limits"]
    assert limits["max_speed_mps"] == 8.0 and limits["max_accel_mps2"] == 2.5
    assert limits["max_jerk_mps3"] == 5.0 and limits["max_angle_deg"] == 45.0
    assert limits["parameters"]["WP_SPD"] == 8.0 and limits["parameters"]["GUID_OPTIONS"] == 0
    client.post(f"/v1/sessions/{sid}/flight/abort", json={"action": "hold"})


@pytest.mark.parametrize(
    ("options", "said"),
    [
        ({"wpnav_speed_mps": 4.0}, "uav.max_speed_mps 5 exceeds the vehicle's speed limit 4 m/s"),
        ({"guid_options": 64}, "GUID_OPTIONS 64 (bit 6"),
    ],
)
def test_a_plan_beyond_the_vehicle_limits_is_409_before_arming(
    client: httpx.Client, vehicle: Vehicle, options: dict[str, Any], said: str
) -> None:
    name, mock = vehicle(**options)
    sid = new_session(client)  # 5 m/s
    response = client.post(f"/v1/sessions/{sid}/flight", json=flight_body(name))
    assert response.status_code == 409, response.text
    assert response.json()["error"] == "vehicle_error" and said in response.json()["detail"]
    flight = client.get(f"/v1/sessions/{sid}/flight").json()
    assert flight["state"] == "failed" and said in flight["reason"]
    assert flight["vehicle_limits"]["parameters"]
    assert not mock.state()["armed"]  # refused before arming
    assert client.get(f"/v1/vehicles/{name}").json()["controlled_by"] is None


def test_a_plan_accelerating_beyond_the_vehicle_is_409(
    client: httpx.Client, vehicle: Vehicle
) -> None:
    name, mock = vehicle(acceleration_mps2=1.5)
    body = flight_session()
    body["uav"]["max_accel_mps2"] = 2.0  # another session adds the field to the request
    response = client.post("/v1/sessions", json=body, headers=AUTH)
    if response.status_code == 422 and "max_accel_mps2" in response.text:
        pytest.skip("uav.max_accel_mps2 is not a request field on this branch yet")
    assert response.status_code == 201, response.text
    sid = response.json()["id"]
    response = client.post(f"/v1/sessions/{sid}/flight", json=flight_body(name))
    assert response.status_code == 409, response.text
    assert "uav.max_accel_mps2 2 exceeds the vehicle's acceleration limit 1.5" in response.text
    assert not mock.state()["armed"]


def test_a_vehicle_answering_no_limit_is_flown_with_the_limits_null(
    client: httpx.Client, vehicle: Vehicle
) -> None:
    name, _ = vehicle(param_names="none")
    sid = new_session(client)
    started = _start(client, sid, name)
    assert started["vehicle_limits"] == {
        "max_speed_mps": None,
        "max_accel_mps2": None,
        "max_jerk_mps3": None,
        "max_angle_deg": None,
        "parameters": {},
    }
    texts = [e.get("text", "") for e in started["events"] if e["type"] == "status"]
    assert any(t.startswith("vehicle limits unknown") for t in texts)
    wait_flight(client, sid, {"ready"})
    client.post(f"/v1/sessions/{sid}/flight/abort", json={"action": "hold"})


def test_limits_check_for_reads_the_acceleration_only_when_the_request_has_it() -> None:
    limits = VehicleLimits(max_speed_mps=10.0, max_accel_mps2=2.5)
    with_accel = {"uav": {"max_speed_mps": 5.0, "max_accel_mps2": 3.0}}
    assert "max_accel_mps2 3 exceeds" in str(limits_check_for(with_accel)(limits))
    assert limits_check_for({"uav": {"max_speed_mps": 5.0}})(limits) is None
    too_fast = {"uav": {"max_speed_mps": 12}}
    assert "max_speed_mps 12 exceeds" in str(limits_check_for(too_fast)(limits))
