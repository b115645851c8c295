"""``skycast mission ...`` and ``skycast mock-autopilot`` end to end, in process."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest

from mavlink_bridge import MockAutopilot
from service.cli import main
from tests.mavlink_bridge.bridge_helpers import plan_result

ORIGIN_ARG = "47.397742,8.545594,488"
Factory = Callable[..., MockAutopilot]


@pytest.fixture
def result_file(tmp_path: Path) -> Path:
    path = tmp_path / "result.json"
    path.write_text(json.dumps(plan_result(slot_s=1.0)), encoding="utf-8")
    return path


def test_upload_prints_a_verified_report_and_download_lists_items(
    mock: MockAutopilot, result_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(
        [
            "mission",
            "upload",
            str(result_file),
            "--connect",
            mock.connection,
            "--origin",
            ORIGIN_ARG,
            "--finish",
            "land",
        ]
    )
    report = json.loads(capsys.readouterr().out)
    assert code == 0
    assert report["verified"] is True and report["items_sent"] == len(mock.mission())
    assert report["opaque_id"] == mock.server.opaque_id and report["elapsed_s"] > 0
    assert main(["mission", "download", "--connect", mock.connection]) == 0
    items = json.loads(capsys.readouterr().out)
    assert [i["command"] for i in items][-1] == 21


@pytest.mark.parametrize("fmt", ["qgc-plan", "wpl"])
def test_export_writes_the_file(result_file: Path, tmp_path: Path, fmt: str) -> None:
    out = tmp_path / f"mission.{fmt}"
    assert (
        main(
            [
                "mission",
                "export",
                str(result_file),
                "--origin",
                ORIGIN_ARG,
                "--format",
                fmt,
                "-o",
                str(out),
            ]
        )
        == 0
    )
    text = out.read_text(encoding="utf-8")
    assert (
        json.loads(text)["fileType"] == "Plan"
        if fmt == "qgc-plan"
        else text.startswith("QGC WPL 110")
    )


def test_fly_follows_the_mission_to_its_last_item(
    mock_factory: Factory, result_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mock = mock_factory(speedup=20.0)
    assert (
        main(
            [
                "mission",
                "upload",
                str(result_file),
                "--connect",
                mock.connection,
                "--origin",
                ORIGIN_ARG,
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert main(["mission", "fly", "--connect", mock.connection, "--max-time-s", "30"]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert summary["last_item"] in summary["reached_items"]
    assert "AUTO" in captured.err  # the progress bar went to stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--origin", "47,8"], "--origin"),
        (["--origin", ORIGIN_ARG, "--connect", "serial:/dev/ttyS0"], "--connect"),
        (["--origin", "95,8,0"], "origin.lat_deg"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(
    result_file: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    argv = ["mission", "upload", str(result_file), *args]
    if "--connect" not in args:
        argv += ["--connect", "tcp:127.0.0.1:9"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and message in err and "\n" not in err


def test_bad_result_field_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"breaking_points_m": [[0, 0], [1, 1]], "altitude_m": 30}))
    assert (
        main(
            [
                "mission",
                "export",
                str(bad),
                "--origin",
                ORIGIN_ARG,
                "--format",
                "wpl",
                "-o",
                str(tmp_path / "x"),
            ]
        )
        == 2
    )
    assert "slot_duration_s" in capsys.readouterr().err


def test_vehicle_errors_exit_5(
    mock_factory: Factory, result_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mock = mock_factory(capacity=3)
    assert (
        main(
            [
                "mission",
                "upload",
                str(result_file),
                "--connect",
                mock.connection,
                "--origin",
                ORIGIN_ARG,
            ]
        )
        == 5
    )
    assert "MAV_MISSION_NO_SPACE" in capsys.readouterr().err


def test_mock_autopilot_command_runs_and_validates(capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(
            [
                "mock-autopilot",
                "--listen",
                "udp:127.0.0.1:0",
                "--flavor",
                "px4",
                "--drop",
                "0.1",
                "--duration-s",
                "0.2",
            ]
        )
        == 0
    )
    assert "connect with udpout:127.0.0.1:" in capsys.readouterr().err
    assert main(["mock-autopilot", "--listen", "tcp:127.0.0.1:0", "--drop", "1.5"]) == 2
    assert "--drop" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flags", "printed"),
    [
        ([], "parameters (4.6): ANGLE_MAX=4500, GUID_OPTIONS=0, PSC_JERK_XY=5, "
             "WPNAV_ACCEL=250, WPNAV_SPEED=1000"),
        (["--wpnav-speed", "800", "--wpnav-accel", "150", "--psc-jerk-xy", "3",
          "--angle-max", "3000", "--guid-options", "64"],
         "parameters (4.6): ANGLE_MAX=3000, GUID_OPTIONS=64, PSC_JERK_XY=3, "
         "WPNAV_ACCEL=150, WPNAV_SPEED=800"),
        (["--param-names", "4.7", "--wpnav-speed", "800", "--acceleration-mps2", "1.5"],
         "parameters (4.7): ATC_ANGLE_MAX=45, GUID_OPTIONS=0, PSC_NE_JERK=5, WP_ACC=1.5, "
         "WP_SPD=8"),
        (["--param-names", "none"], "parameters (none): none"),
    ],
)  # fmt: skip
def test_mock_autopilot_parameters_from_the_command_line(
    flags: list[str], printed: str, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["mock-autopilot", "--listen", "tcp:127.0.0.1:0", "--duration-s", "0.05", *flags]
    assert main(args) == 0
    assert printed in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--wpnav-speed", "0"], "--wpnav-speed"),
        (["--wpnav-accel", "-1"], "--wpnav-accel"),
        (["--acceleration-mps2", "0"], "--acceleration-mps2"),
        (["--wpnav-accel", "100", "--acceleration-mps2", "1"], "--wpnav-accel"),
        (["--psc-jerk-xy", "0"], "--psc-jerk-xy"),
        (["--angle-max", "9500"], "--angle-max"),
        (["--guid-options", "-1"], "--guid-options"),
    ],
)
def test_mock_autopilot_bad_parameters_name_the_flag(
    flags: list[str], named: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["mock-autopilot", "--listen", "tcp:127.0.0.1:0", *flags]) == 2
    assert named in capsys.readouterr().err
