"""A live flight stored by its changes (issue 24 section 2), through the service on the mock.

After its first save, a flight's writer stores only what changed (the view's and snapshot's
rest, the rows of the slots whose target, decision or flown figures changed, the new
events).  Every such save is read back from the database and compared with the whole view
and snapshot the flight had at that instant: equal, for position and trajectory guidance.
A stored record is also what another process reads: a fresh repository on the same file
reads the final flight exactly as the live one ended.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import httpx
import pytest

from service.api import flights as flights_module
from service.api.server import ServerThread
from service.db import FlightStore, Repository, make_engine
from tests.service.flight_helpers import (
    Vehicle,
    decide,
    fleet_mocks_fixture,
    flight_body,
    flight_client_fixture,
    flight_server_fixture,
    new_session,
    wait_flight,
)

__all__ = ["fleet_mocks_fixture", "flight_client_fixture", "flight_server_fixture"]  # fixtures
SLOTS = 16


class Witness:
    """Takes the whole view and snapshot at the instant of each save of changes, then reads
    the saved record back and keeps what differs (asserted in the test's thread: the
    writer thread's errors are only logged)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.whole: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {}
        self.checked = 0
        self.slots_written: list[int] = []
        self.differences: list[str] = []
        self._lock = threading.Lock()
        changes = flights_module.LiveFlight.changes
        save_changes = FlightStore.save_changes
        witness = self

        def changes_and_whole(live: flights_module.LiveFlight) -> Any:
            assert live.guided is not None
            with live.guided._lock:  # the controller does not move meanwhile
                found = changes(live)
                whole = live._whole(live.guided.controller.view())
                snapshot = live.guided.controller.snapshot()
            with witness._lock:
                witness.whole[live.id] = (whole, snapshot)
            return found

        def checked_save(store: FlightStore, flight_id: str, **kwargs: Any) -> bool:
            stored = save_changes(store, flight_id, **kwargs)
            record = store.get(flight_id)
            with witness._lock:
                whole, snapshot = witness.whole.pop(flight_id)
                witness.checked += 1
                witness.slots_written.append(len(kwargs["slots"]["target"]))
                if not stored or record is None:
                    witness.differences.append(f"save {witness.checked}: not stored")
                elif record.view != whole:
                    witness.differences.append(_diff("view", witness.checked, record.view, whole))
                elif record.snapshot != snapshot:
                    witness.differences.append(
                        _diff("snapshot", witness.checked, record.snapshot or {}, snapshot)
                    )
            return stored

        monkeypatch.setattr(flights_module.LiveFlight, "changes", changes_and_whole)
        monkeypatch.setattr(FlightStore, "save_changes", checked_save)


def _diff(what: str, n: int, stored: dict[str, Any], whole: dict[str, Any]) -> str:
    keys = sorted(k for k in set(stored) | set(whole) if stored.get(k) != whole.get(k))
    return f"save {n}: the stored {what} differs in {keys}"


@pytest.mark.parametrize("kinematics", [False, True], ids=["position", "trajectory"])
def test_every_save_of_changes_reads_back_as_the_whole_view_and_snapshot_of_that_instant(
    client: httpx.Client,
    server: ServerThread,
    vehicle: Vehicle,
    monkeypatch: pytest.MonkeyPatch,
    kinematics: bool,
) -> None:
    witness = Witness(monkeypatch)
    name, _ = vehicle(speedup=10.0)
    sid = new_session(client, SLOTS, kinematics=kinematics)
    body = flight_body(name, speedup=10.0, stall_slots=50)
    assert client.post(f"/v1/sessions/{sid}/flight", json=body).status_code == 202
    wait_flight(client, sid, {"ready"})
    t1 = time.time()
    for n in range(1, SLOTS + 1):  # on the flight's clock (5 s slots at 10x), two ahead
        time.sleep(max(t1 + (n - 3) * 0.5 - time.time(), 0.0))
        decide(client, sid, n)
    done = wait_flight(client, sid, {"done"}, timeout_s=60.0)
    assert witness.differences == []
    assert witness.checked >= SLOTS  # events coalesce into saves; at least one a slot
    # A save writes the slots it changed (those decided since, the one flown, the one left,
    # figures completing), never all of them.
    assert max(witness.slots_written) <= 6 < SLOTS, witness.slots_written
    # Another process reads the ended flight as the live one saw it last.
    fresh = Repository(make_engine(server.app.state.skycast.settings.database_url))
    record = fresh.flights.latest(sid)
    assert record is not None and record.ended_at is not None
    assert [t["slot"] for t in record.view["targets"]] == list(range(1, SLOTS + 1))
    sent = ("slot", "target_m", "sent_at", "reached_at")  # the figures may have moved on
    assert [{k: t[k] for k in sent} for t in record.view["targets"]] == [
        {k: t[k] for k in sent} for t in done["targets"]
    ]
    assert record.snapshot is not None and sorted(map(int, record.snapshot["decisions"])) == list(
        range(1, SLOTS + 1)
    )
