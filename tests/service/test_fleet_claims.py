"""Issue 25: a fleet's claims in one transaction (all or none, SQLite and PostgreSQL), and
``skycast serve --mock-vehicle`` repeated (one mock each, system ids 1..K)."""

from __future__ import annotations

import os
import re
import signal
import uuid
from pathlib import Path

import pytest
from pymavlink import mavutil

from service.db import NewFlight, Repository, VehicleClaimedError, make_engine
from tests.service.flight_helpers import postgres_schema_url
from tests.utils.serve import start_serve, stop_process


def _new(repo: Repository, vehicle: str) -> NewFlight:
    session = repo.create_session({}, 3)
    return NewFlight(
        flight_id=uuid.uuid4().hex,
        session_pk=session.pk,
        session_id=session.id,
        vehicle=vehicle,
        request={"vehicle": vehicle},
        view={"state": "preparing"},
    )


def _all_or_none(url: str) -> None:
    repo = Repository(make_engine(url))
    try:
        repo.create_schema()
        tag = uuid.uuid4().hex[:6]
        a, b, c = (f"fleet-{tag}-{n}" for n in "abc")
        held = repo.flights.create_many([_new(repo, b)], owner="other", state="preparing")[0]
        with pytest.raises(VehicleClaimedError) as caught:
            repo.flights.create_many(
                [_new(repo, a), _new(repo, b), _new(repo, c)], owner="me", state="preparing"
            )
        assert caught.value.claim is not None
        assert caught.value.claim.vehicle == b and caught.value.claim.flight_id == held.id
        assert repo.flights.claim(a) is None and repo.flights.claim(c) is None
        flights = [_new(repo, a), _new(repo, c)]
        records = repo.flights.create_many(flights, owner="me", state="preparing")
        assert [r.vehicle for r in records] == [a, c]
        claims = [repo.flights.claim(v) for v in (a, c)]
        assert [cl.flight_id for cl in claims if cl] == [f.flight_id for f in flights]
    finally:
        repo.dispose()


def test_a_fleet_claims_all_its_vehicles_or_none_on_sqlite(tmp_path: Path) -> None:
    _all_or_none(f"sqlite:///{tmp_path / 'fleet.db'}")


def test_a_fleet_claims_all_its_vehicles_or_none_on_postgresql() -> None:
    _all_or_none(postgres_schema_url())


def test_serve_runs_one_mock_per_mock_vehicle_with_system_ids_in_order(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SKYCAST_")}
    env.update(
        SKYCAST_DATABASE_URL=f"sqlite:///{tmp_path / 'skycast.db'}",
        SKYCAST_PLAN_WORKERS="1",
        SKYCAST_SLOT_WORKERS="1",
    )
    extra = ["--mock-vehicle", "first", "--mock-vehicle", "second"]
    process, _ = start_serve(env, tmp_path, extra)
    try:
        assert process.stdout is not None
        lines = [process.stdout.readline() for _ in range(2)]
        found = dict(re.findall(r"vehicle '(\w+)' at (tcp:127\.0\.0\.1:\d+)", "".join(lines)))
        assert sorted(found) == ["first", "second"], lines
        for system_id, name in enumerate(("first", "second"), start=1):
            link = mavutil.mavlink_connection(found[name], source_system=254)
            try:
                heartbeat = link.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
                assert heartbeat is not None and heartbeat.get_srcSystem() == system_id
            finally:
                link.close()
    finally:
        stop_process(process, signal.SIGTERM)
