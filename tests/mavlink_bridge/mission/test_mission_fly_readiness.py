"""``skycast mission fly`` waits for arming readiness and reports each breaking point's timing."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest

from mavlink_bridge import MockAutopilot, build_mission
from mavlink_bridge.encoding import Origin
from mavlink_bridge.mission.timeline import breaking_point_timeline
from service.cli import main
from tests.mavlink_bridge.bridge_helpers import plan_result

ORIGIN_ARG = "47.397742,8.545594,488"
ORIGIN = Origin(47.397742, 8.545594, 488.0)
POINTS = [[0, 0], [20, 0], [20, 0], [20, 15], [0, 15]]
Factory = Callable[..., MockAutopilot]


def upload(mock: MockAutopilot, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "result.json"
    path.write_text(json.dumps(plan_result(POINTS, slot_s=4.0)), encoding="utf-8")
    args = ["mission", "upload", str(path), "--connect", mock.connection, "--origin", ORIGIN_ARG]
    assert main(args) == 0
    capsys.readouterr()


def test_fly_waits_for_arming_shows_reasons_and_reports_each_breaking_point(
    mock_factory: Factory, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mock = mock_factory(speedup=20.0, ekf_settle_s=2.5)
    upload(mock, tmp_path, capsys)
    code = main(["mission", "fly", "--connect", mock.connection, "--max-time-s", "30"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "waiting for the vehicle to be armable: Arm: Need Position Estimate" in captured.err
    summary = json.loads(captured.out)
    rows = summary["breaking_points"]
    assert [r["n"] for r in rows] == [0, 1, 2, 3, 4]
    # tau comes back from centimetre-rounded positions: to a few milliseconds
    assert [r["scheduled_s"] for r in rows] == pytest.approx([0, 4, 8, 12, 16], abs=0.01)
    assert rows[2]["seq"] == rows[1]["seq"]  # the hover: one waypoint, two breaking points
    for row in rows:
        assert row["reached_s"] is not None
        assert abs(row["late_s"]) <= 0.05 * 4.0, row
    assert "q[4]" in captured.err and "scheduled 1" in captured.err


def test_fly_gives_up_with_the_vehicle_last_reason(
    mock_factory: Factory, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mock = mock_factory(speedup=20.0, ekf_settle_s=120.0)
    upload(mock, tmp_path, capsys)
    code = main(["mission", "fly", "--connect", mock.connection, "--arm-timeout-s", "1"])
    captured = capsys.readouterr()
    assert code == 5
    assert "error: vehicle not armable within 1 s" in captured.err
    assert captured.err.rstrip().endswith("Arm: Need Position Estimate")
    assert "MAV_RESULT 4" in captured.err


def test_fly_rejects_a_bad_arm_timeout(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["mission", "fly", "--connect", "tcp:127.0.0.1:9", "--arm-timeout-s", "0"]) == 2
    assert "--arm-timeout-s" in capsys.readouterr().err


def test_timeline_recovers_tau_and_hovers_from_the_items() -> None:
    mission = build_mission(plan_result(POINTS, slot_s=4.0), ORIGIN)
    reached: dict[int, float] = {}
    for n, seq in enumerate(mission.waypoint_seq):
        reached.setdefault(seq, 100.0 + 4.0 * n)  # a hover is reached once, at its first point
    rows = breaking_point_timeline(list(mission.items), reached)
    assert [r["scheduled_s"] for r in rows] == pytest.approx(mission.scheduled_s, abs=0.01)
    assert [r["seq"] for r in rows] == list(mission.waypoint_seq)
    assert rows[3]["late_s"] == pytest.approx(0.0, abs=0.01)
    assert rows[2]["held"] and rows[2]["late_s"] == 0.0
    assert breaking_point_timeline(list(mission.items), {}) == []


# -- issue 19: ArduCopter's item numbering ------------------------------------------
def test_fly_reports_each_breaking_point_on_arducopters_item_numbering(
    mock_factory: Factory, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mock = mock_factory(speedup=20.0, boot_time_s=1.0)  # booting when the upload starts
    upload(mock, tmp_path, capsys)
    code = main(["mission", "fly", "--connect", mock.connection, "--max-time-s", "30"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    summary = json.loads(captured.out)
    # 0 home, 1 take-off, 2 wp, 3 speed, 4 wp (hover), 5 speed, 6 wp, 7 speed, 8 wp: a
    # waypoint comes as the DO_CHANGE_SPEED after it, a hover on arrival and at its end.
    assert summary["reached_items"] == [1, 3, 4, 5, 7, 8]
    rows = summary["breaking_points"]
    assert [r["n"] for r in rows] == [0, 1, 2, 3, 4]
    assert [r["seq"] for r in rows] == [2, 4, 4, 6, 8]
    for row in rows:
        assert row["reached_s"] is not None and abs(row["late_s"]) <= 0.05 * 4.0, row


def test_timeline_on_the_real_vehicles_report_of_the_paper_example() -> None:
    """SITL reported items 1, 3, 5, ..., 13, 14 for a 15-item mission (7 points, no hover)."""
    points = [[0, 0], [20, 0], [40, 0], [40, 20], [20, 20], [0, 20], [0, 0]]
    mission = build_mission(plan_result(points, slot_s=5.0), ORIGIN)
    assert len(mission.items) == 15 and mission.waypoint_seq == (2, 4, 6, 8, 10, 12, 14)
    reported = {1: 90.0, 3: 100.0, 5: 105.2, 7: 110.1, 9: 115.0, 11: 120.3, 13: 125.0, 14: 130.4}
    rows = breaking_point_timeline(list(mission.items), reported)
    assert [r["seq"] for r in rows] == list(mission.waypoint_seq)
    assert [r["reached_s"] for r in rows] == pytest.approx([0, 5.2, 10.1, 15.0, 20.3, 25.0, 30.4])
    assert [r["late_s"] for r in rows] == pytest.approx([0, 0.2, 0.1, 0, 0.3, 0, 0.4], abs=0.01)
