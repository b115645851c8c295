"""``skycast serve`` as a real process: Ctrl-C and SIGTERM stop it and its workers, exit 0."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import pytest

from tests.service.conftest import paper_request

START_TIMEOUT_S = 120.0
#: uvicorn's grace for in-flight requests (5 s) plus the pools' 2 s, plus slack for a loaded box.
STOP_TIMEOUT_S = 30.0


def _start(tmp_path: Path, *extra: str) -> tuple[subprocess.Popen[str], str]:
    env = {
        **os.environ,
        "SKYCAST_DATABASE_URL": f"sqlite:///{tmp_path / 'skycast.db'}",
        "SKYCAST_PLAN_WORKERS": "1",
        "SKYCAST_SLOT_WORKERS": "1",
        "SKYCAST_API_TOKEN": "",
    }
    env.pop("SKYCAST_VEHICLES", None)
    process = subprocess.Popen(
        [sys.executable, "-m", "service", "serve", "--port", "0", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tmp_path,
        start_new_session=True,  # its own process group, as a terminal's foreground job
    )
    assert process.stdout is not None
    deadline = time.monotonic() + START_TIMEOUT_S
    url = ""
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        if not line:
            break
        if "serving on" in line:
            url = line.split("serving on ", 1)[1].split()[0]
            break
    assert url, process.stderr.read() if process.poll() is not None else "no start line"
    return process, url


def _children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry.name))
    return found


def _stop(process: subprocess.Popen[str], send: str) -> tuple[int, str]:
    if send == "ctrl-c":  # the terminal sends SIGINT to the whole foreground group
        os.killpg(process.pid, signal.SIGINT)
    elif send == "sigterm-group":  # a service manager stopping every process of the unit
        os.killpg(process.pid, signal.SIGTERM)
    else:
        process.send_signal(signal.SIGTERM)
    try:
        _, err = process.communicate(timeout=STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.communicate()
        pytest.fail(f"{send}: the service did not stop within {STOP_TIMEOUT_S:g} s")
    return process.returncode, err


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads worker processes from /proc")
@pytest.mark.parametrize("send", ["ctrl-c", "sigterm", "sigterm-group"])
def test_signals_stop_the_service_and_its_workers_quietly_with_exit_0(
    tmp_path: Path, send: str
) -> None:
    process, url = _start(tmp_path, "--mock-vehicle", "uav1")
    with urllib.request.urlopen(f"{url}/healthz", timeout=10) as response:
        assert response.status == 200
    workers = _children(process.pid)
    assert len(workers) >= 2  # one plan and one slot worker
    code, err = _stop(process, send)
    assert code == 0, err
    for noise in ("died", "EOFError", "Traceback", "error: interrupted", "exited unexpectedly"):
        assert noise not in err, err
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and any(Path(f"/proc/{w}").exists() for w in workers):
        time.sleep(0.05)
    for worker in workers:  # gone, not orphaned (a zombie entry would be reaped by init)
        status = Path(f"/proc/{worker}/status")
        assert not status.exists() or "zombie" in status.read_text(), worker


def test_an_in_flight_request_is_finished_or_cancelled_within_the_grace_time(
    tmp_path: Path,
) -> None:
    process, url = _start(tmp_path)
    request = paper_request()
    request["solver"] = {"method": "paper"}  # seconds of work
    outcome: dict[str, object] = {}

    def post() -> None:
        req = urllib.request.Request(
            f"{url}/v1/plans",
            data=json.dumps(request).encode(),
            headers={"Content-Type": "application/json"},
        )
        try:
            with urllib.request.urlopen(req, timeout=STOP_TIMEOUT_S) as response:
                outcome["status"] = response.status
        except urllib.error.HTTPError as exc:
            outcome["status"] = exc.code
        except OSError as exc:  # the connection closed by the stopping server
            outcome["error"] = repr(exc)

    client = threading.Thread(target=post)
    client.start()
    time.sleep(1.0)
    started = time.monotonic()
    code, err = _stop(process, "sigterm")
    client.join(STOP_TIMEOUT_S)
    assert code == 0, err
    assert time.monotonic() - started < STOP_TIMEOUT_S
    assert not client.is_alive()
    assert outcome.get("status") in (201, 503), outcome  # finished, or answered "retry"
    assert "Traceback" not in err and "died" not in err, err


ROOT = Path(__file__).resolve().parents[2]


def _make_run_ready() -> bool:
    """``make run`` would not reinstall first (the install stamp is up to date)."""
    if not (ROOT / ".venv" / ".installed-stamp").exists():
        return False
    try:
        probe = subprocess.run(
            ["make", "-q", ".venv/.installed-stamp"],
            cwd=ROOT,
            capture_output=True,
            timeout=30,
            check=False,
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return probe.returncode == 0


@pytest.mark.skipif(not _make_run_ready(), reason="needs make and an installed .venv")
def test_ctrl_c_on_make_run_is_quiet(tmp_path: Path) -> None:
    """The service under ``make run`` stops quietly: no "error: interrupted", no make "Error 130".

    GNU make itself, having received the terminal's SIGINT too, waits for its recipe
    (which exits 0) and then re-raises the signal on itself (``fatal_error_signal``), so
    make's own status is death by SIGINT, whatever the recipe did; it prints nothing.
    """
    env = {
        **os.environ,
        "SKYCAST_DATABASE_URL": f"sqlite:///{tmp_path / 'skycast.db'}",
        "SKYCAST_PLAN_WORKERS": "1",
        "SKYCAST_SLOT_WORKERS": "1",
    }
    process = subprocess.Popen(
        ["make", "--no-print-directory", "run", "PORT=0"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,
    )
    assert process.stdout is not None
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        if not line or "serving on" in line:
            break
    assert process.poll() is None, process.stderr.read() if process.stderr else ""
    code, err = _stop(process, "ctrl-c")
    assert code in (0, -signal.SIGINT), err
    for noise in ("Error", "interrupted", "Interrupt", "Traceback", "died"):
        assert noise not in err, err
