"""The mock autopilot's guided flight, driven with raw MAVLink over loopback TCP."""

from __future__ import annotations

import math
import queue
import time
from collections.abc import Callable
from typing import Any

import pymap3d
import pytest

from mavlink_bridge import BridgeInputError, MockAutopilot, VehicleLink
from mavlink_bridge.codec import Message, mavlink
from mavlink_bridge.errors import CommandFailedError
from tests.mavlink_bridge.bridge_helpers import FAST, ORIGIN

Factory = Callable[..., MockAutopilot]
ARM, TAKEOFF, SET_MODE, CHANGE_SPEED, REPOSITION, INTERVAL = 400, 22, 176, 178, 192, 511


class Peer:
    """A VehicleLink plus a queue of everything it hears."""

    def __init__(self, mock: MockAutopilot) -> None:
        self.mock = mock
        self.link = VehicleLink(mock.connection, settings=FAST)
        self.inbox: queue.SimpleQueue[Message] = queue.SimpleQueue()
        self.backlog: list[Message] = []
        self.link.add_listener(self.inbox.put)
        self.link.wait_heartbeat()

    def expect(self, kind: str, timeout_s: float = 2.0, **fields: Any) -> Message:
        """The first message of ``kind`` (with ``fields``) not returned before."""
        end = time.monotonic() + timeout_s
        while True:
            for i, msg in enumerate(self.backlog):
                if msg.get_type() == kind and all(
                    getattr(msg, k) == v for k, v in fields.items()
                ):
                    del self.backlog[i]
                    return msg
            if time.monotonic() > end:
                raise AssertionError(f"no {kind} {fields} within {timeout_s} s")
            try:
                self.backlog.append(self.inbox.get(timeout=0.05))
            except queue.Empty:
                continue

    def command(self, command: int, *params: float) -> Message:
        p = [*params, *[0.0] * (7 - len(params))]
        self.link.send(mavlink.MAVLink_command_long_message(1, 1, command, 0, *p))
        return self.expect("COMMAND_ACK", command=command)

    def target(self, east_m: float, north_m: float, up_m: float, frame: int = 6) -> None:
        lat, lon, _ = pymap3d.enu2geodetic(
            east_m, north_m, 0.0, ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0
        )
        alt = up_m if frame == 6 else ORIGIN.alt_m + up_m
        self.link.send(
            mavlink.MAVLink_set_position_target_global_int_message(
                0, 1, 1, frame, 3576, round(lat * 1e7), round(lon * 1e7), alt,
                0, 0, 0, 0, 0, 0, 0, 0,
            )
        )

    def airborne(self, up_m: float = 10.0) -> None:
        assert self.command(SET_MODE, 1, 4).result == 0
        assert self.command(ARM, 1).result == 0
        assert self.command(TAKEOFF, 0, 0, 0, 0, 0, 0, up_m).result == 0
        wait_until(lambda: self.mock.state()["enu_m"][2] >= up_m - 0.01, 10.0)

    def close(self) -> None:
        self.link.close()


def wait_until(predicate: Callable[[], bool], timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < end, "condition not met in time"
        time.sleep(0.01)


@pytest.fixture
def peer_factory(mock_factory: Factory) -> Any:
    peers: list[Peer] = []

    def make(**kwargs: Any) -> Peer:
        peer = Peer(mock_factory(home=ORIGIN, **kwargs))
        peers.append(peer)
        return peer

    yield make
    for peer in peers:
        peer.close()


def test_arm_refused_while_booting_with_statustext_reason(peer_factory: Any) -> None:
    peer = peer_factory(boot_time_s=30.0)
    ack = peer.command(ARM, 1)
    assert ack.result == 4  # MAV_RESULT_FAILED, as ArduCopter
    text = peer.expect("STATUSTEXT")
    assert text.text == "Arm: Need Position Estimate"
    assert not peer.mock.state()["armed"]


def test_arm_refused_in_a_mode_that_cannot_arm(peer_factory: Any) -> None:
    peer = peer_factory()
    assert peer.command(SET_MODE, 1, 9).result == 0  # LAND
    assert peer.command(ARM, 1).result == 4
    assert "Mode not armable" in peer.expect("STATUSTEXT").text


def test_takeoff_only_in_guided_and_climbs(peer_factory: Any) -> None:
    peer = peer_factory(speedup=20.0)
    assert peer.command(ARM, 1).result == 0  # STABILIZE arms
    assert peer.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 10).result == 4
    peer.airborne(10.0)
    assert peer.mock.state()["mode"] == "GUIDED"


def test_disarm_in_the_air_needs_force(peer_factory: Any) -> None:
    peer = peer_factory(speedup=20.0)
    peer.airborne(5.0)
    assert peer.command(ARM, 0).result == 4
    assert peer.command(ARM, 0, 21196).result == 0


def test_position_target_ignored_without_ack_outside_guided(peer_factory: Any) -> None:
    peer = peer_factory(speedup=20.0)
    peer.airborne(10.0)
    peer.mock.switch_mode("LOITER")
    peer.target(20.0, 0.0, 10.0)
    wait_until(lambda: len(peer.mock.targets_received()) == 1, 2.0)
    assert peer.mock.targets_received()[0]["accepted"] is False
    time.sleep(0.2)
    assert abs(peer.mock.state()["enu_m"][0]) < 1e-6
    kinds = set()
    while not peer.inbox.empty():
        kinds.add(peer.inbox.get().get_type())
    assert "POSITION_TARGET_GLOBAL_INT" not in kinds
    assert "COMMAND_ACK" not in kinds


def kinds_heard(peer: Peer, wait_s: float) -> list[str]:
    """The types of everything ``peer`` heard from now on for ``wait_s``."""
    while not peer.inbox.empty():
        peer.inbox.get()
    time.sleep(wait_s)
    kinds = []
    while not peer.inbox.empty():
        kinds.append(peer.inbox.get().get_type())
    return kinds


@pytest.mark.parametrize("frame", [5, 6])
def test_position_target_is_flown_and_echoed_in_frame_0_amsl(peer_factory: Any, frame: int) -> None:
    peer = peer_factory(speedup=20.0)
    peer.airborne(10.0)
    peer.target(15.0, -5.0, 10.0, frame=frame)
    # ArduCopter echoes its target only on a link that asked for message 87.
    assert "POSITION_TARGET_GLOBAL_INT" not in kinds_heard(peer, 0.3)
    assert peer.command(INTERVAL, 87, 250_000).result == 0
    echo = peer.expect("POSITION_TARGET_GLOBAL_INT")
    assert echo.coordinate_frame == 0
    assert echo.type_mask == 3576
    assert echo.alt == pytest.approx(ORIGIN.alt_m + 10.0, abs=1e-3)
    wait_until(lambda: math.dist(peer.mock.state()["enu_m"][:2], (15.0, -5.0)) < 0.05, 10.0)


def test_change_speed_in_guided_reset_on_guided_entry_capped(peer_factory: Any) -> None:
    peer = peer_factory(speedup=20.0, max_speed_mps=8.0)
    peer.airborne(5.0)
    assert peer.command(CHANGE_SPEED, 1, 3.0, -1).result == 0
    assert peer.mock.state()["guided_speed_mps"] == 3.0
    assert peer.command(CHANGE_SPEED, 1, 50.0, -1).result == 0
    assert peer.mock.state()["guided_speed_mps"] == 8.0
    assert peer.command(CHANGE_SPEED, 1, 3.0, -1).result == 0
    peer.mock.switch_mode("LOITER")
    assert peer.command(CHANGE_SPEED, 1, 4.0, -1).result == 4  # not in LOITER
    assert peer.command(SET_MODE, 1, 4).result == 0
    # ArduCopter starts GUIDED at WPNAV_SPEED (10 m/s), here capped at the vehicle's 8.
    assert peer.mock.state()["guided_speed_mps"] == 8.0


def test_guided_leg_is_flown_as_arducopter_sitl_flew_it(peer_factory: Any) -> None:
    """30 m at 5 m/s from a standstill: SITL entered the 2 m radius after 6.6 s (+-0.5)."""
    peer = peer_factory(speedup=10.0)
    peer.airborne(10.0)
    assert peer.command(CHANGE_SPEED, 1, 5.0, -1).result == 0
    t0 = peer.mock.state()["time_s"]
    peer.target(30.0, 0.0, 10.0)
    speeds: list[float] = []
    entered: list[float] = []

    def arrived() -> bool:
        state = peer.mock.state()
        speeds.append(state["ground_speed_mps"])
        if not entered and math.dist(state["enu_m"][:2], (30.0, 0.0)) <= 2.0:
            entered.append(state["time_s"] - t0)
        return bool(state["enu_m"][0] >= 29.98 and state["ground_speed_mps"] == 0.0)

    wait_until(arrived, 5.0)
    # The wall clock's 5 ms ticks are 50 ms of vehicle time at 10x.
    assert entered and 6.1 <= entered[0] <= 7.1 + 0.1, entered
    assert max(speeds) <= 5.0 + 1e-9


def test_set_message_interval_sets_position_rate_in_vehicle_time(peer_factory: Any) -> None:
    peer = peer_factory(speedup=2.0, telemetry_hz=2.0)
    assert peer.command(INTERVAL, 33, 50_000).result == 0  # 20 Hz vehicle = 40 Hz wall
    time.sleep(0.1)
    while not peer.inbox.empty():
        peer.inbox.get()
    time.sleep(0.5)
    count = 0
    while not peer.inbox.empty():
        count += peer.inbox.get().get_type() == "GLOBAL_POSITION_INT"
    assert 12 <= count <= 25, count


def test_px4_reposition_reads_z_as_amsl_and_holds(peer_factory: Any) -> None:
    peer = peer_factory(flavor="px4", speedup=20.0)
    assert peer.command(ARM, 1).result == 0
    nan = math.nan
    assert peer.command(TAKEOFF, 0, 0, 0, nan, nan, nan, ORIGIN.alt_m + 8).result == 0
    wait_until(lambda: peer.mock.state()["mode"] == "AUTO.LOITER", 10.0)
    assert peer.mock.state()["enu_m"][2] == pytest.approx(8.0, abs=0.01)
    lat, lon, _ = pymap3d.enu2geodetic(10.0, 10.0, 0.0, ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0)
    # frame 6 says "relative", but PX4 reads z as AMSL.
    peer.link.send(
        mavlink.MAVLink_command_int_message(
            1, 1, 6, REPOSITION, 0, 0, 3.0, 1, 0, math.nan,
            round(lat * 1e7), round(lon * 1e7), ORIGIN.alt_m + 12.0,
        )
    )
    assert peer.expect("COMMAND_ACK", command=REPOSITION).result == 0
    wait_until(lambda: math.dist(peer.mock.state()["enu_m"], (10.0, 10.0, 12.0)) < 0.05, 10.0)
    assert peer.mock.state()["mode"] == "AUTO.LOITER"
    assert peer.mock.targets_received()[-1]["kind"] == "DO_REPOSITION"


def test_reposition_as_command_long_is_denied(peer_factory: Any) -> None:
    peer = peer_factory(speedup=20.0)
    peer.airborne(5.0)
    assert peer.command(REPOSITION, -1, 1, 0, 0, 47.0, 8.0, 10).result == 2


def test_go_silent_for_a_while_then_back(peer_factory: Any) -> None:
    peer = peer_factory()
    peer.mock.go_silent(0.6)
    time.sleep(0.1)
    while not peer.inbox.empty():
        peer.inbox.get()
    time.sleep(0.3)
    assert peer.inbox.empty()
    peer.expect("HEARTBEAT", timeout_s=2.0)


def test_switch_mode_rejects_unknown_names(peer_factory: Any) -> None:
    peer = peer_factory()
    with pytest.raises(BridgeInputError, match="mode"):
        peer.mock.switch_mode("WARP")
    peer.mock.switch_mode("RTL")
    assert peer.expect("HEARTBEAT", custom_mode=6).custom_mode == 6


def test_link_command_surfaces_refusal(peer_factory: Any) -> None:
    peer = peer_factory()
    with pytest.raises(CommandFailedError, match="MAV_RESULT 4"):
        peer.link.command(TAKEOFF, [0, 0, 0, 0, 0, 0, 10], "TAKEOFF")


def test_target_echo_only_on_the_link_that_asked_at_its_rate(peer_factory: Any) -> None:
    asking = peer_factory(speedup=1.0)
    other = Peer(asking.mock)
    try:
        asking.airborne(5.0)
        asking.target(10.0, 0.0, 5.0)
        assert asking.command(INTERVAL, 87, 100_000).result == 0  # 10 Hz
        heard = kinds_heard(asking, 1.0)
        assert 7 <= heard.count("POSITION_TARGET_GLOBAL_INT") <= 12, heard
        assert "POSITION_TARGET_GLOBAL_INT" not in kinds_heard(other, 0.5)
        # REQUEST_DATA_STREAM of its group (EXTENDED_STATUS, 2) at 4 Hz, then off.
        other.link.send(mavlink.MAVLink_request_data_stream_message(1, 1, 2, 4, 1))
        heard = kinds_heard(other, 1.0)
        assert 3 <= heard.count("POSITION_TARGET_GLOBAL_INT") <= 6, heard
        other.link.send(mavlink.MAVLink_request_data_stream_message(1, 1, 2, 4, 0))
        time.sleep(0.2)
        assert "POSITION_TARGET_GLOBAL_INT" not in kinds_heard(other, 0.5)
    finally:
        other.close()


def test_boot_resets_a_mode_set_during_it_and_says_ready(peer_factory: Any) -> None:
    # The boot starts with the first client (as SITL's); 4 s leave room on a loaded host.
    peer = peer_factory(boot_time_s=4.0)
    assert peer.expect("HEARTBEAT").system_status == 1  # MAV_STATE_BOOT
    assert peer.command(SET_MODE, 1, 4).result == 0  # accepted while booting, as ArduCopter
    assert peer.expect("HEARTBEAT", custom_mode=4).system_status == 1
    assert peer.expect("STATUSTEXT", timeout_s=6.0).text == "ArduPilot Ready"
    beat = peer.expect("HEARTBEAT", custom_mode=0)  # STABILIZE again, STANDBY
    assert beat.system_status == 3
    assert peer.command(SET_MODE, 1, 4).result == 0  # after boot, GUIDED stays
    time.sleep(1.2)
    assert peer.mock.state()["mode"] == "GUIDED"


@pytest.mark.parametrize(
    ("kwargs", "name", "value", "ptype", "unknown"),
    [
        ({}, "WPNAV_SPEED", 1000.0, 9, "WP_SPD"),
        ({"param_names": "4.7", "wpnav_speed_mps": 8.0}, "WP_SPD", 8.0, 9, "WPNAV_SPEED"),
        ({"angle_max_deg": 30.0}, "ANGLE_MAX", 3000.0, 4, "ATC_ANGLE_MAX"),
        ({"flavor": "px4"}, "MPC_ACC_HOR", 2.5, 9, "WPNAV_ACCEL"),
    ],
)
def test_param_request_read_over_the_link(
    peer_factory: Any, kwargs: dict[str, Any], name: str, value: float, ptype: int, unknown: str
) -> None:
    peer = peer_factory(**kwargs)
    peer.link.send(mavlink.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
    answer = peer.expect("PARAM_VALUE")
    assert (answer.param_id, answer.param_value, answer.param_type) == (name, value, ptype)
    # ArduPilot does not answer a name it does not have.
    peer.link.send(mavlink.MAVLink_param_request_read_message(1, 1, unknown.encode(), -1))
    assert "PARAM_VALUE" not in kinds_heard(peer, 0.3)


def test_param_set_over_the_link_changes_the_guided_speed(peer_factory: Any) -> None:
    peer = peer_factory()
    peer.link.send(mavlink.MAVLink_param_set_message(1, 1, b"WPNAV_SPEED", 600.0, 9))
    assert peer.expect("PARAM_VALUE").param_value == 600.0
    assert peer.mock.params.values.speed_mps == 6.0
    assert peer.command(SET_MODE, 1, 4).result == 0
    assert peer.mock.state()["guided_speed_mps"] == 6.0  # GUIDED starts at WPNAV_SPEED


def test_a_3072_stream_over_the_link_is_tracked(peer_factory: Any) -> None:
    """Samples of a line east at 3 m/s, sent at 10 Hz of vehicle time: the vehicle follows."""
    peer = peer_factory(speedup=5.0)
    peer.airborne(10.0)
    t0 = peer.mock.state()["time_s"]
    errors = []
    while (t := peer.mock.state()["time_s"] - t0) < 8.0:
        lat, lon, _ = pymap3d.enu2geodetic(3.0 * t, 0.0, 0.0, ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0)
        peer.link.send(
            mavlink.MAVLink_set_position_target_global_int_message(
                0, 1, 1, 6, 3072, round(lat * 1e7), round(lon * 1e7), 10.0,
                0.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            )
        )  # fmt: skip
        state = peer.mock.state()
        if t > 4.0:  # caught up after the start from rest
            errors.append(abs(state["enu_m"][0] - 3.0 * (state["time_s"] - t0)))
        time.sleep(0.02)  # 0.1 s of vehicle time
    streamed = [t for t in peer.mock.targets_received() if t["type_mask"] == 3072]
    assert streamed and all(t["accepted"] for t in streamed)
    assert peer.mock.state()["velocity_enu_mps"][0] == pytest.approx(3.0, abs=0.1)
    assert max(errors) < 0.5, max(errors)
