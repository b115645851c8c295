"""Two ``skycast serve`` replicas on one database file: one decides each deadline; when
the deciding one is SIGKILLed, the other decides the next deadline within one slot; a
restarted one loses no stored position and decides no slot twice."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.service.conftest import AUTH, TOKEN, AsgiClient, make_settings
from tests.service.feeds.helpers import user_positions, wait_until, wall_session
from tests.utils.serve import start_serve, stop_process

NAMES = ("first", "second")


def _report(client: httpx.Client, sid: str) -> None:
    positions = [
        {"user": u, "position_m": p, "time": time.time()} for u, p in user_positions().items()
    ]
    client.post(f"/v1/sessions/{sid}/positions", json={"positions": positions})


def _serve(tmp_path: Path, name: str) -> tuple[subprocess.Popen[str], str]:
    cwd = tmp_path / name
    cwd.mkdir()
    env = dict(
        os.environ,
        SKYCAST_DATABASE_URL=f"sqlite:///{tmp_path / 'shared.sqlite'}",
        SKYCAST_API_TOKEN=TOKEN,
        SKYCAST_PLAN_WORKERS="1",
        SKYCAST_SLOT_WORKERS="1",
        SKYCAST_VEHICLES="{}",
        SKYCAST_CLOCK_POLL_S="0.05",
    )
    return start_serve(env, cwd)


def _status(client: httpx.Client, sid: str) -> dict[str, Any]:
    return dict(client.get(f"/v1/sessions/{sid}").json())


@pytest.mark.timeout(400)
def test_a_killed_replicas_next_deadline_is_decided_by_the_other_within_one_slot(
    tmp_path: Path,
) -> None:
    processes: dict[str, subprocess.Popen[str]] = {}
    urls: dict[str, str] = {}
    try:
        # Both start at once (a start is tens of seconds on a loaded host: the workers warm up).
        with ThreadPoolExecutor(2) as pool:
            started = dict(zip(NAMES, pool.map(lambda n: _serve(tmp_path, n), NAMES), strict=True))
        for name, (process, url) in started.items():
            processes[name], urls[name] = process, url
        clients = {n: httpx.Client(base_url=u, headers=AUTH, timeout=30) for n, u in urls.items()}
        body = wall_session(slots=8, speedup=1.0, lead_s=2.0)  # slots of 1.25 s
        sid = clients["first"].post("/v1/sessions", json=body).json()["id"]
        assert wait_until(
            lambda: (_report(clients["second"], sid), _status(clients["second"], sid)["slot"] >= 2)[
                1
            ],
            40,
            step_s=0.2,
        )
        owner = clients["second"].get(f"/v1/sessions/{sid}/feed").json()["clock"]["lease"]["owner"]
        pid = int(owner.split(":")[1])  # host:pid:tail
        holder = next(n for n, p in processes.items() if p.pid == pid)
        survivor = clients["second" if holder == "first" else "first"]
        stop_process(processes.pop(holder), signal.SIGKILL)  # its lease stays, unrenewed
        clients.pop(holder).close()
        killed_at_slot = _status(survivor, sid)["slot"]
        assert killed_at_slot < 8, "the session ended before the kill"
        assert wait_until(
            lambda: (_report(survivor, sid), _status(survivor, sid)["status"] == "complete")[1],
            60,
            step_s=0.2,
        )
        view = survivor.get(f"/v1/sessions/{sid}/feed").json()
        records = view["slots"]
        assert [r["slot"] for r in records] == list(range(1, 9))
        slot_s = 10 / 8
        after = records[killed_at_slot:]
        assert all(r["late_s"] < slot_s for r in after), [r["late_s"] for r in after]
        assert view["clock"]["lease"]["finished"]
        assert view["clock"]["lease"]["owner"] != owner
        stop_process(processes.pop("first" if holder == "second" else "second"), signal.SIGKILL)
        # A restarted replica (in process: as fast to start): every stored position is
        # there, no slot is decided again.
        settings = make_settings(
            tmp_path, clock_poll_s=0.05, database_url=f"sqlite:///{tmp_path / 'shared.sqlite'}"
        )
        restarted = AsgiClient(settings, headers=AUTH)
        try:
            repo = restarted.app.state.skycast.repo
            assert len(repo.positions.latest(list(user_positions()))) == 15
            time.sleep(0.5)
            again = restarted.get(f"/v1/sessions/{sid}/feed").json()["slots"]
            assert again == records  # every slot once, nothing re-decided
        finally:
            restarted.close()
        for client in clients.values():
            client.close()
    finally:
        for process in processes.values():
            stop_process(process, signal.SIGTERM)
