"""``skycast mock-autopilot --vehicles K``: K vehicles, system ids 1..K, a port each."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
from pymavlink import mavutil

from service.cli import CliError, main
from service.cli.mock_autopilot import _listen_of


def test_listen_of_adds_the_index_to_the_port_and_keeps_port_zero() -> None:
    assert _listen_of("tcp:127.0.0.1:5760", 0) == "tcp:127.0.0.1:5760"
    assert _listen_of("tcp:127.0.0.1:5760", 2) == "tcp:127.0.0.1:5762"
    assert _listen_of("udp:127.0.0.1:0", 3) == "udp:127.0.0.1:0"
    with pytest.raises(CliError, match="--vehicles"):
        _listen_of("tcp:127.0.0.1:65535", 1)


def test_three_vehicles_each_with_its_own_port_and_system_id() -> None:
    args = [sys.executable, "-m", "service", "mock-autopilot", "--vehicles", "3",
            "--listen", "tcp:127.0.0.1:0", "--boot-time-s", "0", "--duration-s", "60"]  # fmt: skip
    process = subprocess.Popen(args, stderr=subprocess.PIPE, text=True)
    try:
        assert process.stderr is not None
        lines = [process.stderr.readline() for _ in range(3)]
        pattern = r"vehicle (\d) \(system id (\d)\).*connect with (tcp:127\.0\.0\.1:\d+)"
        found = [m.groups() for m in (re.search(pattern, line) for line in lines) if m]
        assert [(v, s) for v, s, _ in found] == [("1", "1"), ("2", "2"), ("3", "3")], lines
        connections = [c for _, _, c in found]
        assert len(set(connections)) == 3
        for index, connection in enumerate(connections, start=1):
            link = mavutil.mavlink_connection(connection, source_system=255)
            try:
                heartbeat = link.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
                assert heartbeat is not None
                assert heartbeat.get_srcSystem() == index
            finally:
                link.close()
    finally:
        process.terminate()
        process.wait(timeout=20)
    assert process.returncode == 0


def test_vehicles_out_of_range_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["mock-autopilot", "--vehicles", "0", "--listen", "tcp:127.0.0.1:0"]) == 2
    assert "--vehicles" in capsys.readouterr().err
