"""``skycast serve`` as a subprocess (the deployment entry point), for the tests that kill it."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

URL = re.compile(r"serving on (http://\S+)")


def start_serve(
    env: Mapping[str, str], cwd: Path, extra_args: Sequence[str] = (), timeout_s: float = 90.0
) -> tuple[subprocess.Popen[str], str]:
    """Start ``skycast serve`` on a free loopback port; wait (at most ``timeout_s``) for the
    URL it prints (the tests and the benches that kill it share this)."""
    process = subprocess.Popen(
        [sys.executable, "-m", "service", "serve", "--host", "127.0.0.1", "--port", "0",
         "--log-level", "warning", *extra_args],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=dict(env),
        cwd=cwd,
    )  # fmt: skip
    deadline = time.monotonic() + timeout_s
    assert process.stdout is not None
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        if not line and process.poll() is not None:
            break
        match = URL.search(line)
        if match:
            return process, match.group(1)
    process.kill()
    raise AssertionError("skycast serve did not print its URL")


def stop_process(process: subprocess.Popen[str], sig: int) -> bool:
    """Send ``sig``; True when the process exited by itself within 20 s (else it is killed)."""
    process.send_signal(sig)
    try:
        process.wait(timeout=20)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait(timeout=10)
        return False
    return True
