"""Live flight across a kill -9 of the service, and two real service processes on one database.

``skycast serve`` runs as a subprocess (the deployment entry point); the mock
autopilot runs in the test process and keeps flying while the service is dead.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.sync.client import ClientConnection, connect

from mavlink_bridge import MockAutopilot
from service.db import Repository, make_engine
from tests.service.conftest import AUTH, TOKEN, slot_body
from tests.service.flight_helpers import (
    SPEEDUP,
    accepted_targets,
    decide,
    flight_body,
    new_session,
    postgres_schema_url,
    reached,
    telemetry_url,
    wait_flight,
    wait_until,
)
from tests.utils.serve import start_serve, stop_process

LEASE_S = 1.5


def _serve(tmp_path: Path, vehicles: dict[str, str], database_url: str | None = None) -> Any:
    env = dict(
        os.environ,
        SKYCAST_DATABASE_URL=database_url or f"sqlite:///{tmp_path / 'db.sqlite'}",
        SKYCAST_API_TOKEN=TOKEN,
        SKYCAST_PLAN_WORKERS="1",
        SKYCAST_SLOT_WORKERS="1",
        SKYCAST_VEHICLES=json.dumps(vehicles),
        SKYCAST_FLIGHT_LEASE_S=str(LEASE_S),
        SKYCAST_FLIGHT_POLL_S="0.1",
        SKYCAST_FLIGHT_ARM_TIMEOUT_S="30",
    )
    return start_serve(env, tmp_path)


@pytest.fixture
def mock() -> Iterator[MockAutopilot]:
    with MockAutopilot(listen="tcp:127.0.0.1:0", speedup=SPEEDUP, boot_time_s=0.3) as vehicle:
        yield vehicle


def _fly_slot(client: httpx.Client, sid: str, slot: int) -> dict[str, Any]:
    decision = decide(client, sid, slot)
    wait_until(lambda: reached(client, sid, slot), what=f"slot {slot} reached")
    return decision


def test_kill_9_mid_flight_then_restart_resumes_and_flies_nothing_twice(
    tmp_path: Path, mock: MockAutopilot
) -> None:
    vehicles = {"uav1": mock.connection}
    process, url = _serve(tmp_path, vehicles)
    try:
        with httpx.Client(base_url=url, headers=AUTH, timeout=60) as client:
            sid = new_session(client)
            body = flight_body("uav1", stall_slots=1000)  # the downtime must not stall it
            started = client.post(f"/v1/sessions/{sid}/flight", json=body)
            assert started.status_code == 202, started.text
            wait_flight(client, sid, {"ready"})
            before = [_fly_slot(client, sid, n) for n in (1, 2)]
    finally:
        # No graceful shutdown: the claim and the snapshot stay as they were.
        stop_process(process, signal.SIGKILL)
    sent_before = accepted_targets(mock)
    assert mock.state()["mode"] == "GUIDED"  # the vehicle holds its last target meanwhile
    process, url = _serve(tmp_path, vehicles)
    try:
        with httpx.Client(base_url=url, headers=AUTH, timeout=60) as client:
            stored = client.get(f"/v1/sessions/{sid}/flight").json()
            assert stored["slot"] == 2 and stored["vehicle"] == "uav1"
            assert client.get("/v1/vehicles/uav1").json()["controlled_by"] == sid
            # A re-sent decided slot is replayed, not flown again.
            replay = client.post(f"/v1/sessions/{sid}/slots", json=slot_body(2))
            assert replay.json()["breaking_point_m"] == before[1]["breaking_point_m"]
            after = [_fly_slot(client, sid, n) for n in (3, 4, 5, 6)]
            done = wait_flight(client, sid, {"done"})
            assert any("resumed" in str(e.get("text", "")) for e in done["events"])
            assert client.get("/v1/vehicles/uav1").json()["controlled_by"] is None
    finally:
        stop_process(process, signal.SIGTERM)
    sent = accepted_targets(mock)
    assert sent[: len(sent_before)] == sent_before
    new = sent[len(sent_before) :]
    assert len(new) == 4  # slots 3..6, each once; nothing sent on re-attaching
    flown = {t["slot"]: t for t in done["targets"]}
    for n, decision in zip(range(1, 7), before + after, strict=True):
        assert flown[n]["target_m"] == decision["breaking_point_m"]
        assert flown[n]["reached_at"] is not None


def _messages_until(
    ws: ClientConnection, last: Callable[[dict[str, Any]], bool], within_s: float = 60.0
) -> list[dict[str, Any]]:
    """The telemetry messages up to the first one that ``last`` accepts (bounded)."""
    messages: list[dict[str, Any]] = []
    end = time.monotonic() + within_s
    while time.monotonic() < end:
        message = json.loads(ws.recv(timeout=max(0.1, end - time.monotonic())))
        messages.append(message)
        if last(message):
            return messages
    raise AssertionError(f"no closing message within {within_s} s: {messages[-5:]}")


def _database(backend: str, tmp_path: Path) -> str:
    if backend == "sqlite":
        return f"sqlite:///{tmp_path / 'shared.sqlite'}"
    url = postgres_schema_url()
    # The machine's shared database may hold tables an older skycast wrote (no
    # alembic_version): bring it to head first, as an operator runs `skycast db upgrade`.
    repo = Repository(make_engine(url))
    repo.create_schema()
    repo.dispose()
    return url


@pytest.mark.parametrize("backend", ["sqlite", "postgresql"])
def test_two_service_processes_claim_one_vehicle_at_once_exactly_one_flies(
    tmp_path: Path, mock: MockAutopilot, backend: str
) -> None:
    # A vehicle name of its own: the PostgreSQL database is shared with other test runs.
    name = f"uav-{uuid.uuid4().hex[:8]}"
    vehicles = {name: mock.connection}
    url = _database(backend, tmp_path)
    (a, url_a), (b, url_b) = _serve(tmp_path, vehicles, url), _serve(tmp_path, vehicles, url)
    try:
        with (
            httpx.Client(base_url=url_a, headers=AUTH, timeout=60) as ca,
            httpx.Client(base_url=url_b, headers=AUTH, timeout=60) as cb,
        ):
            sid_a, sid_b = new_session(ca), new_session(cb)

            async def race() -> list[httpx.Response]:
                async with httpx.AsyncClient(headers=AUTH, timeout=60) as client:
                    return list(
                        await asyncio.gather(
                            client.post(f"{url_a}/v1/sessions/{sid_a}/flight",
                                        json=flight_body(name, stall_slots=1000)),
                            client.post(f"{url_b}/v1/sessions/{sid_b}/flight",
                                        json=flight_body(name, stall_slots=1000)),
                        )
                    )  # fmt: skip

            answers = asyncio.run(race())
            codes = sorted(r.status_code for r in answers)
            assert codes == [202, 409], [r.text for r in answers]
            winner = next(r for r in answers if r.status_code == 202).json()["session"]
            loser = next(r for r in answers if r.status_code == 409).json()
            assert loser["session"] == winner and winner in loser["detail"]
            for c in (ca, cb):
                assert c.get(f"/v1/vehicles/{name}").json()["controlled_by"] == winner
            # The winner's slots may be decided on either replica; the driving one flies them.
            driver, other = (ca, cb) if winner == sid_a else (cb, ca)
            wait_flight(driver, winner, {"ready"})
            # Stored as ready (the q[0] target and its reach with it) before the other
            # replica's client subscribes: that much is history to the client.
            wait_flight(other, winner, {"ready"})
            sent = len(accepted_targets(mock))
            other_url = url_b if driver is ca else url_a
            with connect(telemetry_url(other_url, name, TOKEN), open_timeout=10) as ws:
                # The first message (the flight's state) is sent once the client is subscribed.
                first = json.loads(ws.recv(timeout=30))
                assert first["type"] == "flight" and first["session"] == winner, first
                # Slot 1 goes to the driver, which flies and stores it within milliseconds:
                # before the other replica's next poll, yet after the subscription, so it is
                # relayed.  Slot 2 is decided on the other replica and flown by the driver.
                for slot, client in ((1, driver), (2, other)):
                    decision = client.post(f"/v1/sessions/{winner}/slots", json=slot_body(slot))
                    assert decision.status_code == 200, decision.text
                    wait_until(
                        lambda n=slot: len(accepted_targets(mock)) == sent + n,
                        what=f"slot {slot} flown",
                    )
                wait_until(
                    lambda: other.get(f"/v1/sessions/{winner}/flight").json()["slot"] == 2,
                    what="slot 2 in the stored view",
                )
                flight = other.get(f"/v1/sessions/{winner}/flight").json()
                assert flight["state"] in {"flying", "waiting"}
                aborted = other.post(
                    f"/v1/sessions/{winner}/flight/abort", json={"action": "land"}
                )
                assert aborted.status_code == 200 and aborted.json()["state"] == "aborted"
                # The other replica relays the flight's events stored after the client
                # subscribed, each once and in order, up to the abort.
                messages = _messages_until(
                    ws, lambda m: m["type"] == "flight" and m.get("state") == "aborted"
                )
            kinds: dict[str, list[dict[str, Any]]] = {}
            for message in messages:
                kinds.setdefault(message["type"], []).append(message)
            assert [m["slot"] for m in kinds["target"]] == [1, 2]  # not q[0]: history
            assert all(m["session"] == winner for m in kinds["target"] + kinds["flight"])
            assert [m["target_m"] for m in kinds["target"]] == [
                t["target_m"] for t in flight["targets"] if t["slot"] in (1, 2)
            ]
            assert "position" in kinds
            wait_until(lambda: mock.state()["mode"] == "LAND", what="LAND")
            wait_until(
                lambda: driver.get(f"/v1/vehicles/{name}").json()["controlled_by"] is None,
                what="claim released",
            )
    finally:
        stop_process(a, signal.SIGTERM)
        stop_process(b, signal.SIGTERM)
