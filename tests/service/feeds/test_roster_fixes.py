"""The wall scheduler's fast path (issue 23): fixes kept between deadlines, read again only
where they changed (on both databases, whatever the commit order), and the same selection,
body, digest and decision as the general path for the same stored fixes."""

from __future__ import annotations

import contextlib
import json
import random
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pymap3d
import pytest
from sqlalchemy import Engine
from sqlalchemy.orm import Session

from service.api import online, wallslot
from service.api.scheduler import slot_update
from service.api.schemas import SlotUpdate
from service.api.tasks import decide_slot
from service.api.wallclock import iso, take_clock
from service.db import DecisionRecord, Repository
from service.db.positions import PositionStore
from service.feeds.clock import ClockConfig, StoredFix, select_users
from service.feeds.roster import RosterFixes
from tests.service.conftest import AUTH, AsgiClient, make_settings, session_request
from tests.service.db_helpers import NewDatabase, engines, new_database
from tests.service.feeds.helpers import (
    ORIGIN,
    geodetic,
    user_positions,
    wait_until,
    wall_session,
)
from tests.service.feeds.test_position_store import fix, repository

BACKENDS = ["sqlite", "postgresql"]
__all__ = ["engines", "new_database"]
GROUPS = ["g1", "g2", "g3"]


def _kept_equals_stored(kept: RosterFixes, repo: Repository) -> None:
    stored = {f.user: f for f in repo.positions.latest(kept.users)}
    assert {u: f for u, f in zip(kept.users, kept.fixes, strict=True) if f is not None} == stored


def _config(users: list[str]) -> ClockConfig:
    roster = [{"user": u, "group": GROUPS[i % 3]} for i, u in enumerate(users)]
    clock = take_clock(wall_session(roster=roster, max_age_s=3.0), time.time())
    assert clock is not None
    return ClockConfig.from_json(clock)


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
def test_a_changed_read_brings_the_kept_fixes_to_what_is_stored(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    repo = repository(new_database, engines)
    users = [f"u{i}" for i in range(30)]
    kept = RosterFixes(_config(users), GROUPS)
    store = repo.positions
    store.add_fixes([(fix(u, 100.0), 100.0) for u in users[:20]] + [(fix("other", 1.0), 1.0)])
    kept.update(*store.latest_since(kept.users, kept.cursor))
    _kept_equals_stored(kept, repo)
    # New users, newer fixes, an older fix delivered late (no change), someone else's.
    store.add_fixes([(fix(u, 101.0, 48.5), 101.0) for u in users[15:25]])
    store.add_fixes([(fix("u0", 50.0, 47.0), 102.0), (fix("other", 2.0), 2.0)])
    changed, cursor = store.latest_since(kept.users, kept.cursor)
    assert {f.user for f in changed} >= {f"u{i}" for i in range(15, 25)}
    assert len(changed) < 20  # only what changed is read (and maybe u0, other)
    kept.update(changed, cursor)
    _kept_equals_stored(kept, repo)
    store.prune(keep_per_user=1)
    nothing, cursor = store.latest_since(kept.users, kept.cursor)
    assert nothing == []
    kept.update(nothing, cursor)
    store.add_fixes([(fix("u29", 103.0), 103.0)])
    kept.update(*store.latest_since(kept.users, kept.cursor))
    _kept_equals_stored(kept, repo)


@pytest.mark.parametrize("new_database", ["postgresql"], indirect=True)
def test_a_fix_committed_after_a_read_that_missed_it_is_read_next_whatever_its_key(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    # PostgreSQL: a transaction takes its history keys before one that commits first; a
    # cursor of keys would skip it, the snapshot cursor does not.
    repo = repository(new_database, engines)
    users = ["early", "late"]
    kept = RosterFixes(_config(users), GROUPS)
    kept.update(*repo.positions.latest_since(kept.users, kept.cursor))
    with Session(repo.engine) as slow:
        PositionStore(lambda: contextlib.nullcontext(slow)).add_fixes(
            [(fix("early", 200.0, 47.5), 200.0)]
        )  # written, not committed
        repo.positions.add_fixes([(fix("late", 201.0), 201.0)])  # committed, a higher key
        kept.update(*repo.positions.latest_since(kept.users, kept.cursor))
        assert [f is not None for f in kept.fixes] == [False, True]
        slow.commit()
    changed, cursor = repo.positions.latest_since(kept.users, kept.cursor)
    assert "early" in {f.user for f in changed}
    kept.update(changed, cursor)
    _kept_equals_stored(kept, repo)


def _random_fixes(users: list[str], now_s: float, seed: int) -> Iterator[StoredFix]:
    rng = random.Random(seed)
    for user in users:
        kind = rng.random()
        if kind < 0.1:
            continue  # never reported
        time_s = now_s - rng.uniform(0, 4.0)  # some stale (max_age_s 3)
        if kind < 0.15:
            time_s = now_s + rng.uniform(4.0, 8.0)  # some from the future
        accuracy = None if kind < 0.3 else rng.choice([1.0, 5.0, 49.9, 50.0, 50.1, 200.0])
        east, north = rng.uniform(-300, 300), rng.uniform(-300, 300)
        if kind < 0.5:  # reported in metres
            yield StoredFix(user, time_s, None, None, None, (east, north), accuracy, "skycast")
        else:
            lat, lon, _ = pymap3d.enu2geodetic(
                east, north, 0.0, ORIGIN["lat_deg"], ORIGIN["lon_deg"], ORIGIN["alt_m"]
            )
            yield StoredFix(user, time_s, float(lat), float(lon), 30.0, None, accuracy, "owntracks")


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_kept_fixes_select_and_decide_as_the_general_path(seed: int) -> None:
    users = [f"user-{i:04d}/phone" for i in range(400)]
    random.Random(seed).shuffle(users)
    config = _config(users)
    kept = RosterFixes(config, GROUPS)
    now_s = time.time()
    fixes = list(_random_fixes(users, now_s, seed))
    # Taken in several reads, as before a deadline (later reads replace earlier fixes).
    kept.update(fixes[: len(fixes) // 2], None)
    kept.update([f._replace(time_s=f.time_s - 100.0) for f in fixes[-50:]], None)
    kept.update(fixes[len(fixes) // 2 :], None)

    general = select_users(fixes, config, GROUPS, now_s)
    update = SlotUpdate.model_validate(slot_update(general, 3))
    fast = kept.select(3, now_s)

    assert fast.used() == general.used and fast.absent() == general.absent
    assert {r["reason"] for r in fast.absent()} == {"stale", "future", "inaccurate", "no_fix"}
    body = update.model_dump(mode="json")
    assert fast.body() == body
    assert fast.digest == online.body_digest(update)
    assert fast.groups_json == json.dumps(body["groups"], separators=(",", ":"))
    assert fast.finite
    # The stored row's text is the general path's stored body.
    outcome = {"kind": "decided", "reason": None, "unmet_groups": [], "waived_groups": []}
    deadline_s = now_s - 0.001
    record = {
        "deadline": iso(deadline_s),
        "selected_at": iso(now_s),
        "late_s": round(now_s - deadline_s, 4),
        "used": general.used,
        "absent": general.absent,
        "outcome": outcome,
    }
    text = wallslot.stored_json(fast, deadline_s, now_s, outcome)
    assert json.loads(text) == {**body, "clock": record}
    request = wall_session(roster=[{"user": u, "group": config.roster[u]} for u in users])
    request["clock"] = take_clock(request, now_s)
    state = SimpleNamespace(settings=SimpleNamespace(max_users_per_group=1000))
    served = online.users_by_group(state, GROUPS, update)  # type: ignore[arg-type]
    for mine, theirs in zip(fast.users, served, strict=True):
        assert np.array_equal(mine, np.asarray(theirs, dtype=float).reshape(-1, 2))
        assert mine.tobytes() == np.asarray(theirs, dtype=float).reshape(-1, 2).tobytes()
    expected = decide_slot(online.single_payload(request, 3, None, served))
    assert decide_slot(online.single_payload(request, 3, None, fast.users)) == expected


def _report(client: AsgiClient, sid: str) -> None:
    positions = [
        {"user": u, "lat": lat, "lon": lon, "accuracy_m": 4.0}
        for u, (lat, lon) in ((u, geodetic(p)) for u, p in user_positions().items())
    ]
    client.post(f"/v1/sessions/{sid}/positions", json={"positions": positions})


def _complete(client: AsgiClient, sid: str) -> bool:
    _report(client, sid)
    return bool(client.get(f"/v1/sessions/{sid}").json()["status"] == "complete")


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
def test_a_fast_wall_slot_is_stored_as_the_general_path_would_store_it(
    tmp_path: Path, new_database: NewDatabase
) -> None:
    settings = make_settings(tmp_path, clock_poll_s=0.05, database_url=new_database())
    with contextlib.closing(AsgiClient(settings, headers=AUTH)) as api:
        body = wall_session(slots=3)
        sid = api.post("/v1/sessions", json=body).json()["id"]
        assert wait_until(lambda: _complete(api, sid), timeout_s=30, step_s=0.2)
        phases = api.app.state.wall_scheduler.phases_s
        assert len(phases) == 3 and all("commit" in p for p in phases)  # the fast path
        scheduler = api.app.state.wall_scheduler
        assert wait_until(lambda: sid not in scheduler._kept, 5)  # let go once complete
        repo = api.app.state.skycast.repo
        stored = repo.decisions_after(repo.get_session(sid).pk, 0)
        # The same body decides the same slot on a client session of the same config.
        client_sid = api.post("/v1/sessions", json=session_request(slots=3)).json()["id"]
        for decision, slot_body in stored:
            assert set(slot_body) == {"slot", "groups", "clock"}
            update = {"slot": slot_body["slot"], "groups": slot_body["groups"]}
            assert decision.body_sha256 == online.body_digest(update)
            assert len(slot_body["clock"]["used"]) == 15
            assert slot_body["clock"]["outcome"]["kind"] == "decided"
            answer = api.post(f"/v1/sessions/{client_sid}/slots", json=update).json()
            assert answer["breaking_point_m"] == decision.breaking_point_m
            assert answer["power_w"] == decision.power_w
            assert answer["rates_bps_hz"] == decision.rates_bps_hz
            assert answer["total_rate_bps_hz"] == decision.total_rate_bps_hz


def test_a_solver_error_on_the_fast_path_skips_the_slot_and_the_session_goes_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def failing(payload: dict[str, Any]) -> dict[str, Any]:
        if payload["slot"] == 2 and payload["users"] and len(payload["users"][0]) > 1:
            raise RuntimeError("kernel fault")
        return decide_slot(payload)

    monkeypatch.setattr(wallslot, "decide_slot", failing)
    settings = make_settings(tmp_path, clock_poll_s=0.05)
    with contextlib.closing(AsgiClient(settings, headers=AUTH)) as api:
        sid = api.post("/v1/sessions", json=wall_session(slots=3)).json()["id"]
        assert wait_until(lambda: _complete(api, sid), timeout_s=30, step_s=0.2)
        outcomes = api.get(f"/v1/sessions/{sid}").json()["slot_outcomes"]
    assert [(o["kind"], o["reason"]) for o in outcomes] == [
        ("decided", None),
        ("skipped", "error"),
        ("decided", None),
    ]
    assert "kernel fault" in outcomes[1]["detail"]


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
def test_a_wall_decision_with_its_body_as_text_is_stored_once_and_not_for_an_ended_session(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    repo = repository(new_database, engines)
    record = repo.create_session(session_request(slots=3), 3, wall_clock=True)
    body = {"slot": 1, "groups": [{"name": "g1", "users": []}], "clock": {"used": [], "x": 1.5}}
    decision = DecisionRecord(1, "a" * 64, [1.0, 2.0], [0.5, 0.0, 0.0], [2.0, 0, 0], 2.0, 2.0, 0.0)
    text = json.dumps(body, separators=(",", ":"))
    assert repo.positions.add_wall_decision(record.pk, text, decision) is True
    assert repo.positions.add_wall_decision(record.pk, text, decision) is None  # taken
    ((stored, stored_body),) = repo.decisions_after(record.pk, 0)
    assert stored_body == body and stored == decision
    assert repo.positions.outcomes(record.pk) == [(1, None)]  # a JSON path reads into it
    repo.end_session(record.id)
    second = DecisionRecord(2, "b" * 64, [1.0, 2.0], [0.5, 0.0, 0.0], [2.0, 0, 0], 2.0, 4.0, 0.0)
    assert repo.positions.add_wall_decision(record.pk, text, second) is False
    assert [d.slot for d, _ in repo.decisions_after(record.pk, 0)] == [1]
