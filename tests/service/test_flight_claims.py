"""The vehicle claim in the database: two processes claiming one vehicle at the same instant,
exactly one wins, on a SQLite file and on the machine's PostgreSQL; release, renewal, take-over.
"""

from __future__ import annotations

import multiprocessing
import uuid
from pathlib import Path
from typing import Any

import pytest

from service.db import Repository, SessionFlyingError, VehicleClaimedError, make_engine
from tests.service.flight_helpers import postgres_schema_url

ROUNDS = 12


def _claimant(url: str, name: str, sessions: list[tuple[int, str]], vehicles: list[str],
              barrier: Any, results: Any) -> None:  # fmt: skip
    """One replica: at each round, wait for the other, then claim the round's vehicle."""
    repo = Repository(make_engine(url))
    try:
        for vehicle, (session_pk, session_id) in zip(vehicles, sessions, strict=True):
            barrier.wait(timeout=60)
            try:
                repo.flights.create(
                    flight_id=uuid.uuid4().hex,
                    session_pk=session_pk,
                    session_id=session_id,
                    vehicle=vehicle,
                    owner=name,
                    state="preparing",
                    request={},
                    view={},
                )
                results.put((vehicle, name, "won", session_id))
            except VehicleClaimedError as exc:
                holder = exc.claim.session_id if exc.claim is not None else None
                results.put((vehicle, name, "lost", holder))
            except Exception as exc:  # reported, so that the test fails with the reason
                results.put((vehicle, name, "error", repr(exc)))
    finally:
        repo.dispose()


def _race(url: str) -> None:
    repo = Repository(make_engine(url))
    repo.create_schema()
    tag = uuid.uuid4().hex[:8]
    vehicles = [f"race-{tag}-{n}" for n in range(ROUNDS)]
    own = {
        who: [(s.pk, s.id) for s in (repo.create_session({}, 1) for _ in range(ROUNDS))]
        for who in ("a", "b")
    }
    context = multiprocessing.get_context("spawn")
    barrier, results = context.Barrier(2), context.Queue()
    procs = [
        context.Process(target=_claimant, args=(url, who, own[who], vehicles, barrier, results))
        for who in ("a", "b")
    ]
    for proc in procs:
        proc.start()
    outcomes = [results.get(timeout=120) for _ in range(2 * ROUNDS)]
    for proc in procs:
        proc.join(timeout=60)
        assert proc.exitcode == 0
    errors = [o for o in outcomes if o[2] == "error"]
    assert not errors, errors
    for vehicle in vehicles:
        mine = sorted((o for o in outcomes if o[0] == vehicle), key=lambda o: o[2])
        assert [o[2] for o in mine] == ["lost", "won"], mine
        winner_session = mine[1][3]
        assert mine[0][3] == winner_session  # the loser is told who holds the vehicle
        claim = repo.flights.claim(vehicle)
        assert claim is not None and claim.session_id == winner_session
    repo.dispose()


def test_two_processes_claiming_one_vehicle_on_sqlite_exactly_one_wins(tmp_path: Path) -> None:
    _race(f"sqlite:///{tmp_path / 'claims.db'}")


@pytest.fixture(scope="module")
def machine_postgres() -> str:
    return postgres_schema_url()


def test_two_processes_claiming_one_vehicle_on_postgresql_exactly_one_wins(
    machine_postgres: str,
) -> None:
    _race(machine_postgres)


def _store(tmp_path: Path) -> Repository:
    repo = Repository(make_engine(f"sqlite:///{tmp_path / 'one.db'}"))
    repo.create_schema()
    return repo


def _create(repo: Repository, vehicle: str, owner: str = "me") -> tuple[str, str]:
    session = repo.create_session({}, 3)
    flight_id = uuid.uuid4().hex
    repo.flights.create(
        flight_id=flight_id,
        session_pk=session.pk,
        session_id=session.id,
        vehicle=vehicle,
        owner=owner,
        state="preparing",
        request={"vehicle": vehicle},
        view={"state": "preparing"},
    )
    return flight_id, session.id


def test_claim_is_released_with_the_final_state_and_the_vehicle_can_be_claimed_again(
    tmp_path: Path,
) -> None:
    repo = _store(tmp_path)
    flight_id, session_id = _create(repo, "uav1")
    with pytest.raises(VehicleClaimedError) as caught:
        _create(repo, "uav1")
    assert caught.value.claim is not None and caught.value.claim.session_id == session_id
    assert repo.flights.save(
        flight_id, state="flying", view={"state": "flying"}, snapshot={"k": 1}, ended=False
    )
    assert repo.flights.claim("uav1") is not None
    assert repo.flights.save(
        flight_id, state="done", view={"state": "done"}, snapshot={"k": 2}, ended=True
    )
    assert repo.flights.claim("uav1") is None
    stored = repo.flights.get(flight_id)
    assert stored is not None and stored.state == "done" and stored.snapshot == {"k": 2}
    assert stored.ended_at is not None
    # An ended flight is not written again.
    assert not repo.flights.save(flight_id, state="flying", view={}, snapshot=None, ended=False)
    _create(repo, "uav1")


def test_a_session_flies_one_vehicle_at_a_time(tmp_path: Path) -> None:
    repo = _store(tmp_path)
    session = repo.create_session({}, 3)
    common = {"session_pk": session.pk, "session_id": session.id, "owner": "me",
              "state": "preparing", "request": {}, "view": {}}  # fmt: skip
    repo.flights.create(flight_id=uuid.uuid4().hex, vehicle="uav1", **common)
    with pytest.raises(SessionFlyingError):
        repo.flights.create(flight_id=uuid.uuid4().hex, vehicle="uav2", **common)
    assert repo.flights.claim("uav2") is None  # the refused flight's claim was rolled back


def test_renewal_and_take_over_are_compare_and_set(tmp_path: Path) -> None:
    repo = _store(tmp_path)
    flight_id, _ = _create(repo, "uav1", owner="old")
    assert repo.flights.renew("old", [flight_id]) == {flight_id}
    assert repo.flights.renew("someone-else", [flight_id]) == set()
    seen = repo.flights.claim("uav1")
    assert seen is not None and seen.epoch == 0
    taken = repo.flights.take_over(seen, "new")
    assert taken is not None and taken.owner == "new" and taken.epoch == 1
    # A second taker that saw the same claim loses; the old owner's renewal finds nothing.
    assert repo.flights.take_over(seen, "third") is None
    assert repo.flights.renew("old", [flight_id]) == set()
    assert repo.flights.renew("new", [flight_id]) == {flight_id}


def test_abort_request_is_stored_for_the_driving_instance(tmp_path: Path) -> None:
    repo = _store(tmp_path)
    flight_id, session_id = _create(repo, "uav1")
    assert repo.flights.request_abort(flight_id, "rtl")
    latest = repo.flights.latest(session_id)
    assert latest is not None and latest.abort_action == "rtl"
    repo.flights.save(flight_id, state="aborted", view={}, snapshot=None, ended=True)
    assert not repo.flights.request_abort(flight_id, "hold")
    assert [f.id for f in repo.flights.unended()] == []
