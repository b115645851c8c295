"""Issue 25 through the service: a fleet plan flown live on three mocks, on a real uvicorn.

The plans are stored fleet results in the CONTRACTS shape (``uavs`` in the request and the
result), three UAVs on parallel lanes 40 m apart; each mock's home is its UAV's q[0], so
that take-off needs no hop and the mocks' own positions can be checked for separation for
the whole flight.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import re
import threading
import time
from collections.abc import Iterator
from functools import partial
from typing import Any

import httpx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from websockets.sync.client import connect

from mavlink_bridge import MockAutopilot
from planner import OnlineConfig
from service.api.fleet_flights import shared_rates
from service.api.flown import SlotPlan
from service.api.plan_flights import session_config
from service.api.server import ServerThread
from tests.service.conftest import TOKEN, slot_body
from tests.service.fleet_helpers import (
    LANE_M,
    NAMES,
    SEPARATION_M,
    fleet_plan_parts,
    fleet_request,
    homes,
    lanes,
)
from tests.service.flight_helpers import (
    fleet_mock,
    flight_body,
    flight_client,
    flight_server,
    new_session,
    wait_state,
    wait_until,
)
from tests.utils.fleet_check import slot_rates
from tests.utils.reference import db, slot_users


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerThread]:
    yield from flight_server(tmp_path_factory.mktemp("fleet"))


@pytest.fixture
def client(server: ServerThread) -> Iterator[httpx.Client]:
    yield from flight_client(server)


def fleet_plan(server: ServerThread, points: dict[str, list[list[float]]]) -> str:
    """Store a fleet plan (request and result in the CONTRACTS shape) with these paths."""
    request, result = fleet_plan_parts(points)
    return server.app.state.skycast.repo.create_plan("global", request, result).id


@contextlib.contextmanager
def mocks_at(server: ServerThread, points: dict[str, list[list[float]]], **options: Any
             ) -> Iterator[dict[str, tuple[str, MockAutopilot]]]:  # fmt: skip
    """One mock per UAV, its home at the UAV's q[0], system ids 1..3; stopped after."""
    made: dict[str, tuple[str, MockAutopilot]] = {}
    try:
        for index, (uav, home) in enumerate(homes(points).items(), start=1):
            made[uav] = fleet_mock(server, home=home, system_id=index, **options)
        yield made
    finally:
        for _, mock in made.values():
            mock.stop()


@pytest.fixture
def three(server: ServerThread) -> Iterator[dict[str, tuple[str, MockAutopilot]]]:
    with mocks_at(server, lanes(3)) as made:
        yield made


def fleet_body(vehicles: dict[str, str], **overrides: Any) -> dict[str, Any]:
    # A stall only where a test asks for one: at the tests' speed-up a slot is 0.25 s, and a
    # loaded machine can leave the coordinator's release of a slot later than 3 of them.
    overrides.setdefault("stall_slots", 200)
    body = flight_body("x", **overrides)
    del body["vehicle"]
    body["vehicles"] = vehicles
    return body


class Sampler:
    """The mocks' own positions, all three read at one instant, many times a second."""

    def __init__(self, mocks: dict[str, tuple[str, MockAutopilot]],
                 starts: dict[str, list[float]]) -> None:  # fmt: skip
        self.mocks, self.starts = mocks, starts
        self.least_m = math.inf
        self.samples = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            here = {}
            for uav, (_, mock) in self.mocks.items():
                east, north = mock.state()["enu_m"][:2]
                here[uav] = (self.starts[uav][0] + east, self.starts[uav][1] + north)
            for a, b in itertools.combinations(here.values(), 2):
                self.least_m = min(self.least_m, math.dist(a, b))
            self.samples += 1
            time.sleep(0.005)

    def __enter__(self) -> Sampler:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def wait_fleet(
    client: httpx.Client, pid: str, states: set[str], timeout_s: float = 40.0
) -> dict[str, Any]:
    return wait_state(client, f"/v1/plans/{pid}/flight", states, timeout_s)


def at(mock: MockAutopilot, start: list[float], point: list[float]) -> bool:
    """The mock (its home at ``start``) is within 3 m of ``point``."""
    east, north = mock.state()["enu_m"][:2]
    return math.dist((start[0] + east, start[1] + north), point) < 3.0


def in_mode(mock: MockAutopilot, mode: str) -> bool:
    return bool(mock.state()["mode"] == mode)


def fleet_telemetry(server: ServerThread, pid: str, limit: int = 400) -> dict[str, Any]:
    """``WS /v1/plans/{id}/flight/telemetry``: its first message and a position per UAV."""
    url = server.url.replace("http://", "ws://") + f"/v1/plans/{pid}/flight/telemetry"
    seen: dict[str, Any] = {"positions": {}}
    with connect(f"{url}?token={TOKEN}") as ws:
        seen["fleet"] = json.loads(ws.recv(timeout=10))
        assert seen["fleet"]["type"] == "fleet"
        for _ in range(limit):
            message = json.loads(ws.recv(timeout=10))
            assert message["uav"] in NAMES and message["vehicle"]
            if message["type"] == "position" and message.get("position_m"):
                seen["positions"][message["uav"]] = message["position_m"]
            if len(seen["positions"]) == len(NAMES):
                break
    return seen


def claims_released(server: ServerThread, vehicles: list[str]) -> bool:
    flights = server.app.state.skycast.repo.flights
    return all(flights.claim(v) is None for v in vehicles)


def test_three_vehicles_fly_a_fleet_plan_separated_and_release_their_claims(
    client: httpx.Client, server: ServerThread
) -> None:
    """The headline: a fleet plan solved by the service (``global``), flown on three mocks."""
    created = client.post("/v1/plans", json=fleet_request())
    assert created.status_code == 201, created.text
    plan = created.json()
    pid = plan["id"]
    points = {u["name"]: u["breaking_points_m"] for u in plan["uavs"]}
    assert plan["min_separation_m"] >= SEPARATION_M
    with (
        mocks_at(server, points) as three,
        Sampler(three, {u: p[0] for u, p in points.items()}) as sampler,
    ):
        vehicles = {uav: name for uav, (name, _) in three.items()}
        response = client.post(f"/v1/plans/{pid}/flight", json=fleet_body(vehicles))
        assert response.status_code == 202, response.text
        started = response.json()
        assert started["fleet"] is True and started["plan"] == pid
        assert sorted(started["flights"]) == sorted(NAMES)
        assert {u: f["vehicle"] for u, f in started["flights"].items()} == vehicles
        again = client.post(f"/v1/plans/{pid}/flight", json=fleet_body(vehicles))
        assert again.status_code == 409, again.text
        seen = fleet_telemetry(server, pid)
        assert seen["fleet"]["id"] == started["id"]
        assert {u: f["vehicle"] for u, f in seen["fleet"]["flights"].items()} == vehicles
        assert set(seen["positions"]) == set(NAMES)  # every vehicle, in the flight's frame
        view = wait_fleet(client, pid, {"done", "holding", "failed"})
        for uav, (_, mock) in three.items():  # each at its own end point
            wait_until(partial(at, mock, points[uav][0], points[uav][-1]), what=f"{uav} at end")
    assert view["state"] == "done", view
    assert view["reason"] is None and view["released_slot"] == 3
    assert view["min_segment_distance_m"] == pytest.approx(plan["min_separation_m"], abs=1e-6)
    for uav, flight in view["flights"].items():
        assert flight["uav"] == uav and flight["fleet_flight"] == view["id"]
        rows = {t["slot"]: t for t in flight["targets"]}
        assert sorted(rows) == [1, 2, 3]
        assert [rows[n]["target_m"] for n in (1, 2, 3)] == points[uav][1:]
    assert sampler.samples > 10 and sampler.least_m >= SEPARATION_M, sampler.least_m
    assert view["min_flown_distance_m"] >= SEPARATION_M  # the telemetry check's least
    # Issue 21's flown figures per vehicle (orthogonal bands: each its own) and in total.
    final = client.get(f"/v1/plans/{pid}/flight").json()
    for key in ("planned_rate_bps_hz", "path_rate_bps_hz", "flown_rate_bps_hz"):
        per_vehicle = [f[key] for f in final["flights"].values()]
        if None not in per_vehicle:
            assert final[key] == pytest.approx(sum(per_vehicle))
        else:
            assert final[key] is None
    # What another replica answers: the member rows, linked by the fleet flight's id.
    stored = server.app.state.skycast.flights.plans._stored_view(pid)
    assert stored["id"] == view["id"] and stored["fleet"] is True
    assert {u: f["id"] for u, f in stored["flights"].items()} == {
        u: f["id"] for u, f in view["flights"].items()
    }
    wait_until(lambda: claims_released(server, list(vehicles.values())), what="claims released")


def test_a_vehicle_held_by_another_flight_is_409_and_nothing_is_claimed_or_armed(
    client: httpx.Client, server: ServerThread, three: dict[str, tuple[str, MockAutopilot]]
) -> None:
    pid = fleet_plan(server, lanes(3))
    vehicles = {uav: name for uav, (name, _) in three.items()}
    other = new_session(client)
    held = client.post(f"/v1/sessions/{other}/flight", json=flight_body(vehicles["uav2"]))
    assert held.status_code == 202, held.text
    response = client.post(f"/v1/plans/{pid}/flight", json=fleet_body(vehicles))
    assert response.status_code == 409, response.text
    assert response.json()["vehicle"] == vehicles["uav2"]
    assert response.json()["session"] == other
    flights = server.app.state.skycast.repo.flights
    for uav in ("uav1", "uav3"):
        assert flights.claim(vehicles[uav]) is None
        assert three[uav][1].state()["armed"] is False
    assert client.get(f"/v1/plans/{pid}/flight").status_code == 404
    client.post(f"/v1/sessions/{other}/flight/abort", json={"action": "land"})


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"vehicle": "v"}, "vehicle"),
        ({}, "vehicles"),
        ({"vehicles": {"uav1": "a", "uav2": "b"}}, "vehicles"),
        ({"vehicles": {"uav1": "a", "uav2": "b", "uav3": "c", "uav4": "d"}}, "vehicles"),
        ({"vehicles": {"uav1": "a", "uav2": "b", "uav3": "a"}}, "vehicles.uav3"),
    ],
)
def test_vehicles_rules_are_422_naming_the_field(
    client: httpx.Client, server: ServerThread, body: dict[str, Any], field: str
) -> None:
    pid = fleet_plan(server, lanes(3))
    flight = {**flight_body("x"), **body}
    if "vehicle" not in body:
        del flight["vehicle"]
    response = client.post(f"/v1/plans/{pid}/flight", json=flight)
    assert response.status_code == 422, response.text
    assert response.json()["field"] == field


def test_vehicles_on_a_single_uav_session_is_422(client: httpx.Client) -> None:
    sid = new_session(client)
    response = client.post(f"/v1/sessions/{sid}/flight", json=fleet_body({"uav1": "a"}))
    assert response.status_code == 422 and response.json()["field"] == "vehicles"


def test_crossing_paths_hold_every_vehicle_before_the_slot_is_sent(
    client: httpx.Client, server: ServerThread
) -> None:
    points = lanes(3)
    # Slot 2: uav1 and uav2 swap lanes (their chords cross); every other leg is fine.
    points["uav1"][2], points["uav2"][2] = [30.0, LANE_M], [30.0, 0.0]
    points["uav1"][3], points["uav2"][3] = [45.0, LANE_M], [45.0, 0.0]
    with mocks_at(server, points) as made:
        vehicles = {uav: name for uav, (name, _) in made.items()}
        pid = fleet_plan(server, points)
        response = client.post(f"/v1/plans/{pid}/flight", json=fleet_body(vehicles))
        assert response.status_code == 202, response.text
        view = wait_fleet(client, pid, {"holding", "done", "failed"})
        assert view["state"] == "holding", view
        assert "uav1 and uav2" in view["reason"] and "slot 2" in view["reason"]
        assert view["released_slot"] == 1
        wait_until(lambda: all(f["state"] == "aborted" for f in
                               client.get(f"/v1/plans/{pid}/flight").json()["flights"].values()),
                   what="every vehicle held")  # fmt: skip
        view = client.get(f"/v1/plans/{pid}/flight").json()
        for flight in view["flights"].values():
            assert [t["slot"] for t in flight["targets"]] == [1]  # slot 2 never sent
            assert "fleet hold" in flight["reason"]
        for _, mock in made.values():
            wait_until(partial(in_mode, mock, "LOITER"), what="LOITER")
        wait_until(lambda: claims_released(server, list(vehicles.values())), what="released")


@pytest.mark.parametrize("failsafe", ["override", "link_lost"])
def test_a_failsafe_on_one_vehicle_holds_the_others_where_they_are(
    client: httpx.Client, server: ServerThread, failsafe: str
) -> None:
    points = lanes(8, step_m=5.0)
    with mocks_at(server, points) as made:
        vehicles = {uav: name for uav, (name, _) in made.items()}
        pid = fleet_plan(server, points)
        body = fleet_body(vehicles, speedup=5.0, stall_slots=200)
        response = client.post(f"/v1/plans/{pid}/flight", json=body)
        assert response.status_code == 202, response.text
        wait_until(
            lambda: all(f["slot"] >= 1 for f in
                        client.get(f"/v1/plans/{pid}/flight").json()["flights"].values()),
            what="slot 1 flown",
        )  # fmt: skip
        culprit = made["uav2"][1]
        if failsafe == "override":
            culprit.switch_mode("LOITER")
        else:
            culprit.go_silent(5.0)
        expected = "overridden" if failsafe == "override" else "link_lost"
        # The fleet's state is the worst of its members': the culprit's, else holding.
        wait_fleet(client, pid, {"holding", expected, "done"}, timeout_s=20)
        # The member's state shows first; the coordinator acts on it a moment later.
        wait_until(
            lambda: client.get(f"/v1/plans/{pid}/flight").json()["coordinator"] == "holding",
            what="the coordinator holding",
        )
        view = client.get(f"/v1/plans/{pid}/flight").json()
        assert view["state"] in ("holding", expected), view
        assert view["reason"].startswith(f"uav2 {expected}"), view["reason"]
        for uav in ("uav1", "uav3"):
            mock = made[uav][1]
            wait_until(partial(in_mode, mock, "LOITER"), what=f"{uav} LOITER")
            flight = client.get(f"/v1/plans/{pid}/flight").json()["flights"][uav]
            assert flight["state"] == "aborted" and "uav2" in flight["reason"]
            assert max(t["slot"] for t in flight["targets"]) < 8  # held before the end
        if failsafe == "link_lost":
            culprit.resume()
        client.post(f"/v1/plans/{pid}/flight/abort", json={"action": "hold"})
        wait_until(lambda: claims_released(server, list(vehicles.values())), timeout_s=30,
                   what="released")  # fmt: skip


def fleet_session(client: httpx.Client) -> tuple[str, dict[str, list[float]]]:
    """A fleet session (``uavs`` + ``fleet``) on fleet_request's lanes: its id and starts."""
    request = fleet_request()
    body = {k: request[k] for k in ("uavs", "fleet", "horizon", "channel")}
    body["groups"] = [
        {"name": g["name"], "min_rate_bps_hz": g["min_rate_bps_hz"]} for g in request["groups"]
    ]
    created = client.post("/v1/sessions", json=body)
    assert created.status_code == 201, created.text
    return created.json()["id"], {u["name"]: u["position_m"] for u in created.json()["uavs"]}


def test_a_fleet_session_is_flown_slot_by_slot_through_the_coordinator(
    client: httpx.Client, server: ServerThread
) -> None:
    """``POST /v1/sessions/{id}/flight`` of a fleet session: each slot answer's UAV parts."""
    sid, starts = fleet_session(client)
    with mocks_at(server, {u: [p] for u, p in starts.items()}) as made:
        vehicles = {uav: name for uav, (name, _) in made.items()}
        single = client.post(f"/v1/sessions/{sid}/flight", json=flight_body("x"))
        assert single.status_code == 422 and single.json()["field"] == "vehicle"
        # stall_slots=200: a fleet decision may take longer than a 0.25 s slot when loaded.
        body = fleet_body(vehicles, stall_slots=200)
        response = client.post(f"/v1/sessions/{sid}/flight", json=body)
        assert response.status_code == 202, response.text
        assert response.json()["fleet"] is True and response.json()["session"] == sid
        answers = []
        for n in (1, 2, 3):
            answer = client.post(f"/v1/sessions/{sid}/slots", json=slot_body(n))
            assert answer.status_code == 200, answer.text
            answers.append(answer.json())
        view = wait_state(client, f"/v1/sessions/{sid}/flight", {"done", "holding"}, 40)
        assert view["state"] == "done", view
        for uav, flight in view["flights"].items():
            rows = [t["target_m"] for t in flight["targets"] if t["slot"] >= 1]
            planned = [next(u["breaking_point_m"] for u in a["uavs"] if u["name"] == uav)
                       for a in answers]  # fmt: skip
            assert rows == planned
        wait_until(lambda: claims_released(server, list(vehicles.values())), what="released")


def test_a_stall_holds_the_fleet_where_it_is(client: httpx.Client, server: ServerThread) -> None:
    """No decision after slot 1: the first member to stall holds the others (LOITER)."""
    sid, starts = fleet_session(client)
    with mocks_at(server, {u: [p] for u, p in starts.items()}) as made:
        vehicles = {uav: name for uav, (name, _) in made.items()}
        body = fleet_body(vehicles, stall_slots=2, on_stall="hold")
        response = client.post(f"/v1/sessions/{sid}/flight", json=body)
        assert response.status_code == 202, response.text
        assert client.post(f"/v1/sessions/{sid}/slots", json=slot_body(1)).status_code == 200
        path = f"/v1/sessions/{sid}/flight"
        view = wait_state(client, path, {"stalled", "holding", "done"}, 40)
        assert view["state"] in ("stalled", "holding"), view
        wait_until(lambda: client.get(path).json()["coordinator"] == "holding", what="fleet held")
        view = client.get(path).json()
        assert re.match(r"uav\d stalled", view["reason"]), view["reason"]
        for _, mock in made.values():
            wait_until(partial(in_mode, mock, "LOITER"), what="LOITER")
        client.post(f"{path}/abort", json={"action": "hold"})
        wait_until(lambda: claims_released(server, list(vehicles.values())), what="released")


def test_crossing_hops_to_q0_are_409_naming_the_pair_and_nothing_is_armed(
    client: httpx.Client, server: ServerThread
) -> None:
    """Gap 1: uav1's vehicle stands at uav2's q[0] and the other way round: their hops
    cross.  Refused before anything is claimed or armed, naming the pair."""
    points = lanes(3)
    stands = {"uav1": [points["uav2"][0]], "uav2": [points["uav1"][0]],
              "uav3": [points["uav3"][0]]}  # fmt: skip
    with mocks_at(server, stands) as made:
        vehicles = {uav: name for uav, (name, _) in made.items()}
        pid = fleet_plan(server, points)
        response = client.post(f"/v1/plans/{pid}/flight", json=fleet_body(vehicles))
        assert response.status_code == 409, response.text
        detail = response.json()["detail"]
        assert "hops to q[0]" in detail and "uav1 and uav2" in detail, detail
        assert "nothing was armed" in detail
        assert response.json()["uavs"] == ["uav1", "uav2"]
        assert claims_released(server, list(vehicles.values()))
        assert all(mock.state()["armed"] is False for _, mock in made.values())
        assert client.get(f"/v1/plans/{pid}/flight").status_code == 404


def test_rtl_legs_home_that_cross_are_409_before_anything_is_armed(
    client: httpx.Client, server: ServerThread
) -> None:
    """Gap 1, the finish legs: uav1 ends over uav2's home and uav2 over uav1's: with
    ``finish: rtl`` their straight ways home cross."""
    points = lanes(3)
    points["uav1"][-1], points["uav2"][-1] = [45.0, LANE_M], [45.0, 0.0]
    points["uav1"][-2], points["uav2"][-2] = [30.0, 0.0], [30.0, LANE_M]
    # Homes 45 m east of q[0]: each vehicle then flies its hop to q[0] (parallel lanes).
    stands = {u: [[45.0, p[0][1]]] for u, p in points.items()}
    with mocks_at(server, stands) as made:
        vehicles = {uav: name for uav, (name, _) in made.items()}
        pid = fleet_plan(server, points)
        body = fleet_body(vehicles, finish="rtl")
        response = client.post(f"/v1/plans/{pid}/flight", json=body)
        assert response.status_code == 409, response.text
        assert "finish (rtl) legs of uav1 and uav2" in response.json()["detail"]
        assert all(mock.state()["armed"] is False for _, mock in made.values())
        assert claims_released(server, list(vehicles.values()))


def test_a_lagging_vehicle_holds_the_fleet_before_the_one_behind_closes_in(
    client: httpx.Client, server: ServerThread
) -> None:
    """Gap 2: uav2 follows uav1 along one line, 15 m behind (d = 10 m): the plan keeps
    15 m at every instant.  uav1's vehicle accelerates at 0.2 m/s^2 (the mock's limit):
    it lags, uav2 (on time) closes in, and the telemetry check holds every vehicle with
    the pair named before they meet."""
    points = lanes(4)
    points["uav1"] = [[15.0 + 15.0 * n, 0.0] for n in range(5)]
    points["uav2"] = [[15.0 * n, 0.0] for n in range(5)]
    made: dict[str, tuple[str, MockAutopilot]] = {}
    try:
        for index, (uav, home) in enumerate(homes(points).items(), start=1):
            slow = {"acceleration_mps2": 0.2} if uav == "uav1" else {}
            made[uav] = fleet_mock(server, home=home, system_id=index, **slow)
        vehicles = {uav: name for uav, (name, _) in made.items()}
        pid = fleet_plan(server, points)
        body = fleet_body(vehicles, stall_slots=200)
        response = client.post(f"/v1/plans/{pid}/flight", json=body)
        assert response.status_code == 202, response.text
        wait_until(
            lambda: client.get(f"/v1/plans/{pid}/flight").json()["coordinator"] == "holding",
            timeout_s=40,
            what="the fleet held",
        )
        view = client.get(f"/v1/plans/{pid}/flight").json()
        assert view["reason"].startswith("separation (flown): uav1 and uav2"), view["reason"]
        assert view["released_slot"] < 4
        assert view["min_flown_distance_m"] < 15.0
        for uav, (_, mock) in made.items():
            wait_until(partial(in_mode, mock, "LOITER"), what=f"{uav} LOITER")
        wait_until(lambda: claims_released(server, list(vehicles.values())), what="released")
    finally:
        for _, mock in made.values():
            mock.stop()


def test_shared_band_flown_rates_use_the_other_vehicles_flown_positions(
    client: httpx.Client, server: ServerThread
) -> None:
    """Gap 3: a shared band: each vehicle's flown rate per slot is below what it would be
    alone in its band (the same positions without the others' interference), and the
    fleet's totals are the sums of the vehicles'."""
    points = lanes(3)
    request, result = fleet_plan_parts(points)
    request["fleet"]["bands"] = result["fleet"]["bands"] = "shared"
    pid = server.app.state.skycast.repo.create_plan("global", request, result).id
    with mocks_at(server, points) as made:
        vehicles = {uav: name for uav, (name, _) in made.items()}
        response = client.post(f"/v1/plans/{pid}/flight", json=fleet_body(vehicles))
        assert response.status_code == 202, response.text
        view = wait_fleet(client, pid, {"done", "holding", "failed"})
        assert view["state"] == "done", view
        wait_until(lambda: client.get(f"/v1/plans/{pid}/flight").json()["flown_rate_bps_hz"]
                   is not None, what="the fleet's flown totals")  # fmt: skip
        view = client.get(f"/v1/plans/{pid}/flight").json()
    assert view["bands"] == "shared"
    fleet = next(f for f in server.app.state.skycast.flights.plans._fleets.values()
                 if f.id == view["id"])  # fmt: skip
    for uav, flight in view["flights"].items():
        live = fleet.members[uav]
        assert live.rates is not None and live.guided is not None
        alone, _ = live.rates.view(live.guided.controller.t1, live.guided.flown())
        rows = [t for t in flight["targets"] if t.get("complete")]
        assert rows, flight["targets"]
        for row in rows:
            assert row["flown_rate_bps_hz"] < alone[row["slot"]]["flown_rate_bps_hz"]
            assert row["path_rate_bps_hz"] < alone[row["slot"]]["path_rate_bps_hz"]
            assert row["tracking_error_m"] == alone[row["slot"]]["tracking_error_m"]
        assert flight["flown_rate_bps_hz"] == pytest.approx(
            sum(r["flown_rate_bps_hz"] for r in rows)
        )
    for key in ("planned_rate_bps_hz", "path_rate_bps_hz", "flown_rate_bps_hz"):
        assert view[key] == pytest.approx(sum(f[key] for f in view["flights"].values()))
    assert view["tracking_error_m"]["max"] == max(
        f["tracking_error_m"]["max"] for f in view["flights"].values()
    )


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-150, 150), st.floats(-150, 150)), min_size=3, max_size=3),
       st.lists(st.floats(0.0, 0.1), min_size=6, max_size=6))  # fmt: skip
def test_the_shared_band_rate_is_the_independent_evaluators(
    points: list[tuple[float, float]], powers: list[float]
) -> None:
    """Gap 3's model against tests/utils/fleet_check.slot_rates (written apart from it):
    three UAVs, the paper's groups split between them (groups g served by UAV g mod 3)."""
    request, _ = fleet_plan_parts(lanes(1))
    config = session_config({**{k: v for k, v in request.items() if k != "uavs"},
                             "uav": {k: v for k, v in request["uavs"][0].items()
                                     if k != "name"}})  # fmt: skip
    cfg = OnlineConfig.from_request(config)
    channel = request["channel"]
    mu0, sigma2 = db(channel["ref_gain_db"]), db(channel["noise_power_dbw"])
    users = [[(float(u[0]), float(u[1])) for u in g] for g in slot_users(request, 1)]
    groups = len(users)
    server = [g % 3 for g in range(groups)]
    power = [[powers[g % len(powers)] if server[g] == k else 0.0 for g in range(groups)]
             for k in range(3)]  # fmt: skip
    want = slot_rates("shared", points, [cfg.altitude_m] * 3, users, server, power, mu0, sigma2)
    for k in range(3):
        plan = SlotPlan(1, points[k], points[k], [list(map(list, g)) for g in users], power[k],
                        0.0)  # fmt: skip
        others = [(np.asarray([points[m]]), float(sum(power[m]))) for m in range(3) if m != k]
        got = shared_rates(cfg, plan, np.asarray([points[k]]), others)
        served = sum(want[g] for g in range(groups) if server[g] == k and power[k][g] > 0)
        assert float(got[0]) == pytest.approx(served, rel=1e-9, abs=1e-12)
