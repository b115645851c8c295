"""Wall sessions over the API (in-process app, real SQLite file, the scheduler running)."""

from __future__ import annotations

import base64
import json
import time
from collections.abc import Iterator
from datetime import UTC, datetime
from typing import Any

import pytest

from tests.service.conftest import (
    AUTH,
    TOKEN,
    AsgiClient,
    make_settings,
    session_request,
    slot_body,
)
from tests.service.feeds.helpers import geodetic, user_positions, wait_until, wall_session
from tests.service.feeds.test_adapters import FORWARD, TRACCAR_CLIENT_9


@pytest.fixture(scope="module")
def wall_api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[AsgiClient]:
    settings = make_settings(tmp_path_factory.mktemp("wall"), clock_poll_s=0.05)
    client = AsgiClient(settings, headers=AUTH)
    yield client
    client.close()


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"origin": None}, "origin"),
        ({"roster": [{"user": "x", "group": "nope"}]}, "roster[0].group"),
        (
            {"roster": [{"user": "x", "group": "g1"}, {"user": "x", "group": "g2"}]},
            "roster[1].user",
        ),
        ({"unknown_users": "g9"}, "unknown_users"),
        ({"roster": [], "unknown_users": "ignore"}, "roster"),
        ({"start_at": "2001-01-01T00:00:00Z", "lead_s": None}, "start_at"),
        ({"start_at": "tomorrow", "lead_s": None}, "start_at"),
        ({"start_at": "9999-01-01T00:00:00Z", "lead_s": None}, "start_at"),
        ({"lead_s": 1e300}, "lead_s"),
        ({"clock": "client"}, "clock_speedup"),
        ({"clock": "sundial"}, "clock"),
    ],
)
def test_wall_session_settings_are_checked_naming_the_field(
    wall_api: AsgiClient, change: dict[str, Any], field: str
) -> None:
    body = wall_session()
    for key, value in change.items():
        if value is None:
            body.pop(key)
        else:
            body[key] = value
    response = wall_api.post("/v1/sessions", json=body)
    assert response.status_code == 422, response.text
    assert response.json()["field"] == field


def test_a_client_session_stores_exactly_what_it_stored_before(wall_api: AsgiClient) -> None:
    body = session_request()
    created = wall_api.post("/v1/sessions", json={**body, "clock": "client"}).json()
    before = wall_api.post("/v1/sessions", json=body).json()
    assert "clock" not in created
    repo = wall_api.app.state.skycast.repo
    assert repo.get_session(created["id"]).config == repo.get_session(before["id"]).config
    assert (
        wall_api.post(f"/v1/sessions/{created['id']}/slots", json=slot_body(1)).status_code == 200
    )


def _report_all(client: AsgiClient, session_id: str, geodetic_form: bool) -> dict[str, Any]:
    positions = []
    for user, position in user_positions().items():
        if geodetic_form:
            lat, lon = geodetic(position)
            positions.append({"user": user, "lat": lat, "lon": lon, "accuracy_m": 4.0})
        else:
            positions.append({"user": user, "position_m": position, "time": time.time()})
    response = client.post(f"/v1/sessions/{session_id}/positions", json={"positions": positions})
    assert response.status_code == 200, response.text
    return response.json()


def test_a_wall_session_decides_every_slot_at_its_deadline_from_reported_positions(
    wall_api: AsgiClient,
) -> None:
    created = wall_api.post("/v1/sessions", json=wall_session(slots=4)).json()
    sid = created["id"]
    assert created["clock"]["next_slot"] == 1 and created["clock"]["slot_s"] == pytest.approx(
        10 / 4 / 4.0
    )
    answer = _report_all(wall_api, sid, geodetic_form=True)
    assert answer == {"taken": 15, "rejected": []}
    # By hand: 409 with a reason, whatever the body.
    refused = wall_api.post(f"/v1/sessions/{sid}/slots", json=slot_body(1))
    assert refused.status_code == 409 and "own clock" in refused.json()["detail"]

    def complete() -> bool:
        _report_all(wall_api, sid, geodetic_form=False)
        return wall_api.get(f"/v1/sessions/{sid}").json()["status"] == "complete"

    assert wait_until(complete, timeout_s=20, step_s=0.2)
    history = wall_api.get(f"/v1/sessions/{sid}").json()
    assert len(history["breaking_points_m"]) == 5
    view = wall_api.get(f"/v1/sessions/{sid}/feed").json()
    assert [s["slot"] for s in view["slots"]] == [1, 2, 3, 4]
    for record in view["slots"]:
        assert len(record["used"]) == 15 and record["absent"] == []
        assert all(0 <= u["age_s"] < 3 for u in record["used"])
        assert 0 <= record["late_s"] < 1.0
    assert view["clock"]["next_slot"] is None
    assert all(u["fresh"] for u in view["users"])
    east, north = view["users"][0]["position_m"]
    assert [east, north] == pytest.approx(user_positions()[view["users"][0]["user"]], abs=1e-3)
    # The decision's stored body names the users each group had.
    decided = wall_api.app.state.skycast.repo.decisions_after(
        wall_api.app.state.skycast.repo.get_session(sid).pk, 0
    )
    assert [len(g["users"]) for g in decided[0][1]["groups"]] == [5, 5, 5]


def test_users_who_stop_reporting_are_absent_and_the_session_goes_on(
    wall_api: AsgiClient,
) -> None:
    sid = wall_api.post("/v1/sessions", json=wall_session(slots=3, max_age_s=0.6)).json()["id"]
    _report_all(wall_api, sid, geodetic_form=False)  # once, then silence

    assert wait_until(
        lambda: wall_api.get(f"/v1/sessions/{sid}").json()["status"] == "complete", 15
    )
    slots = wall_api.get(f"/v1/sessions/{sid}/feed").json()["slots"]
    assert len(slots[0]["used"]) == 15
    assert slots[-1]["used"] == [] and {a["reason"] for a in slots[-1]["absent"]} == {"stale"}
    users = wall_api.get(f"/v1/sessions/{sid}/feed").json()["users"]
    assert not any(u["fresh"] for u in users) and users[0]["reason"] == "stale"


def test_positions_report_why_each_one_was_not_taken(wall_api: AsgiClient) -> None:
    body = wall_session(slots=2, speedup=0.1, max_age_s=30.0)  # slots far away
    sid = wall_api.post("/v1/sessions", json=body).json()["id"]
    now = time.time()
    answer = wall_api.post(
        f"/v1/sessions/{sid}/positions",
        json={
            "positions": [
                {"user": "g1-u1", "position_m": [1, 2], "time": now},
                {"user": "stranger", "position_m": [1, 2]},
                {"user": "g1-u2", "position_m": [1, 2], "time": now - 60},
                {"user": "g1-u3", "position_m": [1, 2], "time": now + 30},
                {"user": "g1-u4", "position_m": [1, 2], "time": now + 2},  # within the 5 s skew
                {"user": "g1-u5", "lat": 200, "lon": 2},
            ]
        },
    ).json()
    assert answer["taken"] == 2
    assert [(r["index"], r["kind"], r["field"]) for r in answer["rejected"]] == [
        (1, "unknown_user", "positions[1].user"),
        (2, "stale", "positions[2].time"),
        (3, "future", "positions[3].time"),
        (5, "bad_field", "positions[5].lat"),
    ]
    bad = wall_api.post(f"/v1/sessions/{sid}/positions", json={"points": []})
    assert bad.status_code == 422 and bad.json()["field"] == "points"


def _basic(password: str, user: str = "phone") -> dict[str, str]:
    token = base64.b64encode(f"{user}:{password}".encode()).decode()
    return {"Authorization": f"Basic {token}"}


def test_feed_routes_take_the_token_as_basic_password_and_store_nothing_without_it(
    wall_api: AsgiClient,
) -> None:
    repo = wall_api.app.state.skycast.repo
    message = {
        "_type": "location",
        "lat": 48.85,
        "lon": 2.35,
        "tst": int(time.time()),
        "acc": 9,
        "batt": 50,
        "tid": "zz",
    }
    headers = {"X-Limit-U": "zed", "X-Limit-D": "phone"}
    wrong = wall_api.post(
        "/v1/feeds/owntracks", json=message, headers={**headers, **_basic("wrong")}
    )
    assert wrong.status_code == 401
    assert repo.positions.latest(["zed/phone"]) == []
    ok = wall_api.post("/v1/feeds/owntracks", json=message, headers={**headers, **_basic(TOKEN)})
    assert (ok.status_code, ok.json()) == (200, [])
    assert repo.positions.latest(["zed/phone"])[0].accuracy_m == 9
    by_query = wall_api.post(
        "/v1/feeds/owntracks?u=amy&d=tab", json=message, headers=_basic(TOKEN, user="amy")
    )
    assert (by_query.status_code, by_query.json()) == (200, [])
    assert [f.user for f in repo.positions.latest(["amy/tab"])] == ["amy/tab"]
    lwt = wall_api.post("/v1/feeds/owntracks", json={"_type": "lwt"}, headers={**headers})
    assert (lwt.status_code, lwt.json()) == (200, [])  # not a position: ignored
    query = wall_api.get(
        "/v1/feeds/osmand",
        params={
            "id": "osm-1",
            "lat": "48.1",
            "lon": "2.2",
            "timestamp": str(int(time.time())),
            "batt": "80",
            "bearing": "3",
        },
        headers=_basic(TOKEN),
    )
    assert query.status_code == 200, query.text
    form = wall_api.post(
        "/v1/feeds/osmand",
        content=b"id=osm-2&lat=48.2&lon=2.3&speed=2",
        headers={"Content-Type": "application/x-www-form-urlencoded", **_basic(TOKEN)},
    )
    assert form.status_code == 200, form.text
    bad = wall_api.get("/v1/feeds/osmand", params={"id": "osm-3", "lat": "north", "lon": "2"})
    assert bad.status_code == 422 and bad.json()["field"] == "lat"
    future = wall_api.get(
        "/v1/feeds/osmand",
        params={"id": "osm-4", "lat": "1", "lon": "2", "timestamp": str(int(time.time()) + 3600)},
    )
    assert future.status_code == 422 and future.json()["field"] == "timestamp"
    assert {f.user for f in repo.positions.latest(["osm-1", "osm-2", "osm-3", "osm-4"])} == {
        "osm-1",
        "osm-2",
    }
    forwarded = json.loads(json.dumps(FORWARD))
    forwarded["position"]["fixTime"] = datetime.now(UTC).isoformat()
    bearer = wall_api.post("/v1/feeds/traccar", json=forwarded)  # the usual Bearer header
    assert (bearer.status_code, bearer.json()["user"]) == (200, "352093081234567")
    client9 = json.loads(json.dumps(TRACCAR_CLIENT_9))
    client9["location"]["timestamp"] = datetime.now(UTC).isoformat()
    posted = wall_api.post("/v1/feeds/osmand", json=client9, headers=_basic(TOKEN))
    assert (posted.status_code, posted.json()["user"]) == (200, "48241179")
    invalid = wall_api.post("/v1/feeds/traccar", json={**forwarded, "device": {"name": "x"}})
    assert invalid.status_code == 422 and invalid.json()["field"] == "device.uniqueId"
    assert {f.user for f in repo.positions.latest(["352093081234567", "48241179"])} == {
        "352093081234567",
        "48241179",
    }
    no_token = wall_api.request("POST", "/v1/feeds/traccar", json={}, headers={"Authorization": ""})
    assert no_token.status_code == 401
