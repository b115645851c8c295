"""The sans-IO mission protocol, ground and vehicle side, on a fake clock.

Case names follow MAVSDK's mission-transfer checklist; every message crosses
real MAVLink 2 bytes (one byte at a time) through :func:`tests.mavlink_bridge.bridge_helpers.wire`.
"""

from __future__ import annotations

import dataclasses
import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavlink_bridge import errors
from mavlink_bridge.codec import (
    Codec,
    Message,
    item_to_message,
    mavlink,
    mission_ack,
    mission_count,
)
from mavlink_bridge.encoding import MissionItem
from mavlink_bridge.mission.protocol import (
    CommandClient,
    MissionClient,
    MissionServer,
    ServerConfig,
    TransferSettings,
)
from tests.mavlink_bridge.bridge_helpers import FakeClock, mission_of_size, wire

GCS = Codec(255, 190)
VEHICLE = Codec(1, 1)
SETTINGS = TransferSettings()


def to_client(msgs: list[Message]) -> list[Message]:
    # A fresh parser each time: a test's garbage must not eat the next test's frames.
    return wire(msgs, VEHICLE, Codec(255, 190))


def to_vehicle(msgs: list[Message]) -> list[Message]:
    return wire(msgs, GCS, Codec(1, 1))


def items(n: int, mission_type: int = 0) -> list[MissionItem]:
    return [
        MissionItem(
            i,
            6,
            16,
            int(i == 0),
            1,
            1.0,
            2.0,
            3.0,
            math.nan,
            470000000 + i,
            85000000 + i,
            30.0 + i,
            mission_type,
        )
        for i in range(n)
    ]


def request(seq: int, *, int_: bool = False, mission_type: int = 0) -> Message:
    cls = (
        mavlink.MAVLink_mission_request_int_message
        if int_
        else mavlink.MAVLink_mission_request_message
    )
    return cls(255, 190, seq, mission_type)


def ack(result: int, mission_type: int = 0, opaque_id: int = 0) -> Message:
    return mission_ack(255, 190, result, mission_type, opaque_id)


def feed(client: MissionClient, msgs: list[Message], now: float) -> list[Message]:
    out: list[Message] = []
    for msg in to_client(msgs):
        out += client.receive(msg, now)
    return to_vehicle(out)


# -- ground side: upload --------------------------------------------------------------


def test_upload_sends_count_with_mission_type(clock: FakeClock) -> None:
    client = MissionClient(settings=TransferSettings(mission_type=1))
    (count,) = to_vehicle(client.upload(items(3, mission_type=1), clock()))
    assert count.get_type() == "MISSION_COUNT"
    assert (count.count, count.mission_type, count.target_system) == (3, 1, 1)


def test_upload_resends_count_on_timeout(clock: FakeClock) -> None:
    client = MissionClient()
    client.upload(items(2), clock())
    assert client.poll(clock.advance(1.4)) == []
    (again,) = to_vehicle(client.poll(clock.advance(0.2)))
    assert again.get_type() == "MISSION_COUNT"


def test_upload_times_out_after_the_configured_retries(clock: FakeClock) -> None:
    client = MissionClient(settings=TransferSettings(retries=3))
    sent = len(client.upload(items(2), clock()))
    for _ in range(10):
        sent += len(client.poll(clock.advance(1.6)))
    assert sent == 4  # the first COUNT + 3 retries
    assert isinstance(client.error, errors.TransferTimeoutError)
    assert "MISSION_REQUEST after MISSION_COUNT" in str(client.error)


@pytest.mark.parametrize("int_", [False, True], ids=["MISSION_REQUEST", "MISSION_REQUEST_INT"])
def test_upload_answers_both_requests_with_item_int(clock: FakeClock, int_: bool) -> None:
    client = MissionClient()
    mission = items(2)
    client.upload(mission, clock())
    (reply,) = feed(client, [request(0, int_=int_)], clock())
    assert reply.get_type() == "MISSION_ITEM_INT"
    assert (reply.seq, reply.x, reply.y, reply.z) == (0, mission[0].x, mission[0].y, 30.0)
    assert math.isnan(reply.param4)


def test_upload_completes_on_accepted_ack_and_keeps_opaque_id(clock: FakeClock) -> None:
    client = MissionClient()
    client.upload(items(2), clock())
    feed(client, [request(0), request(1), ack(0, opaque_id=0xCAFE)], clock())
    assert client.result is not None
    assert client.result.opaque_id == 0xCAFE
    assert client.deadline is None


def test_item_rerequested(clock: FakeClock) -> None:
    client = MissionClient()
    client.upload(items(3), clock())
    feed(client, [request(0), request(1)], clock())
    (again,) = feed(client, [request(1)], clock.advance(1.0))
    assert again.seq == 1
    (older,) = feed(client, [request(0)], clock())
    assert older.seq == 0
    feed(client, [request(1), request(2), ack(0)], clock())
    assert client.result is not None


def test_rerequests_do_not_spend_retries(clock: FakeClock) -> None:
    client = MissionClient(settings=TransferSettings(retries=2))
    client.upload(items(2), clock())
    for _ in range(10):  # a live vehicle re-requesting every second (ArduPilot)
        feed(client, [request(0)], clock.advance(1.0))
    assert client.busy
    feed(client, [request(1), ack(0)], clock())
    assert client.result is not None


def test_upload_resends_last_item_on_timeout_then_times_out(clock: FakeClock) -> None:
    client = MissionClient(settings=TransferSettings(retries=2))
    client.upload(items(2), clock())
    feed(client, [request(0)], clock())
    (resent,) = to_vehicle(client.poll(clock.advance(1.6)))
    assert resent.get_type() == "MISSION_ITEM_INT" and resent.seq == 0
    client.poll(clock.advance(1.6))
    client.poll(clock.advance(1.6))
    assert isinstance(client.error, errors.TransferTimeoutError)


def test_ack_arrives_too_early(clock: FakeClock) -> None:
    client = MissionClient()
    client.upload(items(3), clock())
    feed(client, [request(0), ack(0)], clock())
    assert isinstance(client.error, errors.ProtocolError)
    assert "too early" in str(client.error)


def test_invalid_sequence_ack_is_recoverable(clock: FakeClock) -> None:
    client = MissionClient()
    client.upload(items(2), clock())
    feed(client, [request(0), ack(13), request(1), ack(0)], clock())
    assert client.result is not None


@pytest.mark.parametrize("code", [c for c in range(1, 16) if c != 13])
def test_every_mission_result_maps_to_a_typed_error(clock: FakeClock, code: int) -> None:
    client = MissionClient()
    client.upload(items(2), clock())
    feed(client, [ack(code)], clock())
    assert isinstance(client.error, errors.MissionResultError)
    assert client.error.code == code
    assert type(client.error) is not errors.MissionResultError
    assert type(client.error).name in str(client.error)


def test_messages_from_other_systems_or_mission_types_are_ignored(clock: FakeClock) -> None:
    client = MissionClient()
    client.upload(items(2), clock())
    stranger = Codec(7, 1)
    for msg in wire([request(0), ack(4)], stranger, GCS):
        assert client.receive(msg, clock()) == []
    assert feed(client, [request(0, mission_type=2), ack(4, mission_type=2)], clock()) == []
    assert client.busy


def test_can_be_cancelled(clock: FakeClock) -> None:
    client = MissionClient()
    client.upload(items(3), clock())
    feed(client, [request(0)], clock())
    (cancel,) = to_vehicle(client.cancel(clock()))
    assert cancel.get_type() == "MISSION_ACK" and cancel.type == 15
    assert isinstance(client.error, errors.TransferCancelledError)
    assert client.poll(clock.advance(10)) == [] and client.deadline is None


def test_upload_rejects_inconsistent_items(clock: FakeClock) -> None:
    bad = items(3)
    bad[2] = dataclasses.replace(bad[2], seq=5)
    with pytest.raises(errors.BridgeInputError, match=r"items\[2\]\.seq"):
        MissionClient().upload(bad, clock())
    with pytest.raises(errors.BridgeInputError, match="mission_type"):
        MissionClient().upload(items(2, mission_type=1), clock())


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.sampled_from(
            ["ack", "req", "reqint", "count", "item", "hb", "current", "text", "garbage"]
        ),
        max_size=30,
    ),
    st.integers(0, 2**16),
)
def test_random_messages_do_not_crash(kinds: list[str], seed: int) -> None:
    rng = random.Random(seed)
    clock = FakeClock()
    for start in ("upload", "download"):
        client = MissionClient()
        getattr(client, start)(*((items(4), clock()) if start == "upload" else (clock(),)))
        for kind in kinds:
            msg = {
                "ack": lambda: ack(rng.randrange(17)),
                "req": lambda: request(rng.randrange(-2, 8) % 65536),
                "reqint": lambda: request(rng.randrange(8), int_=True),
                "count": lambda: mission_count(255, 190, rng.randrange(6)),
                "item": lambda: item_to_message(items(6)[rng.randrange(6)], 255, 190),
                "hb": lambda: mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3),
                "current": lambda: mavlink.MAVLink_mission_current_message(rng.randrange(5)),
                "text": lambda: mavlink.MAVLink_statustext_message(4, b"hello"),
                "garbage": lambda: None,
            }[kind]()
            if msg is None:
                junk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40)))
                for decoded in Codec().feed(junk):
                    client.receive(decoded, clock())
                continue
            for decoded in to_client([msg]):
                client.receive(decoded, clock())
            client.poll(clock.advance(rng.random()))
        for _ in range(40):
            client.poll(clock.advance(2.0))
        assert client.done  # every path ends: success or a typed error, never a hang


# -- ground side: download, clear, set current ---------------------------------------------


def test_download_resends_request_list_and_gives_up(clock: FakeClock) -> None:
    client = MissionClient(settings=TransferSettings(retries=2))
    (first,) = to_vehicle(client.download(clock()))
    assert first.get_type() == "MISSION_REQUEST_LIST"
    (again,) = to_vehicle(client.poll(clock.advance(1.6)))
    assert again.get_type() == "MISSION_REQUEST_LIST"
    client.poll(clock.advance(1.6))
    client.poll(clock.advance(1.6))
    assert isinstance(client.error, errors.TransferTimeoutError)


def test_download_requests_items_rerequests_and_acks(clock: FakeClock) -> None:
    client = MissionClient()
    client.download(clock())
    real = items(3)
    (req0,) = feed(client, [mission_count(255, 190, 3, 0, 77)], clock())
    assert req0.get_type() == "MISSION_REQUEST_INT" and req0.seq == 0
    assert feed(client, [item_to_message(real[1], 255, 190)], clock()) == []  # out of sequence
    (again,) = to_vehicle(client.poll(clock.advance(0.3)))  # 250 ms item timeout
    assert again.seq == 0
    feed(client, [item_to_message(real[0], 255, 190)], clock())
    feed(client, [item_to_message(real[1], 255, 190)], clock())
    (final,) = feed(client, [item_to_message(real[2], 255, 190)], clock())
    assert final.get_type() == "MISSION_ACK" and final.type == 0
    assert client.result is not None
    assert client.result.opaque_id == 77
    assert [i.x for i in client.result.items] == [i.x for i in real]


def test_download_empty_mission(clock: FakeClock) -> None:
    client = MissionClient()
    client.download(clock())
    (final,) = feed(client, [mission_count(255, 190, 0)], clock())
    assert final.get_type() == "MISSION_ACK" and client.result is not None
    assert client.result.items == ()


def test_clear_and_set_current(clock: FakeClock) -> None:
    client = MissionClient()
    (clear,) = to_vehicle(client.clear(clock()))
    assert clear.get_type() == "MISSION_CLEAR_ALL"
    feed(client, [ack(0)], clock())
    assert client.result is not None and client.result.operation == "clear"
    client = MissionClient()
    client.set_current(4, clock())
    feed(client, [mavlink.MAVLink_mission_current_message(3)], clock())
    assert client.busy
    feed(client, [mavlink.MAVLink_mission_current_message(4)], clock())
    assert client.result is not None


# -- commands ----------------------------------------------------------------------------------


def test_command_resent_with_confirmation_then_accepted(clock: FakeClock) -> None:
    cmd = CommandClient(400, [1.0], name="ARM")
    (first,) = to_vehicle(cmd.start(clock()))
    (second,) = to_vehicle(cmd.poll(clock.advance(1.6)))
    assert (first.confirmation, second.confirmation) == (0, 1)
    for msg in to_client([mavlink.MAVLink_command_ack_message(400, 5)]):  # IN_PROGRESS
        cmd.receive(msg, clock())
    assert not cmd.done
    for msg in to_client([mavlink.MAVLink_command_ack_message(400, 0)]):
        cmd.receive(msg, clock())
    assert cmd.accepted


def test_command_rejected_is_a_typed_error(clock: FakeClock) -> None:
    cmd = CommandClient(300, [0, 0], name="MISSION_START")
    cmd.start(clock())
    for msg in to_client([mavlink.MAVLink_command_ack_message(300, 4)]):
        cmd.receive(msg, clock())
    assert isinstance(cmd.error, errors.CommandFailedError)
    assert "MISSION_START" in str(cmd.error)


# -- vehicle side ---------------------------------------------------------------------------


class Vehicle:
    """A MissionServer behind bytes, answering one ground client."""

    def __init__(self, flavor: str = "ardupilot", **overrides: object) -> None:
        home = MissionItem(0, 0, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, 473977420, 85455940, 488.0)
        self.server = MissionServer(ServerConfig.for_flavor(flavor, **overrides), lambda: home)

    def send(self, msgs: list[Message], now: float) -> list[Message]:
        out: list[Message] = []
        for msg in to_vehicle(msgs):
            out += [m for _, m in self.server.receive(msg, now, "link")]
        return to_client(out)

    def poll(self, now: float) -> list[Message]:
        return to_client([m for _, m in self.server.poll(now)])


def run_transfer(
    client: MissionClient, vehicle: Vehicle, first: list[Message], clock: FakeClock
) -> None:
    pending = vehicle.send(first, clock())
    for _ in range(2000):
        if client.done:
            return
        out: list[Message] = []
        for msg in pending:
            out += client.receive(msg, clock())
        out += client.poll(clock())
        pending = vehicle.send(out, clock()) + vehicle.poll(clock.advance(0.05))
    raise AssertionError("transfer did not finish")


def test_ardupilot_asks_with_deprecated_request_and_rewrites_on_readback(clock: FakeClock) -> None:
    vehicle = Vehicle()
    mission = mission_of_size(10).items
    client = MissionClient()
    requests = vehicle.send(client.upload(mission, clock()), clock())
    assert requests[0].get_type() == "MISSION_REQUEST"
    client = MissionClient()
    run_transfer(client, vehicle, client.upload(mission, clock()), clock)
    assert client.result is not None
    down = MissionClient()
    run_transfer(down, vehicle, down.download(clock()), clock)
    assert down.result is not None
    got = down.result.items
    assert got[0].x == 473977420  # home, whatever was sent at seq 0
    waypoint = next(i for i in got if i.command == 16 and i.seq > 0)
    speed = next(i for i in got if i.command == 178)
    assert waypoint.frame == 3 and speed.frame == 0
    assert waypoint.param4 == 0.0  # NaN comes back as 0
    assert down.result.opaque_id == vehicle.server.opaque_id != 0


def test_altitude_comes_back_rounded_to_centimetres(clock: FakeClock) -> None:
    vehicle = Vehicle()
    sent = [
        MissionItem(0, 0, 16, 1, 1, 0, 0, 0, 0, 1, 1, 0.0),
        MissionItem(1, 6, 16, 0, 1, 0, 0, 0, 0, 470000000, 85000000, 31.23456),
    ]
    client = MissionClient()
    run_transfer(client, vehicle, client.upload(sent, clock()), clock)
    assert vehicle.server.stored_items()[1].z == pytest.approx(31.23, abs=1e-5)


def test_px4_flavor_requests_int_and_keeps_items(clock: FakeClock) -> None:
    vehicle = Vehicle("px4")
    sent = items(4)
    client = MissionClient()
    (req,) = vehicle.send(client.upload(sent, clock()), clock())
    assert req.get_type() == "MISSION_REQUEST_INT"
    client = MissionClient()
    run_transfer(client, vehicle, client.upload(sent, clock()), clock)
    assert vehicle.server.stored_items()[0].x == sent[0].x
    assert vehicle.server.stored_items()[2].frame == 6


def test_booting_vehicle_answers_no_space_with_text(clock: FakeClock) -> None:
    vehicle = Vehicle()
    vehicle.server.ready = False
    replies = vehicle.send([mission_count(1, 1, 5)], clock())
    assert [m.get_type() for m in replies] == ["MISSION_ACK", "STATUSTEXT"]
    assert replies[0].type == 4 and replies[1].text == "Only 0 items are supported"


def test_capacity_limit_is_no_space(clock: FakeClock) -> None:
    vehicle = Vehicle(capacity=5)
    (reply, text) = vehicle.send([mission_count(1, 1, 6)], clock())
    assert reply.type == 4 and "Only 5 items" in text.text


def test_wrong_seq_gets_invalid_sequence_and_upload_continues(clock: FakeClock) -> None:
    vehicle = Vehicle()
    sent = items(3)
    vehicle.send([mission_count(1, 1, 3)], clock())
    (nack,) = vehicle.send([item_to_message(sent[1], 1, 1)], clock())
    assert nack.get_type() == "MISSION_ACK" and nack.type == 13
    (req,) = vehicle.send([item_to_message(sent[0], 1, 1)], clock())
    assert req.seq == 1


def test_silent_client_gets_rerequests_then_cancelled_after_8_s(clock: FakeClock) -> None:
    vehicle = Vehicle()
    vehicle.send([mission_count(1, 1, 3)], clock())
    rerequests = []
    for _ in range(90):
        for msg in vehicle.poll(clock.advance(0.1)):
            rerequests.append((clock(), msg))
    kinds = [m.get_type() for _, m in rerequests]
    assert kinds.count("MISSION_REQUEST") in (7, 8)
    assert kinds[-1] == "MISSION_ACK" and rerequests[-1][1].type == 15
    assert not vehicle.server.receiving


def test_download_during_upload_is_denied_and_new_count_restarts(clock: FakeClock) -> None:
    vehicle = Vehicle()
    sent = items(3)
    vehicle.send([mission_count(1, 1, 3)], clock())
    vehicle.send([item_to_message(sent[0], 1, 1)], clock())
    (denied,) = vehicle.send([mavlink.MAVLink_mission_request_list_message(1, 1, 0)], clock())
    assert denied.type == 14
    (restart,) = vehicle.send([mission_count(1, 1, 3)], clock())
    assert restart.seq == 0


def test_item_while_not_receiving_is_error_and_other_peer_is_denied(clock: FakeClock) -> None:
    vehicle = Vehicle()
    (err,) = vehicle.send([item_to_message(items(1)[0], 1, 1)], clock())
    assert err.type == 1
    vehicle.send([mission_count(1, 1, 2)], clock())
    intruder = Codec(42, 190)
    msgs = wire([mission_count(1, 1, 2)], intruder, Codec(1, 1))
    (denied,) = [m for _, m in vehicle.server.receive(msgs[0], clock(), "other")]
    assert denied.type == 14


@pytest.mark.parametrize("magic_in_garbage", [False, True])
def test_full_exchange_byte_at_a_time_with_garbage(
    clock: FakeClock, magic_in_garbage: bool
) -> None:
    vehicle = Vehicle()
    client = MissionClient()
    rng = random.Random(1)
    gcs_rx = Codec(255, 190)
    alphabet = [b for b in range(256) if magic_in_garbage or b not in (0xFD, 0xFE)]
    mission = mission_of_size(12).items
    pending = client.upload(mission, clock())
    for _ in range(3000):
        if client.done:
            break
        replies = [
            m for msg in to_vehicle(pending) for _, m in vehicle.server.receive(msg, clock())
        ]
        replies += [m for _, m in vehicle.server.poll(clock.advance(0.05))]
        stream = b"".join(
            bytes(rng.choice(alphabet) for _ in range(rng.randrange(8))) + VEHICLE.pack(m)
            for m in replies
        )
        pending = []
        for byte in stream:
            for msg in gcs_rx.feed(bytes([byte])):
                pending += client.receive(msg, clock())
        pending += client.poll(clock())
    assert client.done
    if magic_in_garbage:
        # A stray 0xFD can swallow the frame after it: that costs retries, and the
        # outcome is a success or a typed error, never an exception or a hang.
        assert client.result is not None or isinstance(client.error, errors.BridgeError)
    else:
        assert client.result is not None
        assert [i.x for i in vehicle.server.items[1:]] == [i.x for i in mission[1:]]
