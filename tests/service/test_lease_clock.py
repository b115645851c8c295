"""Vehicle leases are timed by the database's clock: a replica whose own clock is 10 s ahead
or behind cannot take a live lease, and still takes an expired one on time, on a SQLite
file and on the machine's PostgreSQL.

Two replicas are two repositories on one database; a replica's skewed clock is every
``utcnow`` the database code reads, moved while that replica's calls run.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime, timedelta

import pytest

from service.db import ClaimRecord, Repository, make_engine, models, repository
from service.db import flights as flights_module
from tests.service.db_helpers import NewDatabase, new_database

__all__ = ["new_database"]  # the fixture
BACKENDS = ["sqlite", "postgresql"]
SKEW_S = 10.0


@contextmanager
def skewed(monkeypatch: pytest.MonkeyPatch, seconds: float) -> Iterator[None]:
    """This process's clock, as the database code reads it, moved by ``seconds``."""
    real = models.utcnow

    def wrong() -> datetime:
        return real() + timedelta(seconds=seconds)

    with monkeypatch.context() as patch:
        for module in (models, flights_module, repository):
            patch.setattr(module, "utcnow", wrong)
        assert abs(flights_module.utcnow().timestamp() - time.time() - seconds) < 1.0
        yield


@pytest.fixture
def replicas(new_database: NewDatabase) -> Iterator[tuple[Repository, Repository]]:
    url = new_database()
    a, b = Repository(make_engine(url)), Repository(make_engine(url))
    a.create_schema()
    yield a, b
    a.dispose()
    b.dispose()


def _fly(repo: Repository, owner: str) -> tuple[str, str]:
    """A flight of a fresh session on a fresh vehicle, claimed by ``owner``."""
    session = repo.create_session({}, 3)
    flight_id, vehicle = uuid.uuid4().hex, f"uav-{uuid.uuid4().hex[:6]}"
    repo.flights.create(
        flight_id=flight_id, session_pk=session.pk, session_id=session.id, vehicle=vehicle,
        owner=owner, state="flying", request={}, view={},
    )  # fmt: skip
    return flight_id, vehicle


def _adopt(repo: Repository, owner: str, vehicle: str, lease_s: float) -> ClaimRecord | None:
    """What a replica's supervisor does (FlightManager._adopt_orphans) for ``vehicle``."""
    for claim in repo.flights.expired_claims(lease_s):
        if claim.vehicle == vehicle and claim.owner != owner:
            return repo.flights.take_over(claim, owner, expired_after_s=lease_s)
    return None


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
@pytest.mark.parametrize("skew_s", [SKEW_S, -SKEW_S])
def test_a_replica_with_a_skewed_clock_cannot_take_a_live_lease(
    replicas: tuple[Repository, Repository], monkeypatch: pytest.MonkeyPatch, skew_s: float
) -> None:
    """B's clock ahead makes A's renewals look old to B; A's clock behind writes renewals
    that look old to everyone.  Neither may let B take the vehicle A is flying."""
    a, b = replicas
    lease_s = 5.0
    with skewed(monkeypatch, min(skew_s, 0.0)):  # A's clock behind, or right
        flight_id, vehicle = _fly(a, "a")
        assert a.flights.renew("a", [flight_id]) == {flight_id}
    with skewed(monkeypatch, max(skew_s, 0.0)):  # B's clock ahead, or right
        seen = b.flights.claim(vehicle)
        assert seen is not None and seen.owner == "a"
        assert _adopt(b, "b", vehicle, lease_s) is None
        # Even a take-over attempt on the claim as read is refused by the database's clock.
        assert b.flights.take_over(seen, "b", expired_after_s=lease_s) is None
    claim = a.flights.claim(vehicle)
    assert claim is not None and (claim.owner, claim.epoch) == ("a", 0)
    assert a.flights.renew("a", [flight_id]) == {flight_id}


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
@pytest.mark.parametrize("skew_s", [SKEW_S, -SKEW_S])
def test_an_expired_lease_is_taken_over_on_time_whatever_the_takers_clock(
    replicas: tuple[Repository, Repository], monkeypatch: pytest.MonkeyPatch, skew_s: float
) -> None:
    """A stops renewing (killed); B, its clock 10 s off, takes the vehicle once the lease has
    run out by the database's clock: not before, and not 10 s late."""
    a, b = replicas
    lease_s = 1.0
    flight_id, vehicle = _fly(a, "a")
    assert a.flights.renew("a", [flight_id]) == {flight_id}
    renewed = time.monotonic()
    taken: ClaimRecord | None = None
    with skewed(monkeypatch, skew_s):
        while taken is None and time.monotonic() - renewed < lease_s + 3.0:
            early = time.monotonic() - renewed < lease_s * 0.8
            taken = _adopt(b, "b", vehicle, lease_s)
            assert taken is None or not early, "taken before the lease ran out"
            time.sleep(0.05)
    waited_s = time.monotonic() - renewed
    assert taken is not None, f"not taken over {waited_s:.1f} s after the last renewal"
    assert (taken.owner, taken.epoch) == ("b", 1)
    assert lease_s * 0.8 <= waited_s <= lease_s + 1.0
    assert a.flights.renew("a", [flight_id]) == set()  # A, back, finds it lost the vehicle
