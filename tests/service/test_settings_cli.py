"""Settings from the environment, the dependency override, metrics, and the ``serve`` command."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest
from sqlalchemy import text

from service.api.app import create_app, resolve_settings
from service.cli import build_parser, main
from service.db import make_engine
from service.settings import Settings, get_settings
from tests.service.conftest import AsgiClient, make_settings, paper_request


def test_settings_come_from_skycast_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SKYCAST_API_TOKEN", "s3cret")
    monkeypatch.setenv("SKYCAST_DATABASE_URL", "sqlite:///x.db")
    monkeypatch.setenv("SKYCAST_VEHICLES", '{"uav1": "tcp:127.0.0.1:5760"}')
    monkeypatch.setenv("SKYCAST_MAX_SLOTS", "50")
    monkeypatch.setenv("SKYCAST_CORS_ORIGINS", '["http://localhost:3000"]')
    settings = Settings()
    assert settings.token == "s3cret"
    assert settings.database_url == "sqlite:///x.db"
    assert settings.vehicles == {"uav1": "tcp:127.0.0.1:5760"}
    assert settings.max_slots == 50 and settings.cors_origins == ["http://localhost:3000"]
    assert "s3cret" not in repr(settings)


def test_defaults_sqlite_under_var_cors_off_blank_token_is_none(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("SKYCAST_API_TOKEN", "  ")
    settings = Settings(_env_file=None)
    assert settings.database_url == "sqlite:///./var/skycast.db"
    assert settings.token is None and settings.cors_origins == []
    assert settings.loopback_only
    assert not Settings(host="0.0.0.0").loopback_only
    assert Settings(host="::1").loopback_only


def test_get_settings_is_the_overridable_dependency(tmp_path: Path) -> None:
    app = create_app()
    chosen = make_settings(tmp_path, max_slots=3)
    app.dependency_overrides[get_settings] = lambda: chosen
    assert resolve_settings(app) is chosen


def test_cors_is_off_by_default_and_on_when_configured(tmp_path: Path) -> None:
    plain = AsgiClient(make_settings(tmp_path / "a", api_token=None))
    try:
        response = plain.get("/healthz", headers={"Origin": "http://example.org"})
        assert "access-control-allow-origin" not in response.headers
    finally:
        plain.close()
    cors = AsgiClient(
        make_settings(tmp_path / "b", api_token=None, cors_origins=["http://example.org"])
    )
    try:
        response = cors.get("/healthz", headers={"Origin": "http://example.org"})
        assert response.headers["access-control-allow-origin"] == "http://example.org"
    finally:
        cors.close()


def test_metrics_have_route_templates_and_solve_times(api: AsgiClient) -> None:
    plan = api.post("/v1/plans", json=paper_request()).json()
    api.get(f"/v1/plans/{plan['id']}")
    text = api.get("/metrics").text
    assert 'route="/v1/plans/{plan_id}"' in text and plan["id"] not in text
    assert 'skycast_solve_duration_seconds_count{kind="plan",method="asm"}' in text
    assert 'skycast_solves_total{kind="plan",outcome="ok"}' in text


def test_openapi_lists_every_contract_route(api: AsgiClient) -> None:
    paths = api.get("/openapi.json").json()["paths"]
    for path in (
        "/v1/plans",
        "/v1/plans/{plan_id}",
        "/v1/plans/{plan_id}/mission",
        "/v1/sessions",
        "/v1/sessions/{session_id}",
        "/v1/sessions/{session_id}/slots",
        "/v1/vehicles",
        "/v1/vehicles/{name}",
        "/v1/vehicles/{name}/mission",
        "/v1/vehicles/{name}/start",
        "/healthz",
        "/readyz",
        "/metrics",
    ):
        assert path in paths, path
    assert api.get("/docs").status_code == 200


def test_serve_is_registered_with_host_and_port() -> None:
    args = build_parser().parse_args(["serve", "--host", "127.0.0.1", "--port", "0"])
    assert isinstance(args, argparse.Namespace)
    assert args.host == "127.0.0.1" and args.port == 0 and callable(args.handler)


def test_serve_reports_a_bad_setting_in_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("SKYCAST_VEHICLES", "not json")
    assert main(["serve", "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("error: SKYCAST_VEHICLES: not valid JSON: Expecting value at line 1")


def test_demo_plans_runs_online_uploads_and_flies(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--json", "--speedup", "20"]) == 0
    out = capsys.readouterr().out
    report = json.loads(out[out.index("{") :])
    assert report["plan"]["total_rate_bps_hz"] > 0
    assert report["online"]["reached_end"] is True and report["online"]["slots"] == 6
    assert report["flight"]["verified"] is True
    assert report["flight"]["reached_items"] >= 7


def test_sqlite_file_is_wal_with_the_configured_synchronous(tmp_path: Path) -> None:
    for mode, code in (("NORMAL", 1), ("FULL", 2)):
        engine = make_engine(f"sqlite:///{tmp_path / 'var' / mode}.db", sqlite_synchronous=mode)
        with engine.connect() as conn:
            assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
            assert conn.execute(text("PRAGMA synchronous")).scalar() == code
        engine.dispose()
    assert (tmp_path / "var").is_dir()  # the directory is made


@pytest.mark.parametrize(
    ("variable", "value", "message"),
    [
        ("SKYCAST_VEHICLES", '{"uavx": "tpc:127.0.0.1:1"}', "SKYCAST_VEHICLES: vehicle 'uavx': "),
        ("SKYCAST_VEHICLES", '{"uav1": "tcp:127.0.0.1:70000"}', "SKYCAST_VEHICLES: vehicle 'uav1'"),
        ("SKYCAST_VEHICLES", '{"uav1": tcp}', "SKYCAST_VEHICLES: not valid JSON: Expecting value"),
        ("SKYCAST_VEHICLES", '["tcp:127.0.0.1:1"]', "SKYCAST_VEHICLES: Input should be"),
        ("SKYCAST_PORT", "eighty", "SKYCAST_PORT: Input should be a valid integer"),
        ("SKYCAST_MAX_SLOTS", "0", "SKYCAST_MAX_SLOTS: Input should be greater than"),
        ("SKYCAST_CORS_ORIGINS", "http://x", "SKYCAST_CORS_ORIGINS: not valid JSON"),
        ("SKYCAST_SQLITE_SYNCHRONOUS", "OFF", "SKYCAST_SQLITE_SYNCHRONOUS: String should match"),
        ("SKYCAST_MEMORY_BUDGET_MB", "-1", "SKYCAST_MEMORY_BUDGET_MB: Input should be greater"),
        ("SKYCAST_MAX_ORIGIN_OFFSET_M", "far", "SKYCAST_MAX_ORIGIN_OFFSET_M: Input should be"),
        ("SKYCAST_DATABASE_URL", "not a url", "SKYCAST_DATABASE_URL: not a database URL"),
    ],
)
def test_serve_checks_every_setting_before_it_listens(
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    variable: str,
    value: str,
    message: str,
) -> None:
    monkeypatch.setenv(variable, value)
    bound: list[object] = []
    monkeypatch.setattr("service.api.server.bind", lambda *a: bound.append(a))
    assert main(["serve", "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert err.startswith(f"error: {message}"), err
    assert not bound  # refused before it listens


def test_a_bad_vehicle_setting_in_the_api_is_500_misconfigured_logged_once(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    settings = make_settings(tmp_path, vehicles={"uavx": "tpc:127.0.0.1:1"})
    client = AsgiClient(settings, headers={"Authorization": f"Bearer {settings.token}"})
    try:
        plan_id = client.post("/v1/plans", json=paper_request()).json()["id"]
        origin = {"lat_deg": 47.4, "lon_deg": 8.5, "alt_m": 488.0}
        with caplog.at_level("ERROR", logger="skycast.errors"):
            for _ in range(2):
                response = client.post(
                    "/v1/vehicles/uavx/mission", json={"plan_id": plan_id, "origin": origin}
                )
                assert response.status_code == 500, response.text
                body = response.json()
                assert body["error"] == "misconfigured" and "field" not in body
                assert body["detail"].startswith("SKYCAST_VEHICLES: vehicle 'uavx'")
        logged = [r for r in caplog.records if "SKYCAST_VEHICLES" in r.getMessage()]
        assert len(logged) == 1
    finally:
        client.close()
