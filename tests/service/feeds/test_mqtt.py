"""The OwnTracks MQTT feed against a real Mosquitto, paho-mqtt publishing."""

from __future__ import annotations

import time
import uuid
from pathlib import Path

import pytest

from tests.service.conftest import AUTH, AsgiClient, make_settings
from tests.service.feeds.helpers import geodetic, wait_until, wall_session
from tests.service.feeds.mqtt_helpers import OwnBroker, Publisher, shared_broker
from tests.service.feeds.test_adapters import ANDROID, IOS


def location(position_m: list[float], **extra: object) -> dict[str, object]:
    lat, lon = geodetic(position_m)
    return {
        "_type": "location",
        "lat": lat,
        "lon": lon,
        "tst": int(time.time()),
        "acc": 5,
        "alt": 40,
        "batt": 70,
        "tid": "t1",
        "conn": "m",
        **extra,
    }


def test_android_and_ios_messages_are_stored_and_bad_ones_counted(tmp_path: Path) -> None:
    url = shared_broker()
    prefix = f"skycast-test-{uuid.uuid4().hex[:8]}"
    settings = make_settings(tmp_path, mqtt_url=url, mqtt_topics=[f"{prefix}/+/+"])
    api = AsgiClient(settings, headers=AUTH)
    publisher = Publisher()
    try:
        assert wait_until(lambda: api.get("/healthz").json()["feeds"]["mqtt"] == "connected", 10)
        now = int(time.time())
        publisher.publish(f"{prefix}/jane/pixel", {**ANDROID, "tst": now})
        publisher.publish(f"{prefix}/jj/iphone", {**IOS, "tst": now})
        publisher.publish(f"{prefix}/jj/iphone", {"_type": "lwt", "tst": now})
        publisher.publish(f"{prefix}/bad/one", b"\x00garbage")
        publisher.publish(f"{prefix}/bad/one", {"_type": "location", "lat": 123, "lon": 2})
        publisher.publish(
            f"{prefix}/bad/two", {"_type": "location", "lat": 1, "lon": 2, "tst": now + 3600}
        )
        repo = api.app.state.skycast.repo
        assert wait_until(lambda: len(repo.positions.latest(["jane/pixel", "jj/iphone"])) == 2, 10)
        assert wait_until(lambda: api.get("/healthz").json()["feeds"]["invalid"] == 3, 10)
        feeds = api.get("/healthz").json()["feeds"]
        assert (feeds["received"], feeds["stored"]) == (6, 2)
        metrics = api.get("/metrics").text
        assert 'skycast_feed_messages_total{feed="owntracks_mqtt",outcome="invalid"} 3.0' in metrics
        assert 'skycast_feed_messages_total{feed="owntracks_mqtt",outcome="ignored"} 1.0' in metrics
        stored = {f.user: f for f in repo.positions.latest(["jane/pixel", "jj/iphone"])}
        assert stored["jj/iphone"].lat_deg == IOS["lat"] and stored["jane/pixel"].time_s == now
    finally:
        publisher.close()
        api.close()


@pytest.mark.timeout(120)
def test_a_broker_restart_mid_session_makes_users_stale_then_fresh_again(tmp_path: Path) -> None:
    broker = OwnBroker(tmp_path).start()
    settings = make_settings(tmp_path, mqtt_url=broker.url, clock_poll_s=0.05)
    api = AsgiClient(settings, headers=AUTH)
    publisher = Publisher(broker.port)
    try:
        assert wait_until(lambda: api.get("/healthz").json()["feeds"]["mqtt"] == "connected", 10)
        # 30 slots of 0.67 s; OwnTracks' tst has whole seconds, so fixes count for 2 s.
        body = wall_session(slots=30, speedup=0.5, roster=[], unknown_users="g1", max_age_s=2.0)
        sid = api.post("/v1/sessions", json=body).json()["id"]

        def report() -> None:
            publisher.publish("owntracks/ana/phone", location([10.0, 5.0]))

        def slot() -> int:
            return int(api.get(f"/v1/sessions/{sid}").json()["slot"])

        assert wait_until(lambda: (report(), slot() >= 3)[1], 15, step_s=0.1)
        publisher.close()
        broker.stop()
        assert wait_until(lambda: api.get("/healthz").json()["feeds"]["mqtt"] == "reconnecting", 10)
        down_at = slot()
        assert wait_until(lambda: slot() >= down_at + 6, 15)  # decided on, users go stale
        assert slot() < 18, "too slow a machine for this session's length"
        broker.start()
        assert wait_until(lambda: api.get("/healthz").json()["feeds"]["mqtt"] == "connected", 20)
        publisher = Publisher(broker.port)
        assert wait_until(
            lambda: (report(), api.get(f"/v1/sessions/{sid}").json()["status"] == "complete")[1],
            20,
            step_s=0.1,
        )
        records = api.get(f"/v1/sessions/{sid}/feed").json()["slots"]
        used = [len(r["used"]) for r in records]
        assert len(records) == 30
        assert used[1] == 1 and 0 in used and used[-1] == 1, used  # fresh, absent, fresh again
        gone = records[used.index(0)]["absent"]
        assert [(a["user"], a["reason"]) for a in gone] == [("ana/phone", "stale")]
        assert api.get("/healthz").json()["feeds"]["reconnects"] >= 1
    finally:
        publisher.close()
        api.close()
        broker.stop()


def test_replicas_on_a_shared_subscription_split_the_messages_and_store_every_one(
    tmp_path: Path,
) -> None:
    url = shared_broker()
    prefix = f"skycast-test-{uuid.uuid4().hex[:8]}"
    topics = [f"$share/skycast-{prefix}/{prefix}/+/+"]
    database = f"sqlite:///{tmp_path / 'shared.sqlite'}"
    settings = make_settings(tmp_path, mqtt_url=url, mqtt_topics=topics, database_url=database)
    replicas = [AsgiClient(settings, headers=AUTH) for _ in range(2)]
    publisher = Publisher()
    try:
        for api in replicas:
            assert wait_until(
                lambda api=api: api.get("/healthz").json()["feeds"]["mqtt"] == "connected", 10
            )
        users = [f"u{i}/phone" for i in range(40)]
        for user in users:
            publisher.publish(f"{prefix}/{user}", location([1.0, 2.0]))
        repo = replicas[0].app.state.skycast.repo
        assert wait_until(lambda: len(repo.positions.latest(users)) == len(users), 15)
        received = [api.get("/healthz").json()["feeds"]["received"] for api in replicas]
        assert sum(received) == len(users)  # each message to one replica only
        assert all(r > 0 for r in received), received  # both took a share
        # The user is the message's own topic, not the subscription's filter.
        assert {f.user for f in replicas[1].app.state.skycast.repo.positions.latest(users)} == set(
            users
        )
    finally:
        publisher.close()
        for api in replicas:
            api.close()
