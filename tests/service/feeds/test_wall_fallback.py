"""A wall slot that cannot be decided as asked is decided with a recorded fallback
(issue 23): the session moves past it, and the later slots are decided normally."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from service.api.errors import SolveTimeoutError
from service.feeds.record import unix_time
from tests.service.conftest import AUTH, AsgiClient, make_settings, session_request
from tests.service.feeds.helpers import user_positions, wait_until, wall_session

FAR_M = [1e5, 1e5]  # 100 km out: no power within the budget serves this user's group


@pytest.fixture
def api(tmp_path: Path) -> Iterator[AsgiClient]:
    client = AsgiClient(make_settings(tmp_path, clock_poll_s=0.05), headers=AUTH)
    yield client
    client.close()


def _report(client: AsgiClient, sid: str, skip: str | None = None) -> None:
    positions = [
        {"user": u, "position_m": p, "time": time.time()}
        for u, p in user_positions().items()
        if u != skip
    ]
    client.post(f"/v1/sessions/{sid}/positions", json={"positions": positions})


def _run_to_completion(client: AsgiClient, sid: str, skip: str | None = None) -> dict[str, Any]:
    def complete() -> bool:
        _report(client, sid, skip)
        return client.get(f"/v1/sessions/{sid}").json()["status"] == "complete"

    assert wait_until(complete, timeout_s=40, step_s=0.2)
    return client.get(f"/v1/sessions/{sid}").json()


def test_an_infeasible_wall_slot_is_degraded_for_the_short_group_and_the_session_moves_on(
    api: AsgiClient,
) -> None:
    # Slots of 2 s; a fix counts for 1.5 s.  g1-u1 reports once, from out of reach, with the
    # first deadline as its fix time: fresh at slot 1 only, stale from slot 2 on.
    body = wall_session(slots=4, speedup=1.25, max_age_s=1.5)
    created = api.post("/v1/sessions", json=body).json()
    sid, t0_s = created["id"], unix_time(created["clock"]["t0"], "t0")
    far = {"user": "g1-u1", "position_m": FAR_M, "time": t0_s}
    taken = api.post(f"/v1/sessions/{sid}/positions", json={"positions": [far]}).json()
    assert taken["taken"] == 1
    history = _run_to_completion(api, sid, skip="g1-u1")
    slots = api.get(f"/v1/sessions/{sid}/feed").json()["slots"]
    assert [s["slot"] for s in slots] == [1, 2, 3, 4]
    first = slots[0]
    assert "g1-u1" in {u["user"] for u in first["used"]}, first  # decided within 1.5 s
    assert first["outcome"]["kind"] == "degraded"
    assert first["outcome"]["reason"] == "infeasible"
    assert first["outcome"]["waived_groups"] == ["g1"]
    assert first["outcome"]["unmet_groups"] == ["g1"]
    assert "g1" in first["outcome"]["detail"]
    # The other groups' minimum rates still hold in the slot decided; g1's did not.
    minimum = [g["min_rate_bps_hz"] for g in body["groups"]]
    rates = history["rates_bps_hz"][0]
    assert rates[0] < minimum[0]
    assert all(r >= m - 1e-9 for r, m in zip(rates[1:], minimum[1:], strict=True))
    # Later slots: the far fix is stale, every minimum rate holds, decided as asked.
    for record, slot_rates in zip(slots[1:], history["rates_bps_hz"][1:], strict=True):
        assert "g1-u1" in {a["user"] for a in record["absent"]}
        assert record["outcome"] == {
            "kind": "decided",
            "reason": None,
            "unmet_groups": [],
            "waived_groups": [],
        }
        assert all(r >= m - 1e-9 for r, m in zip(slot_rates, minimum, strict=True))
    # GET /v1/sessions/{id} shows the same outcomes, one per decided slot.
    assert history["slot_outcomes"] == [
        {"slot": s["slot"], "detail": None, **s["outcome"]} for s in slots
    ]
    assert history["slot_outcomes"][0]["kind"] == "degraded"


@pytest.fixture
def general_api(tmp_path: Path) -> Iterator[AsgiClient]:
    """The general path only: a solve that can time out is one in a solver process (the
    fast path decides a cheap slot in the scheduler's thread, where nothing times out)."""
    settings = make_settings(tmp_path, clock_poll_s=0.05, wall_fast_path=False)
    client = AsgiClient(settings, headers=AUTH)
    yield client
    client.close()


def test_a_wall_slot_whose_solve_times_out_is_held_with_zero_power_and_recorded(
    general_api: AsgiClient,
) -> None:
    api = general_api
    pool = api.app.state.skycast.slot_pool
    solve = pool.run
    timed_out: list[int] = []

    async def run(task: str, payload: Any, timeout_s: float) -> Any:
        if task == "slot" and payload["slot"] == 2:
            timed_out.append(payload["slot"])
            raise SolveTimeoutError("slot", timeout_s, queued=False)
        return await solve(task, payload, timeout_s)

    pool.run = run  # the solver of slot 2 times out, every time it is asked
    body = wall_session(slots=4, speedup=4.0)
    sid = api.post("/v1/sessions", json=body).json()["id"]
    history = _run_to_completion(api, sid)
    assert timed_out == [2]  # asked once: no retry on every pass
    slots = api.get(f"/v1/sessions/{sid}/feed").json()["slots"]
    assert [s["slot"] for s in slots] == [1, 2, 3, 4]
    held = slots[1]["outcome"]
    assert (held["kind"], held["reason"]) == ("skipped", "timeout")
    assert held["unmet_groups"] == ["g1", "g2", "g3"] and "within" in held["detail"]
    assert history["power_w"][1] == [0.0, 0.0, 0.0]
    assert history["rates_bps_hz"][1] == [0.0, 0.0, 0.0]
    points = history["breaking_points_m"]
    # Held where slot 1 left it, or moved towards the end just as far as reachability needs.
    step_m = body["uav"]["max_speed_mps"] * history["slot_duration_s"]
    end, before, after = (np.array(p, dtype=float) for p in (body["uav"]["end_m"], *points[1:3]))
    left_m = float(np.linalg.norm(after - end))
    assert left_m <= 2 * step_m * (1 + 1e-9)
    if not np.array_equal(after, before):
        assert left_m == pytest.approx(2 * step_m, rel=1e-9)
        assert float(np.linalg.norm(after - before)) <= step_m * (1 + 1e-9)
    assert [s["outcome"]["kind"] for s in slots] == ["decided", "skipped", "decided", "decided"]
    outcomes = history["slot_outcomes"]
    assert [(o["slot"], o["kind"]) for o in outcomes] == [
        (1, "decided"),
        (2, "skipped"),
        (3, "decided"),
        (4, "decided"),
    ]
    assert outcomes[1] == {"slot": 2, **held}
    assert points[-1] == body["uav"]["end_m"]
    # The counter an operator alerts on.
    metrics = api.get("/metrics").text
    assert 'skycast_wall_fallbacks_total{kind="skipped",reason="timeout"} 1.0' in metrics


def test_a_client_sessions_history_has_no_slot_outcomes(api: AsgiClient) -> None:
    sid = api.post("/v1/sessions", json=session_request(slots=3)).json()["id"]
    history = api.get(f"/v1/sessions/{sid}").json()
    assert "slot_outcomes" not in history and "clock" not in history
    assert history["slot"] == 0
