"""The routes the dashboard adds: its static files, the session list, the plan's request,
the session event feed (server-sent events, same process and across replicas) and the
vehicle's local position."""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from service.api.app import create_app
from service.api.routes.ui import plotly_js, plotly_version
from service.api.routes.vehicles import local_position_m
from service.api.server import ServerThread
from service.db import UploadRecord
from service.settings import Settings
from service.ui import STATIC_DIR
from tests.service.conftest import (
    AUTH,
    TOKEN,
    AsgiClient,
    make_settings,
    paper_request,
    session_request,
    slot_body,
)


def test_plotly_js_is_installed_with_the_plotly_package() -> None:
    path = plotly_js()
    assert path.parts[-3:] == ("plotly", "package_data", "plotly.min.js")
    assert path.stat().st_size > 1_000_000
    assert "plotly.js v" in path.read_text(encoding="utf-8")[:200]


def test_the_page_loads_nothing_from_outside(api: AsgiClient) -> None:
    page = api.get("/ui/")
    assert page.status_code == 200
    own = page.text + "".join(p.read_text() for p in STATIC_DIR.iterdir() if p.is_file())
    assert not re.search(r"(?i)(src|href)\s*=\s*[\"']?(https?:)?//", own)
    assert not re.search(r"(?i)\bhttps?://", own)
    assert f"vendor/plotly-{plotly_version()}.min.js" in page.text


def test_assets_have_caching_headers(api: AsgiClient) -> None:
    page = api.get("/ui/")
    assert page.headers["cache-control"] == "no-cache"
    again = api.get("/ui/", headers={"If-None-Match": page.headers["etag"]})
    assert again.status_code == 304
    script = api.get("/ui/static/app.js")
    assert script.status_code == 200 and script.headers["cache-control"] == "no-cache"
    assert (
        api.get("/ui/static/app.js", headers={"If-None-Match": script.headers["etag"]}).status_code
        == 304
    )
    vendor = api.get(f"/ui/vendor/plotly-{plotly_version()}.min.js")
    assert vendor.status_code == 200
    assert vendor.headers["cache-control"] == "public, max-age=31536000, immutable"
    assert vendor.headers["content-type"].startswith("text/javascript")
    assert api.get("/ui/vendor/plotly-0.0.1.min.js").status_code == 404
    assert api.get("/ui/static/index.html").status_code == 404


def test_root_redirects_to_the_page_and_the_page_needs_no_token(api: AsgiClient) -> None:
    for path in ("/", "/ui"):
        response = api.request("GET", path, headers={"Authorization": ""})
        assert response.status_code == 307 and response.headers["location"] == "/ui/"
    assert api.get("/ui/", headers={"Authorization": ""}).status_code == 200
    example = api.get("/ui/examples/paper.json", headers={"Authorization": ""})
    assert example.json() == paper_request() | {"solver": {"method": "global"}}
    assert api.get("/ui/examples/nope.json").status_code == 404


def test_ui_routes_stay_out_of_the_openapi_document(api: AsgiClient) -> None:
    paths = api.get("/openapi.json").json()["paths"]
    assert not [p for p in paths if p.startswith("/ui") or p == "/"]
    assert "/v1/sessions/{session_id}/events" in paths
    assert "/v1/plans/{plan_id}/request" in paths
    assert "get" in paths["/v1/sessions"]


def test_a_plan_serves_its_request(api: AsgiClient) -> None:
    request = paper_request()
    plan = api.post("/v1/plans", json=request, timeout=120).json()
    stored = api.get(f"/v1/plans/{plan['id']}/request")
    assert stored.status_code == 200 and stored.json() == request
    assert api.get("/v1/plans/nope/request").status_code == 404
    assert (
        api.get(f"/v1/plans/{plan['id']}/request", headers={"Authorization": ""}).status_code == 401
    )


def test_active_sessions_are_listed_newest_first_and_paged(tmp_path: Path) -> None:
    client = AsgiClient(make_settings(tmp_path), headers=AUTH)
    try:
        ids = [client.post("/v1/sessions", json=session_request(3)).json()["id"] for _ in range(3)]
        client.post(f"/v1/sessions/{ids[1]}/slots", json=slot_body(1))
        client.delete(f"/v1/sessions/{ids[0]}")
        page = client.get("/v1/sessions?limit=1").json()
        assert [s["id"] for s in page["items"]] == [ids[2]]
        assert page["total"] == 2 and page["next_offset"] == 1
        rest = client.get("/v1/sessions?limit=5&offset=1").json()
        (second,) = rest["items"]
        assert second["id"] == ids[1] and second["slot"] == 1 and second["slots"] == 3
        assert second["status"] == "active" and second["groups"] == ["g1", "g2", "g3"]
        assert rest["next_offset"] is None
        assert client.get("/v1/sessions", headers={"Authorization": ""}).status_code == 401
    finally:
        client.close()


def events(response: httpx.Response) -> Iterator[tuple[str, dict[str, Any]]]:
    """Parse a server-sent event stream into (event, data) pairs."""
    name, data = "message", []
    for line in response.iter_lines():
        if line.startswith("event:"):
            name = line[6:].strip()
        elif line.startswith("data:"):
            data.append(line[5:].strip())
        elif line == "" and data:
            yield name, json.loads("\n".join(data))
            name, data = "message", []


@pytest.fixture
def replicas(
    server_factory: Callable[[Settings], ServerThread], tmp_path: Path
) -> tuple[ServerThread, ServerThread]:
    settings = make_settings(tmp_path)
    return server_factory(settings), server_factory(settings)


def test_the_event_feed_pushes_each_decision_from_any_replica(
    replicas: tuple[ServerThread, ServerThread],
) -> None:
    a, b = replicas
    sid = httpx.post(f"{a.url}/v1/sessions", json=session_request(3), headers=AUTH).json()["id"]
    first = httpx.post(f"{a.url}/v1/sessions/{sid}/slots", json=slot_body(1), headers=AUTH)
    answers = [first.json()]
    with (
        httpx.stream("GET", f"{a.url}/v1/sessions/{sid}/events", headers=AUTH, timeout=20) as on_a,
        httpx.stream("GET", f"{b.url}/v1/sessions/{sid}/events", headers=AUTH, timeout=20) as on_b,
    ):
        assert on_a.headers["content-type"].startswith("text/event-stream")
        feeds = [events(on_a), events(on_b)]
        for feed in feeds:
            kind, snapshot = next(feed)
            assert kind == "session" and snapshot["slot"] == 1
            assert snapshot["breaking_points_m"][1] == answers[0]["breaking_point_m"]
            assert snapshot["slot_groups"] == [slot_body(1)["groups"]]
            assert snapshot["min_rates_bps_hz"] == [0.25, 0.25, 0.25]
            assert snapshot["end_m"] == [40, 0] and snapshot["max_power_w"] == 2.0
        for n in (2, 3):
            # Slot 2 is decided by replica a, slot 3 by b: both feeds show both.
            url = (a if n == 2 else b).url
            started = time.monotonic()
            answer = httpx.post(
                f"{url}/v1/sessions/{sid}/slots", json=slot_body(n), headers=AUTH, timeout=30
            ).json()
            for feed in feeds:
                kind, decision = next(feed)
                assert kind == "decision"
                assert decision == answer | {"groups": slot_body(n)["groups"]}
            assert time.monotonic() - started < 10
        for feed in feeds:
            assert next(feed) == ("end", {"status": "complete"})
            assert next(feed, None) is None  # the stream closes


def test_the_event_feed_ends_when_the_session_is_deleted(tmp_path: Path) -> None:
    server = ServerThread(create_app(make_settings(tmp_path))).start()
    try:
        sid = httpx.post(f"{server.url}/v1/sessions", json=session_request(3), headers=AUTH).json()[
            "id"
        ]
        with httpx.stream(
            "GET", f"{server.url}/v1/sessions/{sid}/events", headers=AUTH, timeout=20
        ) as stream:
            feed = events(stream)
            assert next(feed)[0] == "session"
            httpx.delete(f"{server.url}/v1/sessions/{sid}", headers=AUTH)
            assert next(feed) == ("end", {"status": "ended"})
        gone = httpx.get(f"{server.url}/v1/sessions/{sid}/events", headers=AUTH)
        assert gone.status_code == 404 and gone.json()["error"] == "not_found"
        denied = httpx.get(f"{server.url}/v1/sessions/{sid}/events")
        assert denied.status_code == 401
    finally:
        server.stop()


def test_vehicle_position_in_the_frame_of_the_last_upload() -> None:
    origin = {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0}
    upload = UploadRecord("u", None, "uav1", "p", "verified", origin, {})  # type: ignore[arg-type]
    status = {
        "position": {
            "lat_deg": 47.397742 + 9e-5,
            "lon_deg": 8.545594,
            "alt_m": 513.0,
            "relative_alt_m": 25.0,
        }
    }
    east, north = local_position_m(status, upload) or (None, None)
    assert east == pytest.approx(0.0, abs=0.01) and north == pytest.approx(10.0, abs=0.05)
    assert local_position_m({"position": None}, upload) is None
    assert local_position_m(status, None) is None


def test_demo_drives_a_running_service_to_watch_on_its_dashboard(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from mavlink_bridge import MockAutopilot
    from service.cli import main

    monkeypatch.setenv("SKYCAST_API_TOKEN", TOKEN)
    with MockAutopilot(listen="tcp:127.0.0.1:0", speedup=20.0, boot_time_s=0.5) as mock:
        settings = make_settings(tmp_path, vehicles={"uav1": mock.connection})
        with ServerThread(create_app(settings)) as server:
            args = ["demo", "--url", server.url, "--slot-delay-s", "0", "--speedup", "20"]
            code = main([*args, "--json"])
            out = capsys.readouterr().out
            sessions = httpx.get(f"{server.url}/v1/sessions", headers=AUTH).json()["items"]
    assert code == 0
    report = json.loads(out[out.index("{") :])
    sid, live = report["online"]["session"], report["live"]["session"]
    assert f"{server.url}/ui/#/sessions/{sid}" in out
    assert f"{server.url}/ui/#/sessions/{live}" in out  # the live flight's session
    assert [(s["id"], s["slot"], s["status"]) for s in sessions] == [
        (live, 6, "complete"),
        (sid, 6, "complete"),
    ]
    assert report["live"]["state"] == "done" and report["live"]["vehicle"] == "uav1"
    assert report["flight"]["verified"] is True and report["flight"]["reached_items"] >= 7


def test_a_browser_websocket_sends_its_token_as_a_subprotocol(tmp_path: Path) -> None:
    import base64

    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    def protocol(token: str) -> Any:
        encoded = base64.urlsafe_b64encode(token.encode()).decode().rstrip("=")
        return f"skycast.bearer.{encoded}"

    with ServerThread(create_app(make_settings(tmp_path))) as server:
        sid = httpx.post(f"{server.url}/v1/sessions", json=session_request(3), headers=AUTH)
        url = server.url.replace("http://", "ws://") + f"/v1/sessions/{sid.json()['id']}/stream"
        with connect(url, subprotocols=["skycast", protocol(TOKEN)], open_timeout=10) as ws:
            assert ws.subprotocol == "skycast"  # the token protocol is never echoed
            ws.send(json.dumps(slot_body(1)))
            assert json.loads(ws.recv(timeout=30))["slot"] == 1
        with pytest.raises(InvalidStatus) as denied:
            connect(url, subprotocols=["skycast", protocol("wrong")], open_timeout=10)
        assert denied.value.response.status_code == 401
        with pytest.raises(InvalidStatus):
            connect(url, subprotocols=["skycast", "skycast.bearer.%%%"], open_timeout=10)
