"""``WS /v1/sessions/{id}/stream`` on a real uvicorn: decisions, errors as messages, tokens."""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path

import httpx
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from service.api.app import create_app
from service.api.server import ServerThread
from service.settings import Settings
from tests.service.conftest import AUTH, TOKEN, make_settings, session_request, slot_body


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> ServerThread:
    settings = make_settings(tmp_path_factory.mktemp("ws"), max_body_bytes=4096)
    thread = ServerThread(create_app(settings)).start()
    yield thread
    thread.stop()


def _session(server: ServerThread, slots: int = 6) -> str:
    response = httpx.post(f"{server.url}/v1/sessions", json=session_request(slots), headers=AUTH)
    assert response.status_code == 201, response.text
    return str(response.json()["id"])


def _ws(server: ServerThread, path: str) -> str:
    return server.url.replace("http://", "ws://") + path


def test_stream_answers_each_update_with_the_http_decision_json(server: ServerThread) -> None:
    sid = _session(server)
    with connect(
        _ws(server, f"/v1/sessions/{sid}/stream"), additional_headers=AUTH, open_timeout=10
    ) as ws:
        answers = []
        for n in range(1, 7):
            ws.send(json.dumps(slot_body(n)))
            answers.append(json.loads(ws.recv(timeout=15)))
        ws.send(json.dumps(slot_body(6)))  # safe retry over the socket too
        assert json.loads(ws.recv(timeout=15)) == answers[-1]
    assert [a["slot"] for a in answers] == list(range(1, 7))
    assert answers[-1]["breaking_point_m"] == [40.0, 0.0]
    again = httpx.post(f"{server.url}/v1/sessions/{sid}/slots", json=slot_body(3), headers=AUTH)
    assert again.json() == answers[2]  # HTTP replays what the socket decided


def test_errors_are_messages_and_the_socket_stays_open(server: ServerThread) -> None:
    sid = _session(server)
    with connect(_ws(server, f"/v1/sessions/{sid}/stream?token={TOKEN}"), open_timeout=10) as ws:
        ws.send("{not json")
        error = json.loads(ws.recv(timeout=10))
        assert error["status"] == 422 and error["error"] == "invalid_json"
        assert (error["line"], error["column"]) == (1, 2)
        ws.send(json.dumps(slot_body(2)))
        assert json.loads(ws.recv(timeout=10))["status"] == 409
        body = slot_body(1)
        body["groups"][0]["name"] = "zz"
        ws.send(json.dumps(body))
        error = json.loads(ws.recv(timeout=10))
        assert error["status"] == 422 and error["field"] == "groups[0].name"
        ws.send(json.dumps({"slot": 1, "groups": [], "padding": "x" * 5000}))
        assert json.loads(ws.recv(timeout=10))["status"] == 413
        ws.send(b"\x00binary")
        assert json.loads(ws.recv(timeout=10))["status"] == 422
        ws.send(json.dumps(slot_body(1)))
        assert json.loads(ws.recv(timeout=15))["slot"] == 1


@pytest.mark.parametrize("query", ["", "?token=wrong"])
def test_without_a_valid_token_the_handshake_is_401(server: ServerThread, query: str) -> None:
    sid = _session(server)
    with pytest.raises(InvalidStatus) as caught:
        connect(_ws(server, f"/v1/sessions/{sid}/stream{query}"), open_timeout=10)
    assert caught.value.response.status_code == 401


def test_an_unknown_query_parameter_refuses_the_handshake_with_422(server: ServerThread) -> None:
    sid = _session(server)
    with pytest.raises(InvalidStatus) as caught:
        connect(
            _ws(server, f"/v1/sessions/{sid}/stream?tokn={TOKEN}"),
            additional_headers=AUTH,
            open_timeout=10,
        )
    response = caught.value.response
    assert response.status_code == 422
    body = json.loads(response.body or b"{}")
    assert body["detail"] == "tokn: unknown field; did you mean token?"


def test_unknown_session_gets_an_error_message_then_close_4404(server: ServerThread) -> None:
    with connect(
        _ws(server, "/v1/sessions/nope/stream"), additional_headers=AUTH, open_timeout=10
    ) as ws:
        message = json.loads(ws.recv(timeout=10))
        assert message["status"] == 404
        with pytest.raises(ConnectionClosed) as closed:
            ws.recv(timeout=10)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 4404


def test_open_server_accepts_a_socket_without_token(
    server_factory: Callable[[Settings], ServerThread], tmp_path: Path
) -> None:
    open_server = server_factory(make_settings(tmp_path, api_token=None))
    sid = httpx.post(f"{open_server.url}/v1/sessions", json=session_request(2)).json()["id"]
    with connect(_ws(open_server, f"/v1/sessions/{sid}/stream"), open_timeout=10) as ws:
        ws.send(json.dumps(slot_body(1)))
        assert json.loads(ws.recv(timeout=15))["slot"] == 1


class _Collect(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(record.getMessage())


def test_query_token_never_reaches_the_log(server: ServerThread) -> None:
    collect = _Collect()
    loggers = [logging.getLogger(n) for n in ("uvicorn.error", "uvicorn.access")]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.addHandler(collect)
        logger.setLevel(logging.INFO)
    try:
        sid = _session(server)
        with connect(
            _ws(server, f"/v1/sessions/{sid}/stream?token={TOKEN}"), open_timeout=10
        ) as ws:
            ws.send(json.dumps(slot_body(1)))
            ws.recv(timeout=15)
    finally:
        for logger, level in zip(loggers, levels, strict=True):
            logger.removeHandler(collect)
            logger.setLevel(level)
    assert any("stream" in line for line in collect.lines), collect.lines
    assert not any(TOKEN in line for line in collect.lines)
    assert any("token=***" in line for line in collect.lines)


def test_messages_are_counted_by_outcome(tmp_path: Path) -> None:
    """``skycast_websocket_messages_total{outcome}``: one per answered message, ok or error."""
    thread = ServerThread(create_app(make_settings(tmp_path))).start()
    try:
        sid = _session(thread)
        with connect(
            _ws(thread, f"/v1/sessions/{sid}/stream"), additional_headers=AUTH, open_timeout=10
        ) as ws:
            for text in (json.dumps(slot_body(1)), "{not json", json.dumps(slot_body(2))):
                ws.send(text)
                ws.recv(timeout=15)
        metrics = httpx.get(f"{thread.url}/metrics", headers=AUTH).text
    finally:
        thread.stop()
    assert 'skycast_websocket_messages_total{outcome="ok"} 2.0' in metrics
    assert 'skycast_websocket_messages_total{outcome="error"} 1.0' in metrics
