"""``skycast simulate ... --fly CONN``: the online simulation flown in closed loop on the mock."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest

from mavlink_bridge import MockAutopilot
from service.cli import main

ORIGIN_ARG = "47.397742,8.545594,488"
Factory = Callable[..., MockAutopilot]
REQUEST = {
    "uav": {
        "start_m": [0, 0],
        "end_m": [20, 0],
        "altitude_m": 10,
        "max_speed_mps": 4,
        "max_power_w": 2.0,
    },
    "horizon": {"duration_s": 20.0, "slots": 4},
    "channel": {"ref_gain_db": -30, "noise_power_dbw": -90},
    "groups": [
        {
            "name": "g1",
            "min_rate_bps_hz": 0.25,
            "users": [
                {"name": "u1", "position_m": [10.0, 8.0]},
                {"name": "u2", "position_m": [15.0, -6.0]},
            ],
        }
    ],
}


@pytest.mark.parametrize("flavor", ["ardupilot", "px4"])
def test_simulate_flies_every_slot_and_reports_the_flight(
    mock_factory: Factory, tmp_path: Path, capsys: pytest.CaptureFixture[str], flavor: str
) -> None:
    mock = mock_factory(speedup=10.0, flavor=flavor)
    request = tmp_path / "request.json"
    request.write_text(json.dumps(REQUEST), encoding="utf-8")
    args = ["simulate", str(request), "--policy", "greedy", "--mobility", "rwp", "--seed", "3"]
    args += ["--fly", mock.connection, "--origin", ORIGIN_ARG, "--speedup", "10"]
    code = main(args)
    captured = capsys.readouterr()
    assert code == 0, captured.err
    document = json.loads(captured.out)
    flight = document["flight"]
    assert flight["state"] == "done"
    assert flight["vehicle"] == mock.connection
    assert [t["slot"] for t in flight["targets"]] == [1, 2, 3, 4]
    online = document["online"]["breaking_points_m"]
    for t in flight["targets"]:
        assert t["target_m"] == pytest.approx(online[t["slot"]])
        assert t["reached_at"] is not None and t["miss_m"] <= 2.0
    assert "slot 4/4  target [20.0, 0.0] m" in captured.err
    assert "late" in captured.err
    kind = "SET_POSITION_TARGET_GLOBAL_INT" if flavor == "ardupilot" else "DO_REPOSITION"
    assert [t["kind"] for t in mock.targets_received()] == [kind] * 5  # q[0] + one per slot


def test_simulate_fly_needs_an_origin(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    request = tmp_path / "request.json"
    request.write_text(json.dumps(REQUEST), encoding="utf-8")
    assert main(["simulate", str(request), "--fly", "tcp:127.0.0.1:9"]) == 2
    assert "--origin" in capsys.readouterr().err
