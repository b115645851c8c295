"""The decision writer does not pre-ping its PostgreSQL connection (issue 24 section 5: a
round trip per batch); a connection that died meanwhile (a database restart) retries the
batch on a new one: the slot is decided once, not answered 500 and lost."""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import create_engine, text

from tests.service.conftest import AUTH, AsgiClient, make_settings, session_request, slot_body
from tests.service.flight_helpers import postgres_schema_url, postgres_url


def _kill_writer_connection(client: AsgiClient) -> int:
    """Terminate the backend of the writer's pooled connection; its pid."""
    engine = client.app.state.skycast.repo._write_engine
    raw = engine.raw_connection()
    try:
        pid = int(raw.driver_connection.info.backend_pid)
    finally:
        raw.close()  # back to the pool, where the writer finds it dead
    admin = create_engine(postgres_url())
    try:
        with admin.begin() as conn:
            assert conn.scalar(text("SELECT pg_terminate_backend(:p)"), {"p": pid})
    finally:
        admin.dispose()
    return pid


def test_a_dead_writer_connection_is_retried_and_the_slot_stored_once(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, database_url=postgres_schema_url())
    client = AsgiClient(settings, headers=AUTH)
    try:
        sid = client.post("/v1/sessions", json=session_request(slots=4)).json()["id"]
        assert client.post(f"/v1/sessions/{sid}/slots", json=slot_body(1)).status_code == 200
        repo = client.app.state.skycast.repo
        assert repo._write_engine is not repo.engine  # its own pool, no pre-ping
        assert not repo._write_engine.pool._pre_ping
        pid = _kill_writer_connection(client)
        answer = client.post(f"/v1/sessions/{sid}/slots", json=slot_body(2))
        assert answer.status_code == 200, answer.text
        assert _kill_writer_connection(client) != pid  # the batch ran on a new connection
        # The re-sent slot replays; slots 1 and 2 are stored once each.
        again = client.post(f"/v1/sessions/{sid}/slots", json=slot_body(2))
        assert again.status_code == 200 and again.json() == answer.json()
        record = repo.get_session(sid)
        assert record.last_slot == 2
        repo.cache.ended(sid)  # read them from the database, not this process's cache
        assert [d.slot for d in repo._read_decisions(record.pk, 0, None)] == [1, 2]
        assert client.post(f"/v1/sessions/{sid}/slots", json=slot_body(3)).status_code == 200
    finally:
        client.close()
