"""The small command-line fixes of issue 13, each pinned."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from service.cli import glue_negative_values, main, package_version

EXAMPLE = Path(__file__).resolve().parents[2] / "planner" / "examples" / "paper.json"
RESULT = {
    "breaking_points_m": [[0.0, 0.0], [20.0, 0.0], [20.0, 10.0]],
    "slot_duration_s": 2.0,
    "altitude_m": 30.0,
    "power_w": [[1.0], [1.0]],
}


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"skycast {package_version()}"
    assert package_version()[0].isdigit()


def test_mission_export_to_standard_output(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    result = tmp_path / "result.json"
    result.write_text(json.dumps(RESULT))
    origin = "47.397742,8.545594,488"
    argv = ["mission", "export", str(result), "--origin", origin, "--format", "qgc-plan"]
    assert main([*argv, "-o", "-"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert document["fileType"] == "Plan"
    assert not (tmp_path / "-").exists()
    argv[-1] = "wpl"
    assert main([*argv, "-o", "-"]) == 0
    assert capsys.readouterr().out.startswith("QGC WPL 110")


def test_cruise_speed_is_the_top_segment_speed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    result = tmp_path / "result.json"
    result.write_text(json.dumps(RESULT))  # segments of 20 m and 10 m in 2 s slots
    argv = ["mission", "export", str(result), "--origin", "47.4,8.5,488", "--format", "qgc-plan"]
    assert main([*argv, "-o", "-"]) == 0
    assert json.loads(capsys.readouterr().out)["mission"]["cruiseSpeed"] == pytest.approx(10.0)


@pytest.mark.parametrize("action", ["upload", "export"])
def test_a_plan_request_where_a_result_is_expected_says_so(
    action: str, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["mission", action, str(EXAMPLE), "--origin", "47.4,8.5,488"]
    if action == "upload":
        argv += ["--connect", "tcp:127.0.0.1:9"]
    else:
        argv += ["--format", "wpl", "-o", "-"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "this is a plan request, not a plan result" in err
    assert f"skycast plan {EXAMPLE}" in err and err.count("\n") == 1


@pytest.mark.parametrize(
    ("argv", "glued"),
    [
        (["simulate", "r", "--user-speed", "-1,2"], ["simulate", "r", "--user-speed=-1,2"]),
        (["x", "--origin", "-33.86,151.21,20"], ["x", "--origin=-33.86,151.21,20"]),
        (["x", "--start", "-20,0", "--end", "20,0"], ["x", "--start=-20,0", "--end", "20,0"]),
        (["x", "--seed", "-3"], ["x", "--seed", "-3"]),  # a plain number argparse takes itself
        (["x", "-o", "-"], ["x", "-o", "-"]),
    ],
)
def test_negative_lists_reach_their_option(argv: list[str], glued: list[str]) -> None:
    assert glue_negative_values(argv) == glued


def test_a_negative_speed_range_is_parsed_then_refused_by_its_own_check(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["simulate", str(EXAMPLE), "--user-speed", "-1,2"]) == 2
    assert capsys.readouterr().err == "error: --user-speed: need 0 <= V1 <= V2, got '-1,2'\n"


def test_a_southern_origin_is_accepted(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    result = tmp_path / "result.json"
    result.write_text(json.dumps(RESULT))
    argv = ["mission", "export", str(result), "--origin", "-33.86,151.21,20", "--format", "wpl"]
    assert main([*argv, "-o", "-"]) == 0
    assert "-33.86" in capsys.readouterr().out


def test_reproduce_that_empties_an_experiment_is_exit_2_naming_the_option(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    code = main(["reproduce", "--quick", "--only", "fig9", "--end", "500,0", "--out", str(out)])
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --start/--end: fig9 would run no instance with --start -20,0 ")
    assert "--end 500,0" in err and err.count("\n") == 1
    assert not (out / "report.md").exists()


def test_output_to_a_device_or_pipe_writes_in_place_and_keeps_it(tmp_path: Path) -> None:
    """``-o /dev/null`` (or a named pipe) is written, never renamed over: as root the
    rename once replaced the machine's ``/dev/null`` with a regular file."""
    import os
    import stat
    import threading

    from service.cli import write_output

    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got: list[str] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_text(encoding="utf-8")))
    reader.start()
    write_output('{"a": 1}\n', str(fifo))
    reader.join(timeout=10)
    assert got == ['{"a": 1}\n']
    assert stat.S_ISFIFO(fifo.stat().st_mode)
    assert not (tmp_path / "pipe.tmp").exists()
    write_output("x\n", os.devnull)
    assert stat.S_ISCHR(os.stat(os.devnull).st_mode)
    # A regular file is still replaced whole.
    plain = tmp_path / "out.json"
    plain.write_text("old", encoding="utf-8")
    write_output("new\n", str(plain))
    assert plain.read_text(encoding="utf-8") == "new\n"
    assert not (tmp_path / "out.json.tmp").exists()
