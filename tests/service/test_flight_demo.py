"""``skycast demo``'s live-flight leg: an online session flown slot by slot on the demo's mock."""

from __future__ import annotations

import json

import pytest

from service.cli import main


def test_demo_flies_an_online_session_live(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--json", "--speedup", "20"]) == 0
    report = json.loads(capsys.readouterr().out.split("\n", 1)[1])
    live = report["live"]
    assert live["state"] == "done" and live["vehicle"] == "demo-live"
    assert live["targets_sent"] == live["slots"] == 6
    # Every slot was flown; the last target (the end point) must be reached for "done".
    assert 1 <= live["targets_reached"] <= 6
    assert live["mean_command_latency_ms"] is not None and live["mean_command_latency_ms"] > 0
    assert live["worst_miss_m"] is not None
