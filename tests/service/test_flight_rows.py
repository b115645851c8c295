"""Linear flight records (issue 24 section 2): a flight's targets, decisions and events are
rows, a save writes only what changed, and every save reads back as the whole view and
snapshot it stored -- on SQLite and on the machine's PostgreSQL, across a take-over by
another process's store, and with keys the store has never heard of.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import Engine, event, func, inspect, select, text

from service.db import Repository, WholeSaveNeeded, schema
from service.db.flight_layout import event_overlap, join, split, split_events
from service.db.flights import RECENT_SLOTS, event_key
from service.db.models import FlightEventRow, FlightRow, FlightSlotRow
from tests.service.db_helpers import NewDatabase, engines, new_database, open_engine

__all__ = ["engines", "new_database"]  # fixtures
BACKENDS = ["sqlite", "postgresql"]
RELEASE_DB = Path(__file__).parent / "data" / "release-0.1.0.db"
WINDOW = 50  # the controller's event window


def _target(slot: int, reached: bool) -> dict[str, Any]:
    return {
        "slot": slot,
        "target_m": [slot * 1.5, -slot / 3],
        "sent_at": f"2026-12-24T23:{slot // 60 % 60:02d}:{slot % 60:02d}.000Z",
        "reached_at": "2026-12-24T23:59:59.000Z" if reached else None,
        "late_s": 0.125 if reached else None,
        "miss_m": 0.5 if reached else None,
        "flown_rate_bps_hz": slot * 0.01 if reached else None,  # a key added by another session
    }


class FakeFlight:
    """A view and snapshot as a controller grows them: a target per slot sent, then reached,
    events in a sliding window, and keys of their own (vehicle limits, totals)."""

    def __init__(self) -> None:
        self.slot = 0
        self.history: list[dict[str, Any]] = []
        self.reached: set[int] = set()

    def event(self, kind: str, **fields: Any) -> None:
        self.history = [*self.history, {"type": kind, "n": len(self.history), **fields}][-WINDOW:]

    def send(self) -> None:
        self.slot += 1
        self.event("target", slot=self.slot)

    def reach(self) -> None:
        self.reached.add(self.slot)
        self.event("reached", slot=self.slot)

    def view(self) -> dict[str, Any]:
        return {
            "state": "flying",
            "slot": self.slot,
            "position_m": [1.0, 2.0],
            "targets": [_target(n, n in self.reached) for n in range(1, self.slot + 1)],
            "events": list(self.history),
            "reason": None,
            "vehicle_limits": {"max_speed_mps": 10.0, "parameters": {"WPNAV_SPEED": 1000}},
            "totals": {"flown_rate_bps_hz": len(self.reached) * 0.5},
        }

    def snapshot(self) -> dict[str, Any]:
        return {
            "version": 1,
            "settings": {"slots": 9999},
            "slot": self.slot,
            "decisions": {str(n): [n * 1.5, -n / 3] for n in range(1, self.slot + 2)},
            "targets": [
                {
                    "slot": n,
                    "sent_at": n * 1.0,
                    "reached_at": n + 0.5 if n in self.reached else None,
                }
                for n in range(1, self.slot + 1)
            ],
            "history": list(self.history),
            "reasons": [],
        }


def _changes(
    fake: FakeFlight, slots: set[int]
) -> tuple[dict[str, Any], dict[str, Any], dict[str, dict[int, Any]]]:
    """What a controller's changes give for ``slots``: the rest with markers, their rows."""
    view, snapshot = fake.view(), fake.snapshot()
    targets = {t["slot"]: t for t in view["targets"] if t["slot"] in slots}
    records = {t["slot"]: t for t in snapshot["targets"] if t["slot"] in slots}
    decisions = {int(k): d for k, d in snapshot["decisions"].items() if int(k) in slots}
    view["targets"] = None
    snapshot["targets"] = snapshot["decisions"] = None
    return view, snapshot, {"target": targets, "record": records, "decision": decisions}


class Statements:
    """The statements an engine runs and the bytes of their parameters, while counting."""

    def __init__(self, engine: Engine) -> None:
        self.count = 0
        self.bytes = 0
        self.on = False
        event.listen(engine, "before_cursor_execute", self._seen)

    def _seen(self, conn: Any, cursor: Any, statement: str, parameters: Any, *_: Any) -> None:
        if self.on:
            self.count += 1
            self.bytes += len(statement) + len(repr(parameters))


def _new_flight(repo: Repository) -> tuple[str, dict[str, Any]]:
    session = repo.create_session({"uav": {}, "horizon": {}}, 10_000)
    initial = {"state": "preparing", "slot": 0, "position_m": None, "position": None,
               "targets": [], "events": [], "reason": None}  # fmt: skip
    record = repo.flights.create(
        flight_id="f" * 32, session_pk=session.pk, session_id=session.id, vehicle="v1",
        owner="a", state="preparing", request={"vehicle": "v1"}, view=initial,
    )  # fmt: skip
    assert record.view == initial and record.snapshot is None
    return record.id, initial


def _repo(url: str, engines: list[Engine]) -> Repository:
    engine = open_engine(url, engines)
    schema.upgrade(engine)
    return Repository(engine)


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
def test_every_save_reads_back_whole_and_the_rows_grow_one_per_slot(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    url = new_database()
    repo = _repo(url, engines)
    flight_id, _ = _new_flight(repo)
    fake = FakeFlight()
    fake.event("flight", state="flying")
    blob_sizes = []
    for step in range(1, 121):  # 60 slots: 120 events, more than two windows
        fake.send() if step % 2 else fake.reach()
        view, snapshot = fake.view(), fake.snapshot()
        assert repo.flights.save(flight_id, state="flying", view=view, snapshot=snapshot,
                                 ended=False)  # fmt: skip
        record = repo.flights.get(flight_id)
        assert record is not None
        assert record.view == view, step
        assert record.snapshot == snapshot, step
        assert json.dumps(record.view) == json.dumps(view)  # key order kept too
        with repo._tx() as s:
            row = s.scalar(select(FlightRow).where(FlightRow.id == flight_id))
            assert row is not None
            blob_sizes.append(len(json.dumps(row.view)) + len(json.dumps(row.snapshot)))
            slots = s.scalar(select(func.count()).select_from(FlightSlotRow))
            events = s.scalar(select(func.count()).select_from(FlightEventRow))
        assert slots == fake.slot + 1  # a row per target, and the decision one ahead
        assert events == step + 1  # each event stored once
    # The rest is small and does not grow: what grows is in the rows.
    assert max(blob_sizes) - min(blob_sizes) < 64, blob_sizes
    assert max(blob_sizes) < 1500

    # Another process's store (a restart or a take-over) reads it, and writes on from it.
    other = Repository(open_engine(url, engines))
    claim = other.flights.claim("v1")
    assert claim is not None
    assert other.flights.take_over(claim, "b") is not None
    resumed = other.flights.get(flight_id)
    assert resumed is not None and resumed.snapshot == fake.snapshot()
    fake.event("status", text="flight resumed from a snapshot")
    fake.send()
    view, snapshot = fake.view(), fake.snapshot()
    assert other.flights.save(flight_id, state="flying", view=view, snapshot=snapshot,
                              ended=False)  # fmt: skip
    assert repo.flights.get(flight_id) == other.flights.get(flight_id)
    record = repo.flights.get(flight_id)
    assert record is not None and (record.view, record.snapshot) == (view, snapshot)

    # A save without a snapshot keeps the stored one (history included) as it was.
    fake.reach()
    ended_view = {**fake.view(), "state": "done"}
    assert other.flights.save(flight_id, state="done", view=ended_view, snapshot=None, ended=True)
    record = repo.flights.get(flight_id)
    assert record is not None and record.ended_at is not None
    assert (record.view, record.snapshot) == (ended_view, snapshot)
    assert other.flights.claim("v1") is None
    assert not other.flights.save(flight_id, state="done", view=ended_view, snapshot=None,
                                  ended=True)  # fmt: skip


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
def test_a_flight_longer_than_the_recent_window_reads_back_whole_after_every_save(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    """Past RECENT_SLOTS slots a save compares only the last ones: the earlier slots read
    back as stored, and another process restores the flight exactly; a change to a slot
    before the window is stored by the next whole comparison (here: the flight's end)."""
    url = new_database()
    repo = _repo(url, engines)
    flight_id, _ = _new_flight(repo)
    fake = FakeFlight()
    fake.event("flight", state="flying")
    slots = 3 * RECENT_SLOTS + 7
    for step in range(1, 2 * slots + 1):
        fake.send() if step % 2 else fake.reach()
        view, snapshot = fake.view(), fake.snapshot()
        assert repo.flights.save(flight_id, state="flying", view=view, snapshot=snapshot,
                                 ended=False)  # fmt: skip
        record = repo.flights.get(flight_id)
        assert record is not None
        assert (record.view, record.snapshot) == (view, snapshot), step
    with repo._tx() as s:
        assert s.scalar(select(func.count()).select_from(FlightSlotRow)) == slots + 1
    # Restored by another process's store (a restart), slot for slot.
    other = Repository(open_engine(url, engines))
    restored = other.flights.get(flight_id)
    assert restored is not None
    assert (restored.view, restored.snapshot) == (fake.view(), fake.snapshot())
    assert [t["slot"] for t in restored.view["targets"]] == list(range(1, slots + 1))
    assert list(restored.snapshot["decisions"]) == [str(n) for n in range(1, slots + 2)]
    # Slot 1 changes long after the window passed it: stored at the end, read back.
    fake.reached.discard(1)
    ended_view = {**fake.view(), "state": "done"}
    ended_snapshot = fake.snapshot()
    assert repo.flights.save(flight_id, state="done", view=ended_view, snapshot=ended_snapshot,
                             ended=True)  # fmt: skip
    final = other.flights.get(flight_id)
    assert final is not None and (final.view, final.snapshot) == (ended_view, ended_snapshot)


def test_what_does_not_read_back_exactly_stays_whole() -> None:
    view = {"targets": [{"slot": 2}, {"slot": 1}], "events": "not a list", "x": 1}
    snapshot = {"decisions": {"01": [0, 0]}, "targets": [{"slot": 1}], "history": [{"a": 1}]}
    parts = split(view, snapshot)
    assert parts.view["targets"] == view["targets"]  # not sorted by slot: kept whole
    assert parts.snapshot is not None and parts.snapshot["decisions"] == {"01": [0, 0]}
    assert parts.snapshot["targets"] is None and set(parts.cols) == {"record"}
    assert split_events(parts, [], event_key) == []
    assert parts.snapshot["history"] == [{"a": 1}]  # the view has no window: kept whole
    assert join(parts.view, parts.snapshot, parts.slots, []) == (view, snapshot)


def test_event_overlap_finds_where_a_window_continues_the_stored_events() -> None:
    assert event_overlap(["a", "b", "c"], ["b", "c", "d"]) == 2
    assert event_overlap(["a", "b", "c"], ["a", "b", "c"]) == 3
    assert event_overlap(["a", "b"], ["x", "y"]) == 0
    assert event_overlap([], ["x"]) == 0


def _blobs(engine: Engine) -> list[tuple[Any, Any]]:
    with engine.connect() as conn:
        return [tuple(r) for r in conn.execute(text("SELECT view, snapshot FROM flights"))]


@pytest.mark.parametrize("new_database", ["sqlite"], indirect=True)
def test_0_1_0_flights_are_split_by_the_upgrade_and_whole_again_after_the_downgrade(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    url = new_database()
    engine = open_engine(url, engines)
    assert engine.url.database is not None
    shutil.copy(RELEASE_DB, engine.url.database)
    whole = _blobs(engine)
    assert whole and all(len(json.loads(v)["targets"]) >= 6 for v, _ in whole)
    schema.upgrade(engine)
    with engine.connect() as conn:
        assert conn.scalar(text("SELECT count(*) FROM flight_slots")) >= 6
        assert conn.scalar(text("SELECT count(*) FROM flight_events")) >= 6
    split_blobs = _blobs(engine)
    assert all(json.loads(v)["targets"] is None for v, _ in split_blobs)
    record = Repository(engine).flights.get(_flight_id(engine))
    assert record is not None and record.view == json.loads(whole[0][0])
    assert record.snapshot == json.loads(whole[0][1])
    schema.downgrade(engine, "0001_baseline")
    assert [(json.loads(v), json.loads(s)) for v, s in _blobs(engine)] == [
        (json.loads(v), json.loads(s)) for v, s in whole
    ]
    assert "flight_slots" not in inspect(engine).get_table_names()


def _flight_id(engine: Engine) -> str:
    with engine.connect() as conn:
        return str(conn.scalar(text("SELECT id FROM flights")))


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
def test_a_save_of_changes_costs_the_same_at_slot_400_as_at_slot_20_and_reads_back_whole(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    """The write of an event is O(1): as many statements, as many bytes sent, at the end of a
    long flight as near its start (counted, not timed); the record reads back whole."""
    url = new_database()
    engine = open_engine(url, engines)
    schema.upgrade(engine)
    repo = Repository(engine)
    flight_id, _ = _new_flight(repo)
    fake = FakeFlight()
    fake.event("flight", state="flying")
    view, snapshot = fake.view(), fake.snapshot()
    with pytest.raises(WholeSaveNeeded):  # not stored whole from this process yet
        repo.flights.save_changes(flight_id, state="flying", view={**view, "targets": None},
                                  snapshot={**snapshot, "targets": None, "decisions": None},
                                  slots={})  # fmt: skip
    assert repo.flights.save(flight_id, state="flying", view=view, snapshot=snapshot,
                             ended=False)  # fmt: skip
    seen = Statements(engine)
    cost: dict[int, list[tuple[int, int]]] = {}
    for step in range(1, 801):
        fake.send() if step % 2 else fake.reach()
        changed = {fake.slot, fake.slot + 1}  # its target; the next decision
        rest_view, rest_snapshot, slots = _changes(fake, changed)
        seen.on, seen.count, seen.bytes = True, 0, 0
        assert repo.flights.save_changes(flight_id, state="flying", view=rest_view,
                                         snapshot=rest_snapshot, slots=slots)  # fmt: skip
        seen.on = False
        cost.setdefault(fake.slot, []).append((seen.count, seen.bytes))
        if step in (40, 41, 799, 800):
            record = repo.flights.get(flight_id)
            assert record is not None
            assert (record.view, record.snapshot) == (fake.view(), fake.snapshot()), step
    early = [c for n in range(15, 25) for c in cost[n]]
    late = [c for n in range(395, 401) for c in cost[n]]
    assert max(n for n, _ in late) == max(n for n, _ in early) <= 6
    # The bytes differ only in the digits of the growing numbers (slots, events).
    assert max(b for _, b in late) <= 1.05 * max(b for _, b in early)
    # Another process (a restart, a take-over) reads it whole.
    other = Repository(open_engine(url, engines))
    restored = other.flights.get(flight_id)
    assert restored is not None and (restored.view, restored.snapshot) == (
        fake.view(), fake.snapshot()
    )  # fmt: skip
