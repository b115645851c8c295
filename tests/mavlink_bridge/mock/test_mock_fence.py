"""The mock's parameters and fence over real loopback MAVLink: PARAM_REQUEST_READ,
DO_FENCE_ENABLE, the read-back a live flight does, and FENCE_ACTION on a breach."""

from __future__ import annotations

import time

import pytest

from mavlink_bridge import MockAutopilot
from mavlink_bridge.codec import mavlink
from mavlink_bridge.encoding import MissionItem
from mavlink_bridge.errors import TransferTimeoutError, VehicleRefusedError
from mavlink_bridge.flight.fence import enable_fence, read_params
from mavlink_bridge.link import VehicleLink
from mavlink_bridge.mock.params import MAV_PARAM_TYPE_INT8, ParamTable


def start(flavor: str = "ardupilot") -> MockAutopilot:
    return MockAutopilot("tcp:127.0.0.1:0", flavor=flavor, boot_time_s=0.1, speedup=10).start()


def circle_at_home(mock: MockAutopilot) -> MissionItem:
    """An inclusion circle of 20 m at home (5003), as the fence server would store it."""
    home = mock.sim.home
    return MissionItem(
        0, 0, 5003, 0, 1, 20.0, 0.0, 0.0, 0.0,
        round(home.lat_deg * 1e7), round(home.lon_deg * 1e7), 0.0, mission_type=1,
    )  # fmt: skip


def test_param_table_answers_by_name_index_set_and_list() -> None:
    table = ParamTable.for_flavor("ardupilot")
    read = mavlink.MAVLink_param_request_read_message(1, 1, b"FENCE_TYPE", -1)
    (value,) = table.handle(read)
    assert (value.param_id, value.param_value, value.param_type) == ("FENCE_TYPE", 7.0, 2)
    by_index = table.handle(mavlink.MAVLink_param_request_read_message(1, 1, b"", 0))
    assert by_index[0].param_id == "FENCE_ENABLE" and by_index[0].param_index == 0
    assert table.handle(mavlink.MAVLink_param_request_read_message(1, 1, b"NO_SUCH", -1)) == []
    (echo,) = table.handle(
        mavlink.MAVLink_param_set_message(1, 1, b"FENCE_ACTION", 4.4, MAV_PARAM_TYPE_INT8)
    )
    assert echo.param_value == 4.0 and table.get("FENCE_ACTION") == 4.0  # an integer type
    listed = table.handle(mavlink.MAVLink_param_request_list_message(1, 1))
    assert [m.param_id for m in listed] == table.names()
    table.define("WPNAV_SPEED", 1000.0)
    assert table.get("WPNAV_SPEED") == 1000.0


def test_enable_fence_sends_do_fence_enable_and_reads_it_back() -> None:
    mock = start()
    try:
        with VehicleLink(mock.connection) as link:
            before = read_params(link, ["FENCE_ENABLE", "FENCE_TYPE"])
            assert before == {"FENCE_ENABLE": 0.0, "FENCE_TYPE": 7.0}
            report = enable_fence(link, "enable")
            assert report.view() == {
                "mode": "enable",
                "enabled": True,
                "type": 7,
                "action": 1,
                "parameters": {"FENCE_ENABLE": 1.0, "FENCE_TYPE": 7.0, "FENCE_ACTION": 1.0},
                "reason": None,
            }
            assert mock.params.get("FENCE_ENABLE") == 1.0
    finally:
        mock.stop()


def test_upload_only_never_enables_and_an_unknown_parameter_times_out() -> None:
    mock = start()
    try:
        with VehicleLink(mock.connection) as link:
            report = enable_fence(link, "upload_only")
            assert not report.enabled and "FENCE_ENABLE reads 0" in str(report.reason)
            assert mock.params.get("FENCE_ENABLE") == 0.0
            with pytest.raises(TransferTimeoutError, match="NO_SUCH_PARAM not answered"):
                read_params(link, ["NO_SUCH_PARAM"], timeout_s=0.2, retries=1)
    finally:
        mock.stop()


def test_px4_reads_gf_action_and_refuses_a_warning_only_geofence() -> None:
    mock = start("px4")
    try:
        with VehicleLink(mock.connection) as link:
            report = enable_fence(link, "enable")
            assert (report.enabled, report.action, report.parameters) == (
                True,
                2,
                {"GF_ACTION": 2.0},
            )
            mock.params.set("GF_ACTION", 1)
            with pytest.raises(VehicleRefusedError, match="GF_ACTION is 1"):
                enable_fence(link, "enable")
    finally:
        mock.stop()


@pytest.mark.parametrize(
    ("flavor", "params", "mode"),
    [
        ("ardupilot", {"FENCE_ENABLE": 1, "FENCE_ACTION": 2}, "LAND"),  # always land
        ("ardupilot", {"FENCE_ENABLE": 1, "FENCE_ACTION": 3}, "RTL"),  # SmartRTL: RTL here
        ("px4", {"GF_ACTION": 3}, "AUTO.RTL"),  # Return
    ],
)
def test_a_breach_of_an_enabled_fence_acts_and_reports_fence_status(
    flavor: str, params: dict[str, float], mode: str
) -> None:
    mock = start(flavor)
    circle = circle_at_home(mock)
    guided = "GUIDED" if flavor == "ardupilot" else "OFFBOARD"
    try:
        for name, value in params.items():
            assert mock.params.set(name, value)
        with mock._lock:  # a vehicle hovering at home, 10 m up, under guided control
            mock.fence_monitor.load([circle])
            mock.sim.armed, mock.sim.mode, mock.sim.enu = True, guided, [0.0, 0.0, 10.0]
        mock.gust(10.0, 0.0, 5.0)
        end = time.monotonic() + 5.0
        while mock.state()["mode"] != mode and time.monotonic() < end:
            time.sleep(0.02)
        assert mock.state()["mode"] == mode
        status = mock.fence_status()
        assert status["breach_count"] == 1
        assert 19.0 < status["breaches"][0][1] < 21.0  # where it crossed the circle
    finally:
        mock.stop()


def test_a_breach_of_a_fence_not_enabled_is_reported_never_acted_on() -> None:
    mock = start()
    circle = circle_at_home(mock)
    try:
        with mock._lock:
            mock.fence_monitor.load([circle])
            mock.sim.armed, mock.sim.mode, mock.sim.enu = True, "GUIDED", [0.0, 0.0, 10.0]
        mock.gust(10.0, 0.0, 3.0)
        end = time.monotonic() + 5.0
        while mock.fence_status()["breach_count"] == 0 and time.monotonic() < end:
            time.sleep(0.02)
        time.sleep(0.1)
        assert mock.fence_status()["breach_count"] == 1
        assert mock.state()["mode"] == "GUIDED"  # FENCE_ENABLE 0: nothing done
    finally:
        mock.stop()
