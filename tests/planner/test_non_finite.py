"""NaN, Infinity and -Infinity anywhere in a request are rejected naming their dotted path.

The cases are generated: every numeric leaf of a request that exercises every
field of the schema (``tests/utils/requests.py``; ``tests/service`` checks it
against the published JSON schema) is replaced in turn by each constant.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from planner import InvalidProblem, plan, problem_from_request
from planner.online.config import OnlineConfig
from service.cli import main
from tests.utils.requests import rich_plan_request, rich_session_request, with_altitude_range
from tests.utils.schema_walk import dotted, numeric_leaves, replaced

CONSTANTS = {"NaN": float("nan"), "Infinity": float("inf"), "-Infinity": float("-inf")}
PLAN_LEAVES = list(numeric_leaves(rich_plan_request()))
RANGE_LEAVES = [
    leaf
    for leaf in numeric_leaves(with_altitude_range(rich_plan_request()))
    if leaf[:2] in {("uav", "altitude_m"), ("uav", "max_climb_mps")}
    or leaf[1:2] in {("start_altitude_m",), ("end_altitude_m",)}
]
SESSION_LEAVES = list(numeric_leaves(rich_session_request()))


def test_the_generated_cases_cover_every_kind_of_field() -> None:
    shapes = {dotted(p) for p in PLAN_LEAVES}
    assert "uav.altitude_m" in shapes and "horizon.slots" in shapes
    assert "groups[1].users[0].track_m[2][0]" in shapes
    assert "groups[0].users[0].position_m[1]" in shapes
    assert "solver.max_iterations" in shapes


def test_the_rich_request_is_valid() -> None:
    result = plan(problem_from_request(rich_plan_request()))
    assert result.total_rate_bps_hz > 0.0


@pytest.mark.parametrize("constant", CONSTANTS)
@pytest.mark.parametrize("leaf", PLAN_LEAVES, ids=dotted)
def test_plan_request_names_the_non_finite_field(leaf: tuple, constant: str) -> None:
    with pytest.raises(InvalidProblem) as info:
        problem_from_request(replaced(rich_plan_request(), leaf, CONSTANTS[constant]))
    assert info.value.field == dotted(leaf)
    assert str(info.value) == f"{dotted(leaf)}: must be finite, got {constant}"


@pytest.mark.parametrize("constant", CONSTANTS)
@pytest.mark.parametrize("leaf", RANGE_LEAVES, ids=dotted)
def test_altitude_range_fields_name_the_non_finite_field(leaf: tuple, constant: str) -> None:
    base = with_altitude_range(rich_plan_request())
    with pytest.raises(InvalidProblem) as info:
        problem_from_request(replaced(base, leaf, CONSTANTS[constant]))
    assert info.value.field == dotted(leaf)


@pytest.mark.parametrize("constant", CONSTANTS)
@pytest.mark.parametrize("leaf", SESSION_LEAVES, ids=dotted)
def test_session_config_names_the_non_finite_field(leaf: tuple, constant: str) -> None:
    with pytest.raises(InvalidProblem) as info:
        OnlineConfig.from_request(replaced(rich_session_request(), leaf, CONSTANTS[constant]))
    assert info.value.field == dotted(leaf)


def test_unknown_keys_and_overflowing_literals_are_named_too() -> None:
    request = rich_plan_request()
    request["uav"]["extra_m"] = [1.0, float("nan")]
    with pytest.raises(InvalidProblem) as info:
        problem_from_request(request)
    assert info.value.field == "uav.extra_m[1]"
    text = json.dumps(rich_plan_request()).replace('"altitude_m": 25.0', '"altitude_m": 1e999')
    with pytest.raises(InvalidProblem) as info:
        problem_from_request(json.loads(text))  # 1e999 reads as inf
    assert info.value.field == "uav.altitude_m"


@pytest.mark.parametrize("command", ["plan", "simulate"])
def test_cli_names_every_non_finite_field(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "request.json"
    for leaf in PLAN_LEAVES:
        for constant, value in CONSTANTS.items():
            # json.dumps writes NaN / Infinity / -Infinity literally, as many clients do.
            path.write_text(json.dumps(replaced(rich_plan_request(), leaf, value)))
            assert constant in path.read_text()
            assert main([command, str(path)]) == 2
            err = capsys.readouterr().err
            assert err == f"error: {dotted(leaf)}: must be finite, got {constant}\n"


def test_cli_subprocess_exit_2_names_the_field() -> None:
    text = json.dumps(rich_plan_request()).replace('"altitude_m": 25.0', '"altitude_m": NaN')
    done = subprocess.run(
        [sys.executable, "-m", "service", "plan", "-"],
        input=text,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 2
    assert done.stderr == "error: uav.altitude_m: must be finite, got NaN\n"
    assert done.stdout == ""
