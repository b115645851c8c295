"""Bad input names the field (exit 2); infeasible QoS is diagnosed (exit 3); no tracebacks."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from planner import Infeasible, InvalidProblem, plan, problem_from_request
from tests.planner.conftest import paper_request

EXAMPLE = json.loads(
    (Path(__file__).resolve().parents[2] / "planner" / "examples" / "issue.json").read_text()
)


def _mutate(path: list[Any], value: Any) -> dict[str, Any]:
    request = copy.deepcopy(EXAMPLE)
    node = request
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return request


BAD = [
    (["uav"], KeyError, "uav: is required"),
    (["uav", "start_m"], KeyError, "uav.start_m: is required"),
    (["uav", "max_power_w"], -1.0, "uav.max_power_w: must be positive"),
    (["uav", "max_power_w"], "2", "uav.max_power_w: must be a number"),
    (["uav", "altitude_m"], float("inf"), "uav.altitude_m: must be finite"),
    (["uav", "end_m"], [400.0, 0.0], "uav.end_m: is 440 m from uav.start_m"),
    (["uav", "end_m"], [1.0], "uav.end_m: must be a point"),
    (["horizon", "slots"], 0, "horizon.slots: must be a positive integer"),
    (["horizon", "slots"], 2.5, "horizon.slots: must be a positive integer"),
    (["channel", "noise_power_dbw"], None, "channel.noise_power_dbw: must be a number"),
    (["groups"], [], "groups: must be a non-empty list"),
    (["groups", 0, "min_rate_bps_hz"], -0.1, "groups[0].min_rate_bps_hz: must not be negative"),
    (
        ["groups", 0, "users", 1, "track_m"],
        [[0, 0], [1, 0]],
        "groups[0].users[1].track_m: must have one point per slot",
    ),
    (
        ["groups", 0, "users", 0, "track_m"],
        [[0, 0]] * 6,
        "groups[0].users[0]: needs exactly one of position_m or track_m",
    ),
    (
        ["groups", 0, "users", 0, "position_m"],
        [1.0, float("nan")],
        "groups[0].users[0].position_m[1]: must be finite",
    ),
    (["groups", 0, "users"], [], "groups[0].users: must contain at least one user"),
    (["solver", "method"], "simplex", "solver.method: must be one of global, asm, paper"),
    (["solver", "max_iter"], 3, "solver.max_iter: unknown field; did you mean max_iterations?"),
    (["solvr"], {"method": "asm"}, "solvr: unknown field; did you mean solver?"),
    (["uav", "max_sped_mps"], 3, "uav.max_sped_mps: unknown field; did you mean max_speed_mps?"),
    (["horizon", "slot"], 3, "horizon.slot: unknown field; did you mean slots?"),
    (["channel", "noise_dbw"], 3, "channel.noise_dbw: unknown field"),
    (["groups", 0, "min_rate"], 1, "groups[0].min_rate: unknown field; did you mean min_rate_bps"),
    (["groups", 0, "users", 1, "pos"], [0, 0], "groups[0].users[1].pos: unknown field"),
    (["policy"], "greedy", "policy: unknown field"),
]


@pytest.mark.parametrize(("path", "value", "message"), BAD)
def test_bad_input_names_the_field(path: list[Any], value: Any, message: str) -> None:
    with pytest.raises(InvalidProblem) as info:
        problem_from_request(_mutate(path, value))
    assert str(info.value).startswith(message)


def test_duplicate_group_names_are_rejected() -> None:
    request = copy.deepcopy(EXAMPLE)
    request["groups"].append(copy.deepcopy(request["groups"][0]))
    with pytest.raises(InvalidProblem, match=r"groups\[1\]\.name: duplicate"):
        problem_from_request(request)


def _infeasible_request() -> dict[str, Any]:
    request = paper_request(
        0,
        groups=2,
        users=1,
        slots=4,
        duration_s=4.0,
        min_rate=6.0,
        start=(-15.0, 0.0),
        end=(15.0, 0.0),
    )
    request["groups"][1]["users"][0]["position_m"] = [300.0, 0.0]
    return request


def test_infeasible_qos_names_slots_groups_and_a_feasible_common_rate() -> None:
    request = _infeasible_request()
    with pytest.raises(Infeasible) as info:
        plan(problem_from_request(request))
    err = info.value
    assert [s.slot for s in err.slots] == [1, 2, 3, 4]
    assert all(s.groups == ("g2",) for s in err.slots)
    rate = err.max_common_min_rate_bps_hz
    assert 0.0 < rate < 6.0
    for group in request["groups"]:
        group["min_rate_bps_hz"] = rate * 0.999
    assert plan(problem_from_request(request)).total_rate_bps_hz > 0  # that rate is indeed feasible
    for group in request["groups"]:
        group["min_rate_bps_hz"] = rate * 1.05
    with pytest.raises(Infeasible):
        plan(problem_from_request(request))


def _skycast(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "service", *args],
        input=stdin,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_cli_exit_codes_and_one_line_errors(tmp_path: Path) -> None:
    bad = _skycast("plan", "-", stdin=json.dumps(_mutate(["horizon", "slots"], -3)))
    assert bad.returncode == 2
    assert bad.stderr.strip() == "error: horizon.slots: must be a positive integer"
    assert bad.stdout == ""
    infeasible = _skycast("plan", "-", stdin=json.dumps(_infeasible_request()))
    assert infeasible.returncode == 3
    assert infeasible.stderr.count("\n") == 1 and "slot 1: groups g2" in infeasible.stderr
    assert "largest common minimum rate" in infeasible.stderr
    garbage = _skycast("plan", "-", stdin="{not json")
    assert garbage.returncode == 2 and "not valid JSON" in garbage.stderr
    nan = _skycast("plan", "-", stdin='{"uav": {"max_power_w": NaN}}')
    assert nan.returncode == 2 and "Traceback" not in nan.stderr
    missing = _skycast("plan", str(tmp_path / "nope.json"))
    assert missing.returncode == 2 and "cannot read" in missing.stderr


def test_cli_plan_writes_the_result_file(tmp_path: Path) -> None:
    request = tmp_path / "req.json"
    request.write_text(json.dumps(EXAMPLE))
    out = tmp_path / "result.json"
    done = _skycast("plan", str(request), "-o", str(out))
    assert done.returncode == 0, done.stderr
    result = json.loads(out.read_text())
    assert set(result) >= {
        "status",
        "breaking_points_m",
        "power_w",
        "rates_bps_hz",
        "total_rate_bps_hz",
        "upper_bound_bps_hz",
        "slot_duration_s",
        "altitude_m",
        "iterations",
        "solve_time_s",
    }


def test_cli_simulate_prints_both_results_and_tracks(tmp_path: Path) -> None:
    request = tmp_path / "req.json"
    request.write_text(json.dumps(paper_request(1, slots=4, duration_s=8.0)))
    done = _skycast(
        "simulate",
        str(request),
        "--policy",
        "greedy",
        "--mobility",
        "rwp",
        "--user-speed",
        "0,3",
        "--poisson",
        "3",
        "--seed",
        "5",
    )
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert set(out) == {"online", "offline", "reached_end", "tracks_m"}
    assert len(out["tracks_m"]) == 4 and len(out["tracks_m"][0]) == 3
    assert out["online"]["total_rate_bps_hz"] <= out["offline"]["total_rate_bps_hz"] + 1e-9
    bad = _skycast("simulate", str(request), "--user-speed", "3,1")
    assert bad.returncode == 2 and "--user-speed" in bad.stderr
