"""A slot posted by hand over ``WS /v1/sessions/{id}/stream`` to a ``wall`` session is
refused (409 with the reason) as over HTTP; the socket stays open and the session's own
clock goes on (real uvicorn)."""

from __future__ import annotations

import json
from collections.abc import Iterator

import httpx
import pytest
from websockets.sync.client import connect

from service.api.app import create_app
from service.api.server import ServerThread
from tests.service.conftest import AUTH, make_settings, slot_body
from tests.service.feeds.helpers import wall_session


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerThread]:
    settings = make_settings(tmp_path_factory.mktemp("wallws"), clock_poll_s=0.05)
    thread = ServerThread(create_app(settings)).start()
    yield thread
    thread.stop()


def test_a_slot_sent_over_the_stream_to_a_wall_session_is_409_with_the_reason(
    server: ServerThread,
) -> None:
    body = wall_session(slots=3, lead_s=3600.0)  # its first deadline an hour away
    created = httpx.post(f"{server.url}/v1/sessions", json=body, headers=AUTH)
    assert created.status_code == 201, created.text
    sid = created.json()["id"]
    url = server.url.replace("http://", "ws://") + f"/v1/sessions/{sid}/stream"
    with connect(url, additional_headers=AUTH, open_timeout=10) as ws:
        for slot in (1, 2):
            ws.send(json.dumps(slot_body(slot)))
            refused = json.loads(ws.recv(timeout=15))
            assert refused["status"] == 409, refused
            assert "own clock" in refused["detail"]
    history = httpx.get(f"{server.url}/v1/sessions/{sid}", headers=AUTH).json()
    assert history["slot"] == 0 and history["slot_outcomes"] == []  # nothing decided by hand
