"""Write a database as the running release writes it: the fixture of the migration tests.

``python -m tests.service.data.make_release_db write OUT.db`` starts the service of the checked-out
code on a fresh SQLite file with a mock autopilot, and over real HTTP stores two plans, a
session of 6 slots flown to ``done`` on the mock, and a second session ended with DELETE.
``python -m tests.service.data.make_release_db read DB OUT.json`` serves ``DB`` with the
checked-out code and writes what its GET routes answer (:func:`read_back`);
``python -m tests.service.data.make_release_db ddl OUT.sql`` writes the PostgreSQL DDL
the checked-out code's ``create_all`` emits.

``release-0.1.0.db``, ``release-0.1.0.json`` and ``release-0.1.0.postgresql.sql`` were
made so with the code of commit ba96ee3, before the schema had migrations (``create_all``,
no ``alembic_version``); run it again at a release to keep that release's database as
the next fixture.
"""

from __future__ import annotations

import json
import sqlite3
import sys
from pathlib import Path
from typing import Any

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


def stored_ids(db: Path) -> tuple[list[str], list[str]]:
    """The plan ids and session ids stored in a SQLite file, in insertion order."""
    with sqlite3.connect(db) as conn:
        plans = [row[0] for row in conn.execute("SELECT id FROM plans ORDER BY pk")]
        sessions = [row[0] for row in conn.execute("SELECT id FROM sessions ORDER BY pk")]
    return plans, sessions


def read_back(client: httpx.Client, plans: list[str], sessions: list[str]) -> dict[str, Any]:
    """Every GET route's answer (status and body) over the stored plans and sessions."""
    paths = ["/v1/plans?limit=100", "/v1/sessions?limit=100"]
    for pid in plans:
        paths += [f"/v1/plans/{pid}", f"/v1/plans/{pid}/request",
                  f"/v1/plans/{pid}/mission?lat=-35.36&lon=149.16&alt=584"]  # fmt: skip
    for sid in sessions:
        paths += [f"/v1/sessions/{sid}", f"/v1/sessions/{sid}/flight"]
    answers: dict[str, Any] = {}
    for path in paths:
        response = client.get(path)
        answers[path] = {"status": response.status_code, "body": response.json()}
    return answers


def serve_and_read(db_url: str, tmp: Path, plans: list[str], sessions: list[str],
                   **settings: Any) -> dict[str, Any]:  # fmt: skip
    """:func:`read_back` from a real uvicorn of the checked-out code on ``db_url``."""
    from service.api.app import create_app

    app = create_app(make_settings(tmp, database_url=db_url, **settings))
    server = ServerThread(app).start()
    try:
        with httpx.Client(base_url=server.url, headers=AUTH, timeout=60) as client:
            return read_back(client, plans, sessions)
    finally:
        server.stop()


def postgresql_ddl() -> str:
    """The DDL ``create_all`` of the checked-out models emits on PostgreSQL."""
    from sqlalchemy.dialects import postgresql
    from sqlalchemy.schema import CreateIndex, CreateTable

    from service.db.models import Base

    dialect = postgresql.dialect()  # type: ignore[no-untyped-call]
    statements = []
    for table in Base.metadata.sorted_tables:
        statements.append(str(CreateTable(table).compile(dialect=dialect)).strip())
        statements += [str(CreateIndex(i).compile(dialect=dialect)) for i in table.indexes]
    return "".join(f"{s};\n" for s in statements)


if __name__ == "__main__":
    action, *where = sys.argv[1:]
    if action == "write":
        write(Path(where[0]).resolve())
    elif action == "read":
        db = Path(where[0]).resolve()
        answers = serve_and_read(f"sqlite:///{db}", db.parent, *stored_ids(db))
        Path(where[1]).write_text(json.dumps(answers, indent=1, sort_keys=True) + "\n")
    else:
        Path(where[0]).write_text(postgresql_ddl())
