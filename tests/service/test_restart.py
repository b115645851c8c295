"""``skycast serve`` as a subprocess (the deployment entry point): killed mid-session, restarted,
the session continues where it was and the stored plan is still there."""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

import httpx

from tests.service.conftest import AUTH, TOKEN, paper_request, session_request, slot_body
from tests.utils.serve import start_serve, stop_process


def _start(tmp_path: Path) -> tuple[subprocess.Popen[str], str]:
    env = dict(
        os.environ,
        SKYCAST_DATABASE_URL=f"sqlite:///{tmp_path / 'db.sqlite'}",
        SKYCAST_API_TOKEN=TOKEN,
        SKYCAST_PLAN_WORKERS="1",
        SKYCAST_SLOT_WORKERS="1",
    )
    return start_serve(env, tmp_path)


def test_restart_mid_session_loses_nothing(tmp_path: Path) -> None:
    process, url = _start(tmp_path)
    try:
        plan = httpx.post(f"{url}/v1/plans", json=paper_request(), headers=AUTH, timeout=60).json()
        sid = httpx.post(f"{url}/v1/sessions", json=session_request(6), headers=AUTH).json()["id"]
        before = [
            httpx.post(
                f"{url}/v1/sessions/{sid}/slots", json=slot_body(n), headers=AUTH, timeout=30
            ).json()
            for n in (1, 2, 3)
        ]
    finally:
        stop_process(process, signal.SIGKILL)  # no graceful shutdown: answered means committed
    process, url = _start(tmp_path)
    try:
        history = httpx.get(f"{url}/v1/sessions/{sid}", headers=AUTH).json()
        assert history["slot"] == 3
        assert history["breaking_points_m"][1:] == [d["breaking_point_m"] for d in before]
        replay = httpx.post(f"{url}/v1/sessions/{sid}/slots", json=slot_body(3), headers=AUTH)
        assert replay.json() == before[-1]
        for n in (4, 5, 6):
            response = httpx.post(
                f"{url}/v1/sessions/{sid}/slots", json=slot_body(n), headers=AUTH, timeout=30
            )
            assert response.status_code == 200, response.text
        assert response.json()["breaking_point_m"] == [40.0, 0.0]
        stored = httpx.get(f"{url}/v1/plans/{plan['id']}", headers=AUTH)
        assert (
            stored.status_code == 200
            and stored.json()["breaking_points_m"] == plan["breaking_points_m"]
        )
    finally:
        graceful = stop_process(process, signal.SIGTERM)
    # uvicorn shuts down (lifespan, workers) and then re-raises SIGTERM by design.
    assert graceful and process.returncode in (0, -signal.SIGTERM)
