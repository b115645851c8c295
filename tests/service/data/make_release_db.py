"""Write a database as the running release writes it: the fixture of the migration tests.

``python -m tests.service.data.make_release_db OUT.db`` starts the service of the checked-out
code on a fresh SQLite file with a mock autopilot, and over real HTTP stores two plans, a
session of 6 slots flown to ``done`` on the mock, and a second session ended with DELETE.
``release-0.1.0.db`` was made so at commit ba96ee3, before the schema had migrations
(``create_all``, no ``alembic_version``); run it again at a release to keep that
release's database as the next fixture.
"""

from __future__ import annotations

import sqlite3
import sys
from pathlib import Path

import httpx

from service.api.server import ServerThread
from tests.service.conftest import AUTH, make_settings, paper_request, session_request, slot_body
from tests.service.flight_helpers import (
    decide,
    fleet_mock,
    flight_body,
    new_session,
    reached,
    wait_flight,
    wait_until,
)


def write(out: Path) -> None:
    """Fill ``out`` (a new SQLite file) through the API of the checked-out service."""
    from service.api.app import create_app

    settings = make_settings(out.parent, database_url=f"sqlite:///{out}", flight_poll_s=0.1,
                             flight_arm_timeout_s=3.0)  # fmt: skip
    server = ServerThread(create_app(settings)).start()
    try:
        with httpx.Client(base_url=server.url, headers=AUTH, timeout=60) as client:
            for method in ("asm", "paper"):
                request = paper_request()
                request["solver"] = {"method": method}
                assert client.post("/v1/plans", json=request).status_code == 201
            name, mock = fleet_mock(server)
            try:
                sid = new_session(client)
                started = client.post(
                    f"/v1/sessions/{sid}/flight", json=flight_body(name, stall_slots=200)
                )
                assert started.status_code == 202, started.text
                wait_flight(client, sid, {"ready"})
                for n in range(1, 7):
                    decide(client, sid, n)
                    wait_until(lambda n=n: reached(client, sid, n), what=f"slot {n} reached")
                wait_flight(client, sid, {"done"})
            finally:
                mock.stop()
            ended = client.post("/v1/sessions", json=session_request(4))
            assert ended.status_code == 201, ended.text
            eid = ended.json()["id"]
            for n in (1, 2):
                answer = client.post(f"/v1/sessions/{eid}/slots", json=slot_body(n))
                assert answer.status_code == 200, answer.text
            assert client.delete(f"/v1/sessions/{eid}").status_code == 200
    finally:
        server.stop()
    with sqlite3.connect(out) as db:  # one self-contained file: no -wal beside it
        db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        db.execute("PRAGMA journal_mode=DELETE")
    with sqlite3.connect(out) as db:
        db.execute("VACUUM")


if __name__ == "__main__":
    write(Path(sys.argv[1]).resolve())
