"""Issue 25 gap 4: a fleet flight seen and aborted from a replica that does not drive it,
and a replica that takes over a dead coordinator's claims (two app instances on one
SQLite file)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import httpx

from mavlink_bridge import MockAutopilot
from service.api.server import ServerThread
from tests.service.conftest import AUTH, slot_body
from tests.service.fleet_helpers import NAMES, homes, lanes
from tests.service.flight_helpers import wait_state, wait_until
from tests.service.test_fleet_flight import fleet_body, fleet_plan, fleet_session, in_mode
from tests.service.test_flight_restart import _database
from tests.service.test_plan_flight_replicas import _replicas


@contextmanager
def replicas(tmp_path: Path, **options: float) -> Iterator[tuple[ServerThread, ServerThread]]:
    """Two app instances on one SQLite file."""
    with _replicas(tmp_path, _database("sqlite", tmp_path), **options) as pair:
        yield pair


@contextmanager
def mocks(points: dict[str, list[list[float]]], *servers: ServerThread
          ) -> Iterator[dict[str, tuple[str, MockAutopilot]]]:  # fmt: skip
    """One mock per UAV at its q[0], in the fleet table of ``servers`` only."""
    made: dict[str, tuple[str, MockAutopilot]] = {}
    try:
        for index, (uav, home) in enumerate(homes(points).items(), start=1):
            mock = MockAutopilot(listen="tcp:127.0.0.1:0", speedup=20.0, boot_time_s=0.3,
                                 home=home, system_id=index).start()  # fmt: skip
            made[uav] = (f"v-{uav}-{index}", mock)
            for server in servers:  # test-only: the table is SKYCAST_VEHICLES otherwise
                server.app.state.skycast.fleet.vehicles[made[uav][0]] = mock.connection
        yield made
    finally:
        for _, mock in made.values():
            mock.stop()


@dataclass
class Flying:
    """A fleet session flown on replica ``a`` (``ca``), watched from ``b`` (``cb``)."""

    ca: httpx.Client
    cb: httpx.Client
    sid: str
    made: dict[str, tuple[str, MockAutopilot]]
    started: dict[str, Any]


@contextmanager
def flying_session(tmp_path: Path) -> Iterator[Flying]:
    """Two replicas, a fleet session on a, its flight started on a (not seen by b before)."""
    with (
        replicas(tmp_path) as (a, b),
        httpx.Client(base_url=a.url, headers=AUTH, timeout=60) as ca,
        httpx.Client(base_url=b.url, headers=AUTH, timeout=60) as cb,
    ):
        sid, starts = fleet_session(ca)
        path = f"/v1/sessions/{sid}/flight"
        assert cb.get(path).status_code == 404  # not flown yet
        with mocks({u: [p] for u, p in starts.items()}, a) as made:
            vehicles = {uav: name for uav, (name, _) in made.items()}
            started = ca.post(path, json=fleet_body(vehicles, stall_slots=200))
            assert started.status_code == 202, started.text
            yield Flying(ca, cb, sid, made, started.json())


def test_another_replica_answers_a_fleet_sessions_flight_and_aborts_every_vehicle(
    tmp_path: Path,
) -> None:
    with flying_session(tmp_path) as f:
        ca, cb, sid, made = f.ca, f.cb, f.sid, f.made
        path = f"/v1/sessions/{sid}/flight"
        assert ca.post(f"/v1/sessions/{sid}/slots", json=slot_body(1)).status_code == 200
        wait_until(lambda: cb.get(path).json().get("released_slot") == 1, timeout_s=40,
                   what="slot 1 released, seen on b")  # fmt: skip
        seen = cb.get(path).json()
        assert seen["id"] == f.started["id"] and seen["session"] == sid
        assert seen["fleet"] is True and sorted(seen["flights"]) == sorted(NAMES)
        assert seen["coordinator"] == "flying"
        aborted = cb.post(f"{path}/abort", json={"action": "land"})
        assert aborted.status_code == 200, aborted.text
        view = wait_state(cb, path, {"aborted"}, 30)
        assert all(m["state"] == "aborted" for m in view["flights"].values()), view
        wait_until(lambda: cb.get(path).json()["coordinator"] == "aborted",
                   what="the coordinator aborted, seen on b")  # fmt: skip
        assert "land" in cb.get(path).json()["reason"]
        for uav, (_, mock) in made.items():  # the operator's action, not a fleet hold
            wait_until(partial(in_mode, mock, "LAND"), what=f"{uav} LAND")
        again = cb.post(f"{path}/abort", json={"action": "land"})
        assert again.status_code == 409, again.text
        assert ca.get(path).json()["state"] == "aborted"


def test_a_replica_taking_over_a_dead_coordinators_claims_holds_every_vehicle(
    tmp_path: Path,
) -> None:
    points = lanes(8, step_m=5.0)
    with replicas(tmp_path, flight_lease_s=1.0) as (a, b), mocks(points, a, b) as made:
        vehicles = {uav: name for uav, (name, _) in made.items()}
        pid = fleet_plan(a, points)
        with httpx.Client(base_url=a.url, headers=AUTH, timeout=60) as ca:
            body = fleet_body(vehicles, speedup=2.0, stall_slots=200)
            started = ca.post(f"/v1/plans/{pid}/flight", json=body)
            assert started.status_code == 202, started.text
            wait_until(lambda: ca.get(f"/v1/plans/{pid}/flight").json()["released_slot"]
                       >= 1, timeout_s=40, what="slot 1 released")  # fmt: skip
        # b cannot reach uav3's vehicle: it cannot take that member over.
        del b.app.state.skycast.fleet.vehicles[made["uav3"][0]]
        a.stop()  # its coordinator is gone; the claims stay until their lease runs out
        reachable = ("uav1", "uav2")
        with httpx.Client(base_url=b.url, headers=AUTH, timeout=60) as cb:
            path = f"/v1/plans/{pid}/flight"
            view = wait_state(cb, path, {"holding", "aborted", "failed", "done"}, 40)
            wait_until(lambda: all(cb.get(path).json()["flights"][u]["state"] == "aborted"
                                   for u in reachable),
                       timeout_s=40, what="uav1 and uav2 held by b")  # fmt: skip
            view = cb.get(path).json()
            assert view["coordinator"] == "holding", view
            assert "taken over by another instance" in view["reason"]
            for flight in view["flights"].values():
                assert max(t["slot"] for t in flight["targets"]) < 8
            # The first taken over holds with its reason, and asks the rest to hold at once.
            assert any("taken over" in view["flights"][u]["reason"] for u in reachable)
            for uav in reachable:
                wait_until(partial(in_mode, made[uav][1], "LOITER"), what=f"{uav} LOITER")
            # uav3: nobody drives it now; its hold is asked in the database, for whoever
            # takes it over next (applied before anything else: FlightManager._resume).
            uav3 = b.app.state.skycast.repo.flights.status(view["flights"]["uav3"]["id"])
            assert uav3 is not None and uav3.abort_action == "hold"


def test_deleting_a_fleet_session_on_another_replica_holds_every_vehicle(
    tmp_path: Path,
) -> None:
    with flying_session(tmp_path) as f:
        assert f.cb.delete(f"/v1/sessions/{f.sid}").status_code in (200, 204)
        for uav, flight in f.started["flights"].items():  # each member's own row, read on b
            wait_until(
                lambda m=flight: (
                    f.cb.get(f"/v1/sessions/{m['session']}/flight").json()["state"] == "aborted"
                ),
                timeout_s=30,
                what=f"{uav} held",
            )
        for uav, (_, mock) in f.made.items():
            wait_until(partial(in_mode, mock, "LOITER"), what=f"{uav} LOITER")
