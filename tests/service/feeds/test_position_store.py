"""Fixes and wall-clock leases in a real database (SQLite file and PostgreSQL)."""

from __future__ import annotations

import time

import pytest
from sqlalchemy import Engine

from service.db import DecisionRecord, Repository
from service.feeds.record import Fix
from tests.service.conftest import session_request
from tests.service.db_helpers import NewDatabase, engines, new_database, open_engine

BACKENDS = ["sqlite", "postgresql"]
__all__ = ["engines", "new_database"]


def repository(new_database: NewDatabase, engines: list[Engine]) -> Repository:
    repo = Repository(open_engine(new_database(), engines))
    repo.create_schema()
    return repo


def fix(user: str, time_s: float, lat: float = 48.0) -> Fix:
    return Fix(user, "owntracks", time_s, lat, 2.0, 10.0, None, 4.0, 1.0)


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
def test_latest_fix_per_user_never_goes_back_in_time_and_history_is_bounded(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    repo = repository(new_database, engines)
    store = repo.positions
    assert store.add_fixes([(fix("a/p", 100.0, 48.1), 101.0), (fix("b", 100.0), 101.0)]) == 2
    store.add_fixes([(fix("a/p", 90.0, 47.0), 102.0)])  # late delivery of an older fix
    store.add_fixes([(fix("a/p", 110.0, 48.2), 111.0), (fix("a/p", 105.0, 48.15), 111.0)])
    latest = {f.user: f for f in store.latest()}
    assert (latest["a/p"].time_s, latest["a/p"].lat_deg) == (110.0, 48.2)
    assert [f.user for f in store.latest(["b", "nobody"])] == ["b"]
    assert [f.time_s for f in store.history("a/p", 10)] == [105.0, 110.0, 90.0, 100.0]
    assert store.prune(keep_per_user=2) == 2
    assert [f.time_s for f in store.history("a/p", 10)] == [105.0, 110.0]
    assert [f.time_s for f in store.history("b", 10)] == [100.0]


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
def test_a_local_fix_keeps_its_metres_and_a_fix_without_time_takes_the_arrival(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    repo = repository(new_database, engines)
    repo.positions.add_fixes([(Fix("u", "skycast", None, position_m=(3.0, -4.0)), 500.0)])
    (stored,) = repo.positions.latest()
    assert (stored.position_m, stored.time_s, stored.lat_deg) == ((3.0, -4.0), 500.0, None)


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
def test_one_replica_holds_a_wall_lease_until_it_stops_renewing(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    url = new_database()
    first = Repository(open_engine(url, engines))
    first.create_schema()
    second = Repository(open_engine(url, engines))
    record = first.create_session(session_request(), 6, wall_clock=True)
    first.create_session(session_request(), 6)  # a client session has no lease row
    assert first.positions.open_clocks() == [(record.pk, record.id)]
    assert first.positions.hold(record.pk, "one", lease_s=0.4)
    assert not second.positions.hold(record.pk, "two", lease_s=0.4)
    assert first.positions.hold(record.pk, "one", lease_s=0.4)  # renewed
    time.sleep(0.6)  # "one" died: its lease ran out by the database's clock
    assert second.positions.hold(record.pk, "two", lease_s=0.4)
    assert not first.positions.hold(record.pk, "one", lease_s=0.4)
    assert first.positions.clock(record.pk) == {"owner": "two", "epoch": 2, "finished": False}
    second.positions.finish(record.pk, "two")
    assert first.positions.open_clocks() == []
    assert not second.positions.hold(record.pk, "two", lease_s=0.4)


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
def test_outcomes_are_read_from_each_slot_bodys_clock_record_in_slot_order(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    repo = repository(new_database, engines)
    record = repo.create_session(session_request(slots=3), 3, wall_clock=True)
    skipped = {"kind": "skipped", "reason": "timeout", "unmet_groups": ["g1"], "detail": "x"}
    bodies = {
        2: {"slot": 2, "clock": {"used": [], "outcome": skipped}},
        1: {"slot": 1, "clock": {"used": [], "outcome": {"kind": "decided", "reason": None}}},
        3: {"slot": 3},  # no clock record (a slot stored before outcomes were)
    }
    for slot in (1, 2, 3):
        decision = DecisionRecord(slot, f"{slot:064d}", [0.0, 0.0], [1.0], [1.0], 1.0, 1.0, 0.0)
        assert repo.add_decision(record.pk, bodies[slot], decision)
    assert repo.positions.outcomes(record.pk) == [
        (1, {"kind": "decided", "reason": None}),
        (2, skipped),
        (3, None),
    ]


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
def test_latest_by_roster_in_one_parameter_is_the_same_rows_as_filtering_every_row(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    """The deadline's read (users in one parameter, more than SQLite's old 999 bound
    parameters) gives exactly the rows of those users, quotes and all."""
    repo = repository(new_database, engines)
    users = [f"u{i:04d}/phone" for i in range(1500)] + ['o\'brien/"x"', "ünï/ç"]
    repo.positions.add_fixes(
        [(fix(u, 100.0 + i, 48.0 + i * 1e-6), 200.0) for i, u in enumerate(users)]
    )
    repo.positions.add_fixes([(Fix("local", "skycast", 150.0, position_m=(1.5, -2.5)), 151.0)])
    every = {f.user: f for f in repo.positions.latest()}
    assert len(every) == len(users) + 1
    wanted = [*users[::3], "local", "nobody", users[0]]
    got = repo.positions.latest(wanted)
    assert sorted(f.user for f in got) == sorted(set(wanted) - {"nobody"})
    assert {f.user: f for f in got} == {u: every[u] for u in set(wanted) - {"nobody"}}
    assert every["local"].position_m == (1.5, -2.5) and every['o\'brien/"x"'].time_s == 1600.0
    assert repo.positions.latest([]) == []
