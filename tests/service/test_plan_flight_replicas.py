"""Issue 21, offline plans flown live across replicas (the plan -> session link is stored).

* Two app instances on one database (a SQLite file; the machine's PostgreSQL in a
  schema of its own): the one that did not start the plan's flight answers
  ``GET /v1/plans/{id}/flight`` and carries out ``/abort`` through the database; a
  slot posted by hand to the plan's session is 409 naming the plan, on either.
* ``skycast serve`` killed (-9) mid-flight and a second process on the same database:
  the new owner of the vehicle's claim keeps feeding the plan's slots on the flight's
  own schedule (t1 + (n-1) tau / speedup) to the end, each slot sent once.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx
import pytest

from mavlink_bridge import MockAutopilot
from service.api.app import create_app
from service.api.server import ServerThread
from tests.service.conftest import AUTH, make_settings, paper_request, slot_body
from tests.service.flight_helpers import (
    accepted_targets,
    flight_body,
    wait_until,
)
from tests.service.test_flight_restart import _database, _serve
from tests.utils.serve import stop_process

SLOT_S = 5.0  # the plan's tau (30 s, 6 slots)


def _plan(client: httpx.Client) -> dict[str, Any]:
    request = paper_request()
    request["horizon"]["duration_s"] = 6 * SLOT_S
    created = client.post("/v1/plans", json=request)
    assert created.status_code == 201, created.text
    return dict(created.json())


def _iso(text: str) -> float:
    return datetime.fromisoformat(text.replace("Z", "+00:00")).timestamp()


@pytest.fixture
def mock() -> Iterator[MockAutopilot]:
    with MockAutopilot(listen="tcp:127.0.0.1:0", speedup=10.0, boot_time_s=0.3) as vehicle:
        yield vehicle


@contextmanager
def _replicas(
    tmp_path: Path, url: str, **options: float
) -> Iterator[tuple[ServerThread, ServerThread]]:
    servers: list[ServerThread] = []
    try:
        for name in ("a", "b"):
            path = tmp_path / name
            path.mkdir()
            settings = make_settings(
                path, database_url=url, flight_arm_timeout_s=3.0, flight_poll_s=0.1, **options
            )
            servers.append(ServerThread(create_app(settings)).start())
        yield servers[0], servers[1]
    finally:
        for server in servers:
            server.stop()


@pytest.mark.parametrize("backend", ["sqlite", "postgresql"])
def test_another_replica_answers_the_plan_flight_and_aborts_it_hand_posted_slots_409(
    tmp_path: Path, mock: MockAutopilot, backend: str
) -> None:
    url = _database(backend, tmp_path)
    with _replicas(tmp_path, url) as (a, b):
        for server in (a, b):  # test-only: the fleet's table is SKYCAST_VEHICLES otherwise
            server.app.state.skycast.fleet.vehicles["uav1"] = mock.connection
        with (
            httpx.Client(base_url=a.url, headers=AUTH, timeout=60) as ca,
            httpx.Client(base_url=b.url, headers=AUTH, timeout=60) as cb,
        ):
            plan = _plan(ca)
            pid = plan["id"]
            assert cb.get(f"/v1/plans/{pid}/flight").status_code == 404  # not flown yet
            # Speed-up 1 and a long stall: the flight is still flying when aborted.
            body = flight_body("uav1", speedup=1.0, stall_slots=50)
            started = ca.post(f"/v1/plans/{pid}/flight", json=body)
            assert started.status_code == 202, started.text
            sid = started.json()["session"]
            seen = cb.get(f"/v1/plans/{pid}/flight")
            assert seen.status_code == 200, seen.text
            assert seen.json()["plan"] == pid and seen.json()["session"] == sid
            assert seen.json()["id"] == started.json()["id"]
            # A second start of the same plan is refused on the other replica too.
            again = cb.post(f"/v1/plans/{pid}/flight", json=body)
            assert again.status_code == 409, again.text
            wait_until(
                lambda: any(
                    t["slot"] == 1 for t in cb.get(f"/v1/plans/{pid}/flight").json()["targets"]
                ),
                what="slot 1 sent (seen on b)",
            )
            for client in (ca, cb):
                hand = client.post(f"/v1/sessions/{sid}/slots", json=slot_body(2))
                assert hand.status_code == 409, hand.text
                assert pid in hand.json()["detail"] or pid in hand.text
            aborted = cb.post(f"/v1/plans/{pid}/flight/abort", json={"action": "hold"})
            assert aborted.status_code == 200, aborted.text
            assert aborted.json()["plan"] == pid
            assert aborted.json()["state"] == "aborted", aborted.json()
            view = ca.get(f"/v1/plans/{pid}/flight").json()
            assert view["state"] == "aborted" and view["id"] == started.json()["id"]
            # Slot 1 came from the plan (fed by a), never the hand-posted body.
            rows = {t["slot"]: t for t in view["targets"]}
            assert rows[1]["target_m"] == plan["breaking_points_m"][1]
            assert max(rows) < 6  # aborted before the plan's end
    # A restarted replica (a new app on the same database) still knows the flight.
    path = tmp_path / "c"
    path.mkdir()
    server = ServerThread(create_app(make_settings(path, database_url=url))).start()
    try:
        with httpx.Client(base_url=server.url, headers=AUTH, timeout=60) as client:
            again = client.get(f"/v1/plans/{pid}/flight")
            assert again.status_code == 200, again.text
            assert again.json()["state"] == "aborted" and again.json()["session"] == sid
    finally:
        server.stop()


def test_after_a_kill_the_standby_replica_keeps_feeding_the_plan_on_its_schedule(
    tmp_path: Path, mock: MockAutopilot
) -> None:
    speedup = 2.0  # 2.5 s a slot: the take-over (lease 1.5 s) happens mid-plan
    slot_wall_s = SLOT_S / speedup
    vehicles = {"uav1": mock.connection}
    database = f"sqlite:///{tmp_path / 'shared.sqlite'}"
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
    first, first_url = _serve(tmp_path / "a", vehicles, database)
    second: Any = None
    try:
        # The standby replica is up (and supervising) before the first one dies.
        second, url = _serve(tmp_path / "b", vehicles, database)
        with httpx.Client(base_url=first_url, headers=AUTH, timeout=60) as client:
            plan = _plan(client)
            pid = plan["id"]
            body = flight_body("uav1", speedup=speedup, stall_slots=1000)
            started = client.post(f"/v1/plans/{pid}/flight", json=body)
            assert started.status_code == 202, started.text
            wait_until(
                lambda: any(
                    t["slot"] == 1 for t in client.get(f"/v1/plans/{pid}/flight").json()["targets"]
                ),
                what="slot 1 sent",
            )
        stop_process(first, signal.SIGKILL)  # no graceful shutdown: the claim stays
        sent_before = accepted_targets(mock)
        with httpx.Client(base_url=url, headers=AUTH, timeout=60) as client:
            end = time.monotonic() + 60
            view: dict[str, Any] = {}
            while time.monotonic() < end:
                view = client.get(f"/v1/plans/{pid}/flight").json()
                if view["state"] in {"done", "aborted", "failed", "overridden"}:
                    break
                time.sleep(0.1)
            assert view["state"] == "done", view
            assert any("resumed" in str(e.get("text", "")) for e in view["events"])
            hand = client.post(f"/v1/sessions/{view['session']}/slots", json=slot_body(6))
            assert hand.status_code == 409, hand.text
    finally:
        stop_process(first, signal.SIGKILL)
        if second is not None:
            stop_process(second, signal.SIGTERM)
    rows = {t["slot"]: t for t in view["targets"]}
    assert sorted(rows) == [1, 2, 3, 4, 5, 6]
    for n in range(1, 7):
        assert rows[n]["target_m"] == plan["breaking_points_m"][n]
    # Slot 1 (and perhaps 2) before the kill, the rest by the new owner, each once.
    sent = accepted_targets(mock)
    assert sent[: len(sent_before)] == sent_before
    assert len(sent) - len(sent_before) <= 5
    # The slots due after the take-over went out on the flight's own schedule.
    t1 = _iso(rows[1]["sent_at"])
    resumed_at = max(_iso(e["time"]) for e in view["events"] if "resumed" in str(e.get("text")))
    on_time = [n for n in range(2, 7) if t1 + (n - 1) * slot_wall_s > resumed_at + 0.3]
    assert len(on_time) >= 2, (resumed_at - t1, on_time)
    for n in on_time:
        late_s = _iso(rows[n]["sent_at"]) - (t1 + (n - 1) * slot_wall_s)
        assert -0.2 <= late_s <= 0.5, (n, late_s)
