"""Offline churn: ``null`` entries of ``track_m`` (the user is absent in that slot).

The round trip: ``skycast simulate --poisson`` prints ``tracks_m`` with the
same convention, and a request built from it reproduces the simulation's
``offline`` result exactly, with ``skycast plan`` and with ``POST /v1/plans``
(``tests/service/test_churn_http.py``).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planner import InvalidProblem, evaluate, plan, problem_from_request
from planner.simulation.mobility import present_users, user_tracks_json
from tests.planner.conftest import paper_request
from tests.utils.reference import check_result

#: Result fields that depend on the wall clock only.
TIMING = {"solve_time_s", "kernel_load_s"}  # kernel_load_s: where a process paid it


def churn_request(doc: dict[str, Any], request: dict[str, Any]) -> dict[str, Any]:
    """A plan request with the simulated users: ``track_m`` column k of ``tracks_m``."""
    tracks = doc["tracks_m"]
    out = json.loads(json.dumps(request))
    for g, group in enumerate(out["groups"]):
        group["users"] = [
            {"name": f"u{k + 1}", "track_m": [slot[g][k] for slot in tracks]}
            for k in range(len(tracks[0][g]))
        ]
    return out


def _skycast(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "service", *args],
        input=stdin,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def test_a_user_absent_in_every_slot_names_the_field() -> None:
    request = paper_request(1, slots=4, duration_s=8.0)
    request["groups"][2]["users"][1] = {"name": "ghost", "track_m": [None] * 4}
    with pytest.raises(InvalidProblem) as info:
        problem_from_request(request)
    assert info.value.field == "groups[2].users[1].track_m"
    assert "null in every slot" in str(info.value)
    done = _skycast("plan", "-", stdin=json.dumps(request))
    assert done.returncode == 2
    assert done.stderr.startswith("error: groups[2].users[1].track_m: ")


def test_null_removes_the_user_from_that_slot_only() -> None:
    request = paper_request(2, slots=4, duration_s=8.0, method="asm")
    far = [200.0, 200.0]  # a far user who would be every group's worst when present
    request["groups"][0]["users"].append({"name": "far", "track_m": [None, far, None, None]})
    problem = problem_from_request(request)
    assert problem.present.all()
    # Slot 2 has six users in group 1, the others five (padding repeats a present user).
    for n in (0, 2, 3):
        np.testing.assert_array_equal(problem.users_m[n, 0, 5], problem.users_m[n, 0, 0])
    np.testing.assert_array_equal(problem.users_m[1, 0, 5], far)
    result = plan(problem)
    assert evaluate(problem, result.breaking_points_m, result.power_w).feasible
    check_result(request, result.to_dict())


def test_a_group_nobody_attends_in_a_slot_gets_nothing_there() -> None:
    request = paper_request(3, slots=4, duration_s=8.0)
    group = request["groups"][1]
    group["users"] = [
        {"name": u["name"], "track_m": [u["position_m"], None, u["position_m"], None]}
        for u in group["users"]
    ]
    result = plan(problem_from_request(request))
    check_result(request, result.to_dict())
    for n in (1, 3):
        assert result.power_w[n, 1] == 0.0 and result.rates_bps_hz[n, 1] == 0.0
    for n in (0, 2):
        assert result.rates_bps_hz[n, 1] >= 0.25 * (1 - 1e-9)


def test_identity_tracks_round_trip() -> None:
    rng = np.random.default_rng(0)
    tracks = [
        [rng.normal(size=(3, 2)), rng.normal(size=(0, 2))],
        [rng.normal(size=(1, 2)), rng.normal(size=(2, 2))],
        [rng.normal(size=(4, 2)), rng.normal(size=(1, 2))],
    ]
    doc = user_tracks_json(tracks)
    # group 0: 3 users, then only the first stays, then 3 newcomers: 6 identities
    assert [len(slot[0]) for slot in doc] == [6, 6, 6]
    assert doc[1][0][1] is None and doc[2][0][1] is None and doc[0][0][3] is None
    assert doc[2][0][0] is not None and doc[1][1][1] is not None and doc[2][1][1] is None
    for mine, back in zip(tracks, present_users(doc), strict=True):
        for a, b in zip(mine, back, strict=True):
            np.testing.assert_array_equal(a.reshape(-1, 2), b)


@pytest.mark.parametrize("policy", ["greedy"])
def test_simulate_offline_is_reproduced_by_skycast_plan(tmp_path: Path, policy: str) -> None:
    request = paper_request(4, slots=5, duration_s=10.0)
    path = tmp_path / "request.json"
    path.write_text(json.dumps(request))
    sim = _skycast("simulate", str(path), "--policy", policy, "--poisson", "3", "--seed", "5")
    assert sim.returncode == 0, sim.stderr
    doc = json.loads(sim.stdout)
    tracks = doc["tracks_m"]
    assert any(p is None for slot in tracks for users in slot for p in users), "no churn"
    rebuilt = churn_request(doc, request)
    replay = _skycast("plan", "-", stdin=json.dumps(rebuilt))
    assert replay.returncode == 0, replay.stderr
    again = json.loads(replay.stdout)
    offline = doc["offline"]
    assert {k: v for k, v in again.items() if k not in TIMING} == {
        k: v for k, v in offline.items() if k not in TIMING
    }
