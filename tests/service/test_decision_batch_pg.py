"""Issue 24: on PostgreSQL a batch of decisions is one statement in autocommit
(``_INSERT_ACTIVE_BATCH``); each decision's outcome and stored row are what the
one-transaction path (:meth:`Repository.add_decision`) gives."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from sqlalchemy import text

from service.db import Repository, make_engine
from service.db.records import DecisionRecord
from service.db.writer import PendingDecision
from tests.service.flight_helpers import postgres_schema_url

COLUMNS = (
    "slot, body_sha256, body::text, breaking_point_m::text, power_w::text, rates_bps_hz::text,"
    " slot_rate_bps_hz, total_rate_bps_hz, end_miss_m, kinematics::text"
)


@pytest.fixture
def repo() -> Iterator[Repository]:
    repository = Repository(make_engine(postgres_schema_url()))
    repository.create_schema()
    yield repository
    repository.dispose()


def _decision(slot: int, kinematics: bool = False) -> DecisionRecord:
    return DecisionRecord(
        slot=slot,
        body_sha256=f"{slot:064d}",
        breaking_point_m=[0.1 * slot, -1e-17],
        power_w=[1.0 / 3.0, 2.5],
        rates_bps_hz=[1.234567890123, 0.0],
        slot_rate_bps_hz=2.0 / 7.0,
        total_rate_bps_hz=1e300,
        end_miss_m=0.0,
        kinematics={"velocity_mps": [1.5, -0.0], "trajectory": {"a": [1, 2]}}
        if kinematics
        else None,
    )


def _rows(repo: Repository, pk: int) -> list[tuple[object, ...]]:
    with repo.engine.connect() as conn:
        query = f"SELECT {COLUMNS} FROM session_slots WHERE session_pk = :pk ORDER BY slot"
        return [tuple(r) for r in conn.execute(text(query), {"pk": pk})]


def test_a_batch_stores_what_one_transaction_stores_and_gives_each_outcome(
    repo: Repository,
) -> None:
    assert repo._write_engine is not repo.engine
    body = {"slot": 1, "groups": [{"name": "g", "users": [{"position_m": [1.0, 2.0]}]}]}
    alone = repo.create_session({"k": 1}, 4).pk
    batched = repo.create_session({"k": 1}, 4).pk
    ended = repo.create_session({"k": 1}, 4)
    for slot, kin in ((1, False), (2, True)):
        assert repo.add_decision(alone, body, _decision(slot, kin)) is True
    first = [
        PendingDecision(batched, body, _decision(1)),
        PendingDecision(ended.pk, body, _decision(1)),
    ]
    assert repo.add_decisions(first) == [True, True]
    assert repo.end_session(ended.id) is not None
    batch = [
        PendingDecision(batched, body, _decision(2, True)),
        PendingDecision(batched, body, _decision(1)),  # taken (a re-send, another replica)
        PendingDecision(ended.pk, body, _decision(2)),  # its session was ended
        PendingDecision(batched, body, _decision(2, True)),  # the same slot twice in a batch
    ]
    assert repo.add_decisions(batch) == [True, None, False, None]
    assert _rows(repo, batched) == _rows(repo, alone)
    assert [r[0] for r in _rows(repo, ended.pk)] == [1]
