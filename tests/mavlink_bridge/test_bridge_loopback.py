"""End to end over real MAVLink 2 on loopback sockets: the bridge against the mock autopilot."""

from __future__ import annotations

import dataclasses
import socket
import threading
import time
from collections.abc import Callable

import pytest

from mavlink_bridge import (
    FaultConfig,
    MockAutopilot,
    TransferSettings,
    VehicleLink,
    build_mission,
    download_mission,
    errors,
    read_status,
    upload_mission,
)
from mavlink_bridge.codec import Codec, mavlink
from mavlink_bridge.mission.timeline import nav_reached
from tests.mavlink_bridge.bridge_helpers import FAST, ORIGIN, mission_of_size, plan_result

Factory = Callable[..., MockAutopilot]


def test_upload_verifies_over_tcp(mock: MockAutopilot) -> None:
    mission = mission_of_size(30)
    report = upload_mission(mock.connection, mission)
    assert report.verified and report.items_sent == 30 and report.ack_received
    assert report.opaque_id == mock.server.opaque_id != 0
    assert report.elapsed_s < 5
    stored = mock.mission()
    assert [i.x for i in stored[1:]] == [i.x for i in mission.items[1:]]
    assert report.to_dict()["elapsed_s"] == report.elapsed_s
    assert "elapsed" not in report.to_dict()  # one name for the time, with its unit


def test_upload_verifies_over_udp(mock_factory: Factory) -> None:
    mock = mock_factory("udp:127.0.0.1:0")
    assert mock.connection.startswith("udpout:")
    report = upload_mission(mock.connection, mission_of_size(12))
    assert report.verified


def test_upload_verifies_with_the_ground_side_listening_udpin(mock_factory: Factory) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    mock = mock_factory(f"udpout:127.0.0.1:{port}")
    assert mock.connection == f"udpin:127.0.0.1:{port}"
    assert upload_mission(mock.connection, mission_of_size(12)).verified


def test_delayed_link_still_verifies_and_set_current_works(mock_factory: Factory) -> None:
    mock = mock_factory(faults=FaultConfig(delay_ms=40))
    with VehicleLink(mock.connection) as link:
        assert link.upload(mission_of_size(12)).verified
        link.set_current(5)
        assert link.status().current_item == 5


def test_px4_flavor_without_home(mock_factory: Factory) -> None:
    mock = mock_factory(flavor="px4")
    mission = build_mission(plan_result(), ORIGIN, include_home=False)
    report = upload_mission(mock.connection, mission)
    assert report.verified
    downloaded = download_mission(mock.connection)
    assert [i.to_dict() for i in downloaded] == [i.to_dict() for i in mock.mission()]
    assert mock.mission()[0].command == 22  # takeoff first: nothing rewritten


def test_missing_home_placeholder_on_ardupilot_is_a_mismatch(mock: MockAutopilot) -> None:
    mission = build_mission(plan_result(), ORIGIN, include_home=False)
    with pytest.raises(errors.VerificationMismatchError, match="seq 0: command 22 != 16"):
        upload_mission(mock.connection, mission)


def test_upload_waits_for_boot_to_finish(mock_factory: Factory) -> None:
    mock = mock_factory(boot_time_s=1.0)
    start = time.monotonic()
    report = upload_mission(mock.connection, mission_of_size(10))
    assert report.verified and time.monotonic() - start >= 0.9


def test_vehicle_stuck_in_boot_is_not_ready(mock_factory: Factory) -> None:
    mock = mock_factory(boot_time_s=30.0)
    settings = dataclasses.replace(FAST, ready_timeout_s=0.5)
    with pytest.raises(errors.VehicleNotReadyError):
        upload_mission(mock.connection, mission_of_size(10), settings=settings)


def test_autopilot_going_silent_mid_upload_times_out(mock_factory: Factory) -> None:
    mock = mock_factory(faults=FaultConfig(silent_after_items=4))
    settings = TransferSettings(timeout_s=0.2, retries=3)
    start = time.monotonic()
    with pytest.raises(errors.TransferTimeoutError, match="4/12"):
        upload_mission(mock.connection, mission_of_size(12), settings=settings)
    assert time.monotonic() - start < 0.2 * 4 + 2.0  # within the retries, never a hang


def test_chosen_error_ack_is_typed(mock_factory: Factory) -> None:
    mock = mock_factory(faults=FaultConfig(error_ack=(10, 3)))
    with pytest.raises(errors.MissionInvalidParam5XError, match="MAV_MISSION_INVALID_PARAM5_X"):
        upload_mission(mock.connection, mission_of_size(10))


def test_too_many_items_is_no_space(mock_factory: Factory) -> None:
    mock = mock_factory(capacity=8)
    with pytest.raises(errors.MissionNoSpaceError):
        upload_mission(mock.connection, mission_of_size(10))


def test_no_autopilot_gives_no_heartbeat(mock_factory: Factory) -> None:
    mock = mock_factory()
    mock.go_silent()
    settings = dataclasses.replace(FAST, heartbeat_timeout_s=0.5)
    with pytest.raises(errors.NoHeartbeatError):
        read_status(mock.connection, settings=settings)


def test_connection_refused_is_a_link_error() -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with pytest.raises(errors.LinkError, match="cannot open"):
        upload_mission(f"tcp:127.0.0.1:{port}", mission_of_size(10))


def test_garbage_and_random_messages_do_not_crash_the_mock(mock: MockAutopilot) -> None:
    codec = Codec(200, 1)
    noise = [
        mavlink.MAVLink_mission_item_int_message(1, 1, 5, 6, 16, 0, 1, 0, 0, 0, 0, 1, 1, 1.0),
        mavlink.MAVLink_mission_ack_message(1, 1, 3),
        mavlink.MAVLink_mission_request_int_message(1, 1, 99),
        mavlink.MAVLink_command_long_message(1, 1, 9999, 0, 0, 0, 0, 0, 0, 0, 0),
        mavlink.MAVLink_set_mode_message(1, 1, 12345),
    ]
    with socket.create_connection(("127.0.0.1", mock.port)) as raw:
        for i in range(50):
            raw.sendall(bytes((i * 37 + k) % 256 for k in range(23)))
            raw.sendall(codec.pack(noise[i % len(noise)]))
        time.sleep(0.2)
    assert upload_mission(mock.connection, mission_of_size(10)).verified


def test_garbage_from_the_vehicle_side_does_not_crash_the_bridge() -> None:
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]
    stop = threading.Event()

    def noisy_vehicle() -> None:
        conn, _ = server.accept()
        codec = Codec(1, 1)
        with conn:
            while not stop.is_set():
                conn.sendall(b"\xfd\x10garbage\xfe\x00\x01" + bytes(range(40)))
                conn.sendall(codec.pack(mavlink.MAVLink_statustext_message(4, b"noise")))
                time.sleep(0.01)

    thread = threading.Thread(target=noisy_vehicle, daemon=True)
    thread.start()
    try:
        settings = dataclasses.replace(FAST, heartbeat_timeout_s=0.5)
        with pytest.raises(errors.NoHeartbeatError):
            read_status(f"tcp:127.0.0.1:{port}", settings=settings)
    finally:
        stop.set()
        thread.join(2)
        server.close()


def test_vehicle_link_is_thread_safe(mock: MockAutopilot) -> None:
    failures: list[BaseException] = []
    with VehicleLink(mock.connection) as link:

        def poll_status() -> None:
            try:
                for _ in range(50):
                    link.status()
                    time.sleep(0.005)
            except BaseException as exc:  # pragma: no cover - reported below
                failures.append(exc)

        pollers = [threading.Thread(target=poll_status) for _ in range(3)]
        for t in pollers:
            t.start()
        uploads = [
            threading.Thread(target=link.upload, args=(mission_of_size(10),)) for _ in range(2)
        ]
        for t in uploads:
            t.start()
        for t in pollers + uploads:
            t.join(30)
        assert not failures
        status = link.status()
        assert status.connected and status.autopilot == "ardupilot"
        assert status.position is not None


def test_lossy_uploads_verify_or_fail_clearly(mock_factory: Factory) -> None:
    faults = FaultConfig(drop=0.2, duplicate=0.05, reorder=0.05, seed=3)
    mock = mock_factory(faults=faults, rerequest_interval_s=0.25)
    mission = mission_of_size(16)
    outcomes = []
    with VehicleLink(mock.connection, settings=FAST) as link:
        for _ in range(10):
            try:
                report = link.upload(mission)
            except errors.BridgeError as exc:
                outcomes.append(type(exc).__name__)
                continue
            assert report.verified
            stored = mock.mission()
            # A reported success always means the vehicle holds this mission.
            assert [(i.command, i.x, i.y) for i in stored[1:]] == [
                (i.command, i.x, i.y) for i in mission.items[1:]
            ]
            outcomes.append("ok")
    assert outcomes.count("ok") >= 8, outcomes
    assert sum(mock.fault_counts().values()) > 0


def test_flight_reaches_every_breaking_point_on_schedule(mock_factory: Factory) -> None:
    mock = mock_factory(speedup=20.0)
    points = [[0, 0], [40, 0], [40, 30], [40, 30], [0, 30], [0, 0]]
    mission = build_mission(plan_result(points, slot_s=5.0), ORIGIN, finish="land")
    upload_mission(mock.connection, mission)
    with VehicleLink(mock.connection) as link:
        link.start()
        status = link.wait_reached(len(mission.items) - 1, timeout_s=20)
    # Reported as ArduCopter does (a waypoint by the DO_CHANGE_SPEED after it).
    reached_at_s = nav_reached(mission.items, status.reached_at_s)
    t0 = reached_at_s[mission.waypoint_seq[0]]
    for n, seq in enumerate(mission.waypoint_seq):
        if n and mission.waypoint_seq[n - 1] == seq:
            continue  # the hover: reached once, at its first breaking point
        scheduled = mission.scheduled_s[n]
        actual = reached_at_s[seq] - t0
        assert abs(actual - scheduled) <= 0.05 * max(scheduled, mission.slot_duration_s), (
            n,
            actual,
        )
    assert not status.armed or status.mode in ("AUTO", "LAND")
