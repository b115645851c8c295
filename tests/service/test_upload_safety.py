"""Mission upload safety: never replace a flown mission or anchor one far from home silently."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from mavlink_bridge import MockAutopilot
from mavlink_bridge.mock import DEFAULT_HOME
from tests.service.conftest import AsgiClient, make_settings, paper_request

HOME = {"lat_deg": DEFAULT_HOME.lat_deg, "lon_deg": DEFAULT_HOME.lon_deg, "alt_m": 488.0}
FAR = {**HOME, "lat_deg": DEFAULT_HOME.lat_deg + 0.009}  # about 1 km north


@pytest.fixture
def mock() -> Iterator[MockAutopilot]:
    with MockAutopilot(listen="tcp:127.0.0.1:0", speedup=1.0, boot_time_s=0.5) as vehicle:
        yield vehicle


def _client(tmp_path: Path, mock: MockAutopilot, **overrides: object) -> tuple[AsgiClient, str]:
    settings = make_settings(tmp_path, vehicles={"uav1": mock.connection}, **overrides)
    client = AsgiClient(settings, headers={"Authorization": f"Bearer {settings.token}"})
    plan = client.post("/v1/plans", json=paper_request())
    assert plan.status_code == 201, plan.text
    deadline = time.monotonic() + 10
    while not client.get("/v1/vehicles/uav1").json()["connected"]:
        assert time.monotonic() < deadline, "the mock never answered"
        time.sleep(0.1)
    return client, str(plan.json()["id"])


def test_an_origin_far_from_home_is_409_naming_both_unless_allowed(
    tmp_path: Path, mock: MockAutopilot
) -> None:
    client, plan_id = _client(tmp_path, mock)
    try:
        url = "/v1/vehicles/uav1/mission"
        refused = client.post(url, json={"plan_id": plan_id, "origin": FAR}, timeout=60)
        assert refused.status_code == 409, refused.text
        body = refused.json()
        assert "1001 m from vehicle 'uav1''s home (47.3977420, 8.5455940, 488 m)" in (
            body["detail"]
        )
        assert "the origin (47.4067420, 8.5455940, 488 m)" in body["detail"]
        assert "SKYCAST_MAX_ORIGIN_OFFSET_M = 500 m" in body["detail"]
        assert '"allow_origin_offset": true' in body["detail"]
        assert mock.mission() == []  # nothing was sent
        allowed = client.post(
            url,
            json={"plan_id": plan_id, "origin": FAR, "allow_origin_offset": True},
            timeout=60,
        )
        assert allowed.status_code == 200, allowed.text
        assert allowed.json()["origin_home_offset_m"] == pytest.approx(1001, abs=1)
        near = client.post(url, json={"plan_id": plan_id, "origin": HOME}, timeout=60)
        assert near.status_code == 200 and near.json()["origin_home_offset_m"] < 1
    finally:
        client.close()


def test_the_offset_limit_is_a_setting(tmp_path: Path, mock: MockAutopilot) -> None:
    client, plan_id = _client(tmp_path, mock, max_origin_offset_m=2000.0)
    try:
        answer = client.post(
            "/v1/vehicles/uav1/mission", json={"plan_id": plan_id, "origin": FAR}, timeout=60
        )
        assert answer.status_code == 200, answer.text
    finally:
        client.close()


def test_uploading_to_a_vehicle_flying_a_mission_is_409_unless_replace_active(
    tmp_path: Path, mock: MockAutopilot
) -> None:
    client, plan_id = _client(tmp_path, mock)
    try:
        url = "/v1/vehicles/uav1/mission"
        first = client.post(url, json={"plan_id": plan_id, "origin": HOME}, timeout=60)
        assert first.status_code == 200, first.text
        started = client.post("/v1/vehicles/uav1/start", timeout=60)
        assert started.status_code == 200, started.text
        deadline = time.monotonic() + 10
        while client.get("/v1/vehicles/uav1").json()["mode"] != "AUTO":
            assert time.monotonic() < deadline, "the mock never entered AUTO"
            time.sleep(0.1)
        flown = mock.mission()
        refused = client.post(url, json={"plan_id": plan_id, "origin": HOME}, timeout=60)
        assert refused.status_code == 409, refused.text
        assert "armed and flying a mission in AUTO" in refused.json()["detail"]
        assert '"replace_active": true' in refused.json()["detail"]
        assert mock.mission() == flown
        replaced = client.post(
            url, json={"plan_id": plan_id, "origin": HOME, "replace_active": True}, timeout=60
        )
        assert replaced.status_code == 200, replaced.text
        assert replaced.json()["verified"] is True
    finally:
        client.close()
