"""The repository's cache of what never changes (session configuration, decided slots) keeps
replicas right: two repositories on one database (a SQLite file and the machine's
PostgreSQL), each with its own cache, as two service processes have.
"""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

import pytest

from service.db import DecisionRecord, Repository, SlotTakenError, make_engine
from service.db.cache import SessionCache
from service.db.writer import PendingDecision
from tests.service.flight_helpers import postgres_schema_url

CONFIG = {"uav": {"start_m": [-40.0, 0.0]}, "horizon": {"duration_s": 10, "slots": 6}}


def _decision(slot: int, digest: str = "a") -> DecisionRecord:
    return DecisionRecord(
        slot=slot,
        body_sha256=digest * 64,
        breaking_point_m=[float(slot), -float(slot)],
        power_w=[0.5, 1.5],
        rates_bps_hz=[0.25, 3.0 + slot],
        slot_rate_bps_hz=3.25 + slot,
        total_rate_bps_hz=sum(3.25 + n for n in range(1, slot + 1)),
        end_miss_m=0.0,
    )


def _url(backend: str, tmp_path: Path) -> str:
    if backend == "sqlite":
        return f"sqlite:///{tmp_path / 'shared.sqlite'}"
    return postgres_schema_url()


@pytest.fixture(params=["sqlite", "postgresql"])
def replicas(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[tuple[Repository, ...]]:
    url = _url(request.param, tmp_path)
    a, b = Repository(make_engine(url)), Repository(make_engine(url))
    a.create_schema()
    try:
        yield a, b
    finally:
        a.dispose()
        b.dispose()


def test_a_slot_decided_on_one_replica_is_seen_by_the_other(
    replicas: tuple[Repository, Repository],
) -> None:
    a, b = replicas
    session = a.create_session(CONFIG, 6)
    assert b.session_state(session.id, 1) is not None  # b caches the session at slot 0
    for slot in (1, 2):
        assert a.add_decision(session.pk, {"slot": slot}, _decision(slot))
    found = b.session_state(session.id, 3)
    assert found is not None
    record, previous, current = found
    assert record.last_slot == 2 and record.config == CONFIG
    assert previous == _decision(2) and current is None
    assert b.decisions(session.pk) == [_decision(1), _decision(2)]
    assert b.known_decisions(session.pk, 2) == [_decision(1), _decision(2)]
    assert a.add_decision(session.pk, {"slot": 3}, _decision(3))
    assert b.known_decisions(session.pk, 3) is None  # not seen here yet: read, not guessed
    assert b.decisions(session.pk, 0, through_slot=3)[-1] == _decision(3)
    assert b.decisions(session.pk, after_slot=1) == [_decision(2), _decision(3)]
    assert b.decisions(session.pk, after_slot=1, through_slot=2) == [_decision(2)]


def test_two_replicas_racing_on_a_slot_one_insert_wins(
    replicas: tuple[Repository, Repository],
) -> None:
    a, b = replicas
    session = a.create_session(CONFIG, 6)
    assert b.session_state(session.id, 1) is not None
    assert a.add_decision(session.pk, {"slot": 1}, _decision(1, "a"))
    with pytest.raises(SlotTakenError):
        b.add_decision(session.pk, {"slot": 1}, _decision(1, "b"))
    found = b.session_state(session.id, 1)
    assert found is not None and found[2] == _decision(1, "a")  # the winner's row
    assert a.decisions(session.pk) == b.decisions(session.pk) == [_decision(1, "a")]


def test_a_session_ended_on_another_replica_takes_no_decision(
    replicas: tuple[Repository, Repository],
) -> None:
    a, b = replicas
    session = a.create_session(CONFIG, 6)
    assert a.add_decision(session.pk, {"slot": 1}, _decision(1))
    assert b.end_session(session.id) is not None
    ended = a.get_session(session.id)  # cached here, yet the status is read
    assert ended is not None and ended.status == "ended" and ended.last_slot == 1
    assert not a.add_decision(session.pk, {"slot": 2}, _decision(2))
    assert a.known_decisions(session.pk, 2) is None
    assert b.decisions(session.pk) == [_decision(1)]  # rolled back, not stored


def test_a_forgotten_session_is_read_again(replicas: tuple[Repository, Repository]) -> None:
    a, _ = replicas
    a.cache = SessionCache(max_sessions=1)
    first = a.create_session(CONFIG, 6)
    for slot in (1, 2, 3):
        assert a.add_decision(first.pk, {"slot": slot}, _decision(slot))
    a.create_session(CONFIG, 6)  # pushes the first one out
    assert a.known_decisions(first.pk, 3) is None
    assert a.decisions(first.pk, 0, through_slot=3) == [_decision(n) for n in (1, 2, 3)]
    found = a.session_state(first.id, 4)
    assert found is not None and found[0].config == CONFIG and found[1] == _decision(3)


def test_the_cache_keeps_the_contiguous_slots_it_knows() -> None:
    cache = SessionCache()
    cache.put(1, "s", CONFIG, 6, datetime(2026, 12, 15, tzinfo=UTC))
    cache.add(1, [_decision(1), _decision(3)])
    assert cache.through(1) == 1
    assert cache.decisions(1, 0, 3) == []  # slot 2 is not known: nothing is made up
    cache.add(1, [_decision(2)])
    assert cache.through(1) == 3 and cache.decisions(1, 1, 3) == [_decision(2), _decision(3)]
    assert cache.session(1, "another id") is None
    cache.add(2, [_decision(1)])  # a session not cached: ignored
    assert cache.through(2) == 0


# Issue 24 section 5: decisions written together in one transaction (group commit) each
# keep the outcome they would have alone: stored, slot taken, session ended.
def test_one_batch_stores_each_decision_once_and_says_which_were_taken_or_ended(
    replicas: tuple[Repository, Repository],
) -> None:
    a, b = replicas
    live, other, ended = (a.create_session(CONFIG, 6) for _ in range(3))
    assert b.add_decision(other.pk, {"slot": 1}, _decision(1, "b"))  # another replica won
    assert b.end_session(ended.id) is not None
    batch = [
        PendingDecision(live.pk, {"slot": 1}, _decision(1)),
        PendingDecision(other.pk, {"slot": 1}, _decision(1)),
        PendingDecision(ended.pk, {"slot": 1}, _decision(1)),
        PendingDecision(live.pk, {"slot": 2}, _decision(2)),
        PendingDecision(live.pk, {"slot": 2}, _decision(2, "c")),  # the same slot again
    ]
    assert a.add_decisions(batch) == [True, None, False, True, None]
    assert [(d.slot, d.body_sha256[0]) for d in b.decisions(live.pk)] == [(1, "a"), (2, "a")]
    assert [d.body_sha256[0] for d in b.decisions(other.pk)] == ["b"]
    assert b.decisions(ended.pk) == []  # nothing stored for the ended session
    assert a.known_decisions(live.pk, 2) == [_decision(1), _decision(2)]


def test_the_writer_thread_answers_every_waiter(
    replicas: tuple[Repository, Repository],
) -> None:
    a, b = replicas
    sessions = [a.create_session(CONFIG, 6) for _ in range(5)]
    futures = [a.write_decision(s.pk, {"slot": n}, _decision(n)) for n in (1, 2) for s in sessions]
    again = a.write_decision(sessions[0].pk, {"slot": 1}, _decision(1))
    assert [f.result(timeout=60) for f in futures] == [True] * 10
    assert again.result(timeout=60) is None
    for s in sessions:
        assert [d.slot for d in b.decisions(s.pk)] == [1, 2]
