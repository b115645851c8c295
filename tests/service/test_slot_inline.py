"""Issue 24 section 5: a cheap greedy slot is decided in the service process, not in a
solver process, and answers what a solver process answers, to the last bit (errors too)."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planner import OnlineConfig
from service.api import tasks
from service.api.tasks import cheap_slot
from tests.service.conftest import AUTH, AsgiClient, make_settings, session_request, slot_body


def _payload(config: dict[str, Any], users: int = 15) -> dict[str, Any]:
    return {"config": config, "slot": 1, "previous_m": [0.0, 0.0], "users": [[[0, 0]] * users]}


def test_only_greedy_slots_without_kinematics_or_airspace_and_few_users_are_cheap() -> None:
    greedy = session_request()
    assert cheap_slot(_payload(greedy), 32)
    assert not cheap_slot(_payload(greedy, users=33), 32)
    assert not cheap_slot(_payload(session_request(policy="receding")), 32)
    zoned = {**greedy, "airspace": {"no_fly": []}}
    assert not cheap_slot(_payload(zoned), 32)
    kinematic = {**greedy, "uav": {**greedy["uav"], "max_accel_mps2": 2.0}}
    assert not cheap_slot(_payload(kinematic), 32)


@pytest.fixture
def apis(tmp_path: Path) -> Iterator[tuple[AsgiClient, AsgiClient]]:
    (tmp_path / "inline").mkdir()
    (tmp_path / "workers").mkdir()
    inline = AsgiClient(make_settings(tmp_path / "inline", slot_inline_max_users=32), headers=AUTH)
    workers = AsgiClient(make_settings(tmp_path / "workers", slot_inline_max_users=0), headers=AUTH)
    yield inline, workers
    inline.close()
    workers.close()


def _wait_tried(api: AsgiClient) -> str:
    pool = api.app.state.skycast.slot_pool
    deadline = time.monotonic() + 120
    while pool.inline_state == "trying" and time.monotonic() < deadline:
        time.sleep(0.05)
    return str(pool.inline_state)


def test_slots_decided_in_process_answer_what_a_solver_process_answers(
    apis: tuple[AsgiClient, AsgiClient],
) -> None:
    inline, workers = apis
    answers: dict[str, list[Any]] = {"inline": [], "workers": []}
    for name, api in (("inline", inline), ("workers", workers)):
        sid = api.post("/v1/sessions", json=session_request(slots=6)).json()["id"]
        short = session_request(slots=6)
        short["groups"][0]["min_rate_bps_hz"] = 50.0  # more than any power can give
        hopeless = api.post("/v1/sessions", json=short).json()["id"]
        first = api.post(f"/v1/sessions/{sid}/slots", json=slot_body(1, shift_m=3.0))
        answers[name].append((first.status_code, first.json()))
        state = _wait_tried(api)
        assert state == ("on" if name == "inline" else "cold")
        for slot in range(2, 7):
            got = api.post(f"/v1/sessions/{sid}/slots", json=slot_body(slot, shift_m=3.0))
            answers[name].append((got.status_code, got.json()))
        again = api.post(f"/v1/sessions/{sid}/slots", json=slot_body(3, shift_m=3.0))
        answers[name].append((again.status_code, again.json()))  # a re-send: the stored one
        refused = api.post(f"/v1/sessions/{hopeless}/slots", json=slot_body(1))
        answers[name].append((refused.status_code, refused.json()))
        history = api.get(f"/v1/sessions/{sid}").json()
        answers[name].append({k: v for k, v in history.items() if k not in ("id", "created_at")})
    assert [a[0] for a in answers["inline"][:7]] == [200] * 7
    assert answers["inline"][7][0] == 422 and answers["inline"][7][1]["error"] == "infeasible"
    assert answers["inline"] == answers["workers"]


def test_the_in_process_trial_runs_before_the_service_answers(tmp_path: Path) -> None:
    """The trial (which loads the planner's kernels here) is over when the lifespan is: it
    does not compete with the first slots; without the rule there is none."""
    for limit, states in ((32, {"on", "off"}), (0, {"cold"})):
        (tmp_path / str(limit)).mkdir()
        api = AsgiClient(make_settings(tmp_path / str(limit), slot_inline_max_users=limit))
        try:
            assert api.app.state.skycast.slot_pool.inline_state in states
        finally:
            api.close()


def test_a_parsed_session_config_is_reused_and_decides_as_a_fresh_parse() -> None:
    """Issue 24: :func:`online_config` parses a session's request once; every policy's
    decisions from the cached configuration equal those from a fresh parse, to the bit, slot
    after slot (a decision that wrote into the configuration's arrays would fail here)."""
    for policy in ("greedy", "receding"):
        config = session_request(slots=6, policy=policy)
        assert tasks.online_config(config) is tasks.online_config(json.loads(json.dumps(config)))
        previous: list[float] = config["uav"]["start_m"]
        for slot in range(1, 4):
            users = [[u["position_m"] for u in g["users"]] for g in slot_body(slot, 2.0)["groups"]]
            payload = {"config": config, "slot": slot, "previous_m": previous, "users": users}
            cached = tasks.decide_slot(payload)
            fresh = tasks.slot_json(
                tasks.decide(
                    OnlineConfig.from_request(config),
                    slot,
                    np.asarray(previous, dtype=np.float64),
                    [np.asarray(u, dtype=np.float64) for u in users],
                )
            )
            assert cached == fresh
            previous = cached["breaking_point_m"]
