"""The MQTT listener's batch writer against a real database (SQLite file and PostgreSQL):
batching never loses or reorders a user's fixes, whatever the batch size, a burst larger
than a batch, or a database that fails for a while."""

from __future__ import annotations

import json
import random
import threading
import time
from types import SimpleNamespace
from typing import Any

import pytest
from sqlalchemy import Engine

from service.api import mqtt
from service.api.feedstate import DeadlineGate, FeedStatus
from service.api.metrics import Metrics
from service.db import Repository
from tests.service.db_helpers import NewDatabase, engines, new_database, open_engine

BACKENDS = ["sqlite", "postgresql"]
__all__ = ["engines", "new_database"]
NOW = 1_800_000_000.0


def writer(
    new_database: NewDatabase, engines: list[Engine], **options: Any
) -> tuple[mqtt.FixWriter, Any]:
    repo = Repository(open_engine(new_database(), engines))
    repo.create_schema()
    state: Any = SimpleNamespace(repo=repo, feeds=FeedStatus(), metrics=Metrics())
    return mqtt.FixWriter(state, **{"flush_s": 0.001, "batch_max": 7, **options}), state


def message(user: int, tst: float, lat: float) -> tuple[str, bytes]:
    body = {"_type": "location", "lat": lat, "lon": 2.35, "tst": tst, "acc": 4, "batt": 50}
    return f"owntracks/u{user}/phone", json.dumps(body).encode()


def burst(count: int, users: int, seed: int) -> list[tuple[str, bytes, float]]:
    """Messages of ``users`` users, times mostly rising, some delivered late (older)."""
    rng = random.Random(seed)
    out: list[tuple[str, bytes, float]] = []
    for k in range(count):
        user = rng.randrange(users)
        tst = NOW - 20 + k * 0.01 - (5.0 if rng.random() < 0.1 else 0.0)
        topic, payload = message(user, tst, 48.0 + k * 1e-6)
        out.append((topic, payload, NOW))
    return out


def expected(messages: list[tuple[str, bytes, float]]) -> dict[str, list[float]]:
    """Each user's fix times in arrival order."""
    times: dict[str, list[float]] = {}
    for topic, payload, _ in messages:
        user = "/".join(topic.split("/")[1:])
        times.setdefault(user, []).append(float(json.loads(payload)["tst"]))
    return times


def check_stored(state: Any, messages: list[tuple[str, bytes, float]]) -> None:
    positions = state.repo.positions
    times = expected(messages)
    for user, sent in times.items():
        history = [f.time_s for f in positions.history(user, 10_000)]
        assert history[::-1] == sent, user  # every fix, in the order it arrived
    latest = {f.user: f.time_s for f in positions.latest()}
    assert latest == {user: max(sent) for user, sent in times.items()}  # never an older one


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
def test_a_burst_larger_than_a_batch_is_stored_whole_in_order(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    fixes, state = writer(new_database, engines)
    messages = burst(300, users=9, seed=1)
    for topic, payload, at in messages:  # all pending before the thread starts
        fixes.put(topic, payload, at)
    fixes.start()
    fixes.close()
    assert state.feeds.stored == 300 and state.feeds.invalid == 0
    assert fixes.batches == -(-300 // 7)  # batch_max messages per transaction, no more
    check_stored(state, messages)


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
def test_a_failing_database_delays_a_batch_but_loses_and_reorders_nothing(
    new_database: NewDatabase, engines: list[Engine], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(mqtt, "RETRY_S", 0.01)
    fixes, state = writer(new_database, engines, batch_max=50)
    store = state.repo.positions
    real, calls = store.add_fixes, {"n": 0}

    def flaky(pairs: Any) -> int:
        calls["n"] += 1
        if calls["n"] in (2, 3, 5):
            raise OSError("database went away")
        return int(real(pairs))

    monkeypatch.setattr(store, "add_fixes", flaky)
    messages = burst(400, users=5, seed=2)
    fixes.start()
    for topic, payload, at in messages:  # while the writer runs
        fixes.put(topic, payload, at)
    fixes.close()
    assert calls["n"] >= 8  # 8 batches at least, three of them tried twice
    assert state.feeds.stored == 400
    check_stored(state, messages)


@pytest.mark.parametrize("new_database", ["sqlite"], indirect=True)
def test_invalid_and_other_types_in_a_batch_are_counted_and_the_rest_stored(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    fixes, state = writer(new_database, engines, batch_max=100)
    good = [message(1, NOW, 48.0), message(2, NOW, 48.1)]
    fixes.put(*good[0], NOW)
    fixes.put("owntracks/u3/phone", b"\x00garbage", NOW)
    fixes.put("owntracks/u4/phone", json.dumps({"_type": "lwt", "tst": NOW}).encode(), NOW)
    fixes.put("owntracks/u5/phone", json.dumps({"_type": "location", "lat": 99}).encode(), NOW)
    fixes.put(*good[1], NOW)
    fixes.close()  # never started: close stores what is pending
    assert (state.feeds.stored, state.feeds.invalid, fixes.batches) == (2, 2, 1)
    assert sorted(f.user for f in state.repo.positions.latest()) == ["u1/phone", "u2/phone"]


@pytest.mark.parametrize("new_database", ["sqlite"], indirect=True)
def test_a_full_queue_holds_the_listener_back_and_loses_nothing(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    fixes, state = writer(new_database, engines, batch_max=4, queue_max=10)
    messages = burst(30, users=3, seed=3)
    for topic, payload, at in messages[:10]:  # the queue is full; the writer not started
        fixes.put(topic, payload, at)

    def listener() -> None:
        for topic, payload, at in messages[10:]:
            fixes.put(topic, payload, at)

    putting = threading.Thread(target=listener, daemon=True)
    putting.start()
    putting.join(0.3)
    assert putting.is_alive()  # waiting for room, not dropping or growing the queue
    assert state.feeds.stored == 0
    fixes.start()
    putting.join(30)
    assert not putting.is_alive()
    fixes.close()
    assert state.feeds.stored == 30
    check_stored(state, messages)
    metrics = state.metrics.render().decode()
    waited = [
        float(line.split()[-1])
        for line in metrics.splitlines()
        if line.startswith("skycast_feed_queue_full_seconds_total")
    ]
    assert waited and waited[0] > 0
    assert "skycast_feed_queue_messages 0.0" in metrics


@pytest.mark.parametrize("new_database", ["sqlite"], indirect=True)
def test_the_writer_holds_its_next_batch_while_a_wall_deadline_is_decided(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    fixes, state = writer(new_database, engines, flush_s=0.0)
    state.feeds.gate = DeadlineGate(hold_max_s=10.0)  # a long hold: not timing-sensitive
    fixes.start()
    try:
        with state.feeds.gate.deciding():
            fixes.put(*message(1, NOW, 48.1), NOW)
            time.sleep(0.2)
            assert state.repo.positions.latest(["u1/phone"]) == []
        end = time.monotonic() + 10
        while not state.repo.positions.latest(["u1/phone"]) and time.monotonic() < end:
            time.sleep(0.005)
        assert [f.lat_deg for f in state.repo.positions.latest(["u1/phone"])] == [48.1]
    finally:
        fixes.close()


def test_a_deadline_gate_holds_for_at_most_its_longest_hold() -> None:
    gate = DeadlineGate()
    started = time.monotonic()
    gate.wait(1.0)  # nothing decided: at once
    assert time.monotonic() - started < 0.5
    with gate.deciding():
        started = time.monotonic()
        gate.wait(0.05)  # a deadline that overruns does not stop the writer for long
        assert 0.04 <= time.monotonic() - started < 0.5
    released: list[float] = []
    with gate.deciding():
        waiter = threading.Thread(target=lambda: (gate.wait(5.0), released.append(1.0)))
        waiter.start()
        time.sleep(0.05)
        assert released == []
    waiter.join(5)
    assert released == [1.0]
