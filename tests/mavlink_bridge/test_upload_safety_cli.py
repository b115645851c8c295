"""``skycast mission upload`` refuses, like the service, to replace a flown mission or to
anchor one far from the vehicle's home, unless told to."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from mavlink_bridge import MockAutopilot, VehicleLink
from service.cli import main
from tests.mavlink_bridge.bridge_helpers import plan_result

HOME = "47.397742,8.545594,488"
FAR = "47.406742,8.545594,488"  # about 1 km north of the mock's home


@pytest.fixture
def mock() -> Iterator[MockAutopilot]:
    with MockAutopilot(listen="tcp:127.0.0.1:0", speedup=1.0, boot_time_s=0.3) as vehicle:
        yield vehicle


@pytest.fixture
def result(tmp_path: Path) -> Path:
    path = tmp_path / "result.json"
    path.write_text(json.dumps(plan_result()))
    return path


def _upload(result: Path, mock: MockAutopilot, origin: str, *extra: str) -> list[str]:
    connect = ["--connect", mock.connection]
    return ["mission", "upload", str(result), *connect, "--origin", origin, *extra]


def test_a_far_origin_is_refused_naming_both_unless_allowed(
    mock: MockAutopilot, result: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(_upload(result, mock, FAR)) == 5
    err = capsys.readouterr().err
    assert "is 1001 m from the vehicle's home (47.3977420, 8.5455940, 488 m)" in err
    assert "--allow-origin-offset" in err and mock.mission() == []
    assert main(_upload(result, mock, FAR, "--max-origin-offset-m", "1500")) == 0
    assert main(_upload(result, mock, FAR, "--allow-origin-offset")) == 0
    assert main(_upload(result, mock, HOME)) == 0


def test_a_vehicle_flying_a_mission_is_not_replaced_unless_asked(
    mock: MockAutopilot, result: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(_upload(result, mock, HOME)) == 0
    with VehicleLink(mock.connection) as link:
        link.start()
        deadline = time.monotonic() + 10
        while not link.status().flying_mission:
            assert time.monotonic() < deadline
            time.sleep(0.05)
    flown = mock.mission()
    capsys.readouterr()
    assert main(_upload(result, mock, HOME)) == 5
    assert "armed and flying a mission in AUTO" in capsys.readouterr().err
    assert mock.mission() == flown
    assert main(_upload(result, mock, HOME, "--replace-active")) == 0
