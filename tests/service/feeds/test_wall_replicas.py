"""Two replicas on one database file: one decides each deadline; when the deciding one
dies, the other decides the next deadline within one slot; a restarted one loses no
stored position and decides no slot twice."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from tests.service.conftest import AUTH, AsgiClient, make_settings
from tests.service.feeds.helpers import user_positions, wait_until, wall_session


def _report(client: AsgiClient, sid: str) -> None:
    positions = [
        {"user": u, "position_m": p, "time": time.time()} for u, p in user_positions().items()
    ]
    client.post(f"/v1/sessions/{sid}/positions", json={"positions": positions})


@pytest.mark.timeout(120)
def test_a_dead_replicas_next_deadline_is_decided_by_the_other_within_one_slot(
    tmp_path: Path,
) -> None:
    settings = make_settings(tmp_path, clock_poll_s=0.05)
    first, second = AsgiClient(settings, headers=AUTH), AsgiClient(settings, headers=AUTH)
    clients = {"first": first, "second": second}
    try:
        body = wall_session(slots=8, speedup=1.0)  # slots of 1.25 s, leases of 0.625 s
        sid = first.post("/v1/sessions", json=body).json()["id"]
        repo = first.app.state.skycast.repo
        pk = repo.get_session(sid).pk
        assert wait_until(
            lambda: (_report(second, sid), repo.get_session(sid).last_slot >= 2)[1], 20, step_s=0.2
        )
        owner = repo.positions.clock(pk)["owner"]
        holder = next(n for n, c in clients.items() if c.app.state.wall_scheduler.owner == owner)
        survivor = clients["second" if holder == "first" else "first"]
        clients.pop(holder).close()  # its lease stays in the database, unrenewed: dead
        killed_at_slot = repo.get_session(sid).last_slot
        assert wait_until(
            lambda: (
                _report(survivor, sid),
                survivor.get(f"/v1/sessions/{sid}").json()["status"] == "complete",
            )[1],
            30,
            step_s=0.2,
        )
        records = survivor.get(f"/v1/sessions/{sid}/feed").json()["slots"]
        assert [r["slot"] for r in records] == list(range(1, 9))
        after = records[killed_at_slot:]
        slot_s = 10 / 8
        assert all(r["late_s"] < slot_s for r in after), [r["late_s"] for r in after]
        assert survivor.get(f"/v1/sessions/{sid}/feed").json()["clock"]["lease"]["finished"]
        # A restarted replica: every stored position is there, no slot is decided again.
        restarted = AsgiClient(settings, headers=AUTH)
        clients["restarted"] = restarted
        stored = restarted.app.state.skycast.repo.positions.latest(list(user_positions()))
        assert len(stored) == 15
        time.sleep(0.5)
        decided = restarted.app.state.skycast.repo.decisions_after(pk, 0)
        assert [d.slot for d, _ in decided] == list(range(1, 9))
    finally:
        for client in clients.values():
            client.close()
