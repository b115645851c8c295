"""The mock's guided streams (type_mask 3072) and its parameters, on the vehicle's own clock."""

from __future__ import annotations

import math

import pymap3d
import pytest

from mavlink_bridge.codec import Message, mavlink
from mavlink_bridge.mock import guided
from mavlink_bridge.mock.params import ParamTable, VehicleParams
from mavlink_bridge.mock.vehicle import GUIDED_TIMEOUT_S, VehicleSim
from tests.mavlink_bridge.bridge_helpers import ORIGIN

ALT_M = 10.0
RATE_HZ = 10.0


def trajectory(t: float) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
    """A smooth path from rest (east: minimum-jerk 60 m in 20 s; north: a 5 m swing)."""
    T, D = 20.0, 60.0
    s = min(max(t / T, 0.0), 1.0)
    e = D * (10 * s**3 - 15 * s**4 + 6 * s**5)
    ve = D / T * (30 * s**2 - 60 * s**3 + 30 * s**4)
    ae = D / T**2 * (60 * s - 180 * s**2 + 120 * s**3)
    w = 2 * math.pi / T
    n, vn, an = 5 * (1 - math.cos(w * t)), 5 * w * math.sin(w * t), 5 * w * w * math.cos(w * t)
    return (e, n), (ve, vn), (ae, an)


def hovering() -> VehicleSim:
    sim = VehicleSim("ardupilot", ORIGIN)
    sim.armed, sim.mode, sim.enu = True, "GUIDED", [0.0, 0.0, ALT_M]
    return sim


def setpoint(east: float, north: float, vel: tuple[float, float], acc: tuple[float, float],
             type_mask: int = 3072) -> Message:  # fmt: skip
    """SET_POSITION_TARGET_GLOBAL_INT frame 6 as the flight streams it (NED: vx north)."""
    lat, lon, _ = pymap3d.enu2geodetic(east, north, 0.0, ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0)
    return mavlink.MAVLink_set_position_target_global_int_message(
        0, 1, 1, 6, type_mask, round(lat * 1e7), round(lon * 1e7), ALT_M,
        vel[1], vel[0], 0.0, acc[1], acc[0], 0.0, 0.0, 0.0,
    )  # fmt: skip


def fly_stream(type_mask: int) -> list[float]:
    """Stream the trajectory at 10 Hz for 20 s; the tracking error at every 10 ms step."""
    sim = hovering()
    errors = []
    steps_per_sample = round(1 / RATE_HZ / 0.01)
    for k in range(int(20.0 * RATE_HZ)):
        t = k / RATE_HZ
        pos, vel, acc = trajectory(t)
        assert guided.position_target(sim, setpoint(*pos, vel, acc, type_mask))
        for j in range(1, steps_per_sample + 1):
            sim.step(0.01)
            want, _, _ = trajectory(t + j * 0.01)
            errors.append(math.dist(sim.enu[:2], want))
    return errors


def test_stream_is_tracked_with_feed_forward() -> None:
    errors = fly_stream(3072)
    rms = math.sqrt(sum(e * e for e in errors) / len(errors))
    assert rms < 0.05, rms
    assert max(errors) < 0.15, max(errors)


def test_the_same_path_as_position_only_targets_lags_behind() -> None:
    """Without velocity and acceleration each sample is a place to stop: far worse."""
    feed_forward = max(fly_stream(3072))
    position_only = max(fly_stream(3576))
    assert position_only > 5 * feed_forward
    assert position_only > 1.0


def test_stream_fields_are_north_east_and_the_input_moves_on_between_samples() -> None:
    sim = hovering()
    # At rest at the origin, moving north at 2 m/s: the vehicle follows north only.
    assert guided.position_target(sim, setpoint(0.0, 0.0, (0.0, 2.0), (0.0, 0.0)))
    sim.step(2.0)
    assert sim.enu[1] > 1.5 and abs(sim.enu[0]) < 1e-6
    for t in (2.0, 4.0, 6.0):  # samples 2 s apart (within GUID_TIMEOUT) of the same line
        assert guided.position_target(sim, setpoint(0.0, 2.0 * t, (0.0, 2.0), (0.0, 0.0)))
        sim.step(2.0)
    # Caught up with the input (8 s * 2 m/s = 16 m), at its speed.
    assert sim.enu[1] == pytest.approx(16.0, abs=0.1)
    assert sim.velocity_mps[1] == pytest.approx(2.0, abs=0.05)


def test_stream_not_renewed_stops_after_guid_timeout() -> None:
    sim = hovering()
    assert guided.position_target(sim, setpoint(0.0, 0.0, (3.0, 0.0), (0.0, 0.0)))
    sim.step(GUIDED_TIMEOUT_S + 12.0)
    east = sim.enu[0]
    # The input moved 3 m/s * 3 s = 9 m on; the vehicle stopped there.
    assert east == pytest.approx(3.0 * GUIDED_TIMEOUT_S, abs=0.2)
    assert sim.ground_speed_mps == pytest.approx(0.0, abs=0.01)


def test_stream_velocity_or_acceleration_only_is_ignored() -> None:
    sim = hovering()
    assert not guided.position_target(sim, setpoint(0.0, 0.0, (1.0, 0.0), (0.0, 0.0), 3079))


def test_non_finite_stream_fields_are_ignored() -> None:
    sim = hovering()
    assert not guided.position_target(sim, setpoint(5.0, 0.0, (math.nan, 0.0), (0.0, 0.0)))


def request_read(name: str, index: int = -1) -> Message:
    return mavlink.MAVLink_param_request_read_message(1, 1, name.encode(), index)


@pytest.mark.parametrize(
    ("spelling", "name", "value", "ptype"),
    [
        ("4.6", "WPNAV_SPEED", 1000.0, 9),
        ("4.6", "WPNAV_ACCEL", 250.0, 9),
        ("4.6", "PSC_JERK_XY", 5.0, 9),
        ("4.6", "ANGLE_MAX", 4500.0, 4),
        ("4.6", "GUID_OPTIONS", 0.0, 6),
        ("4.7", "WP_SPD", 10.0, 9),
        ("4.7", "WP_ACC", 2.5, 9),
        ("4.7", "PSC_NE_JERK", 5.0, 9),
        ("4.7", "ATC_ANGLE_MAX", 45.0, 9),
        ("px4", "MPC_XY_VEL_MAX", 10.0, 9),
    ],
)
def test_param_read_by_name(spelling: str, name: str, value: float, ptype: int) -> None:
    table = ParamTable(VehicleParams(), spelling)
    (answer,) = table.read(request_read(name))
    assert answer.get_type() == "PARAM_VALUE"
    assert answer.param_id == name
    assert answer.param_value == pytest.approx(value)
    assert answer.param_type == ptype
    assert answer.param_count == len(table.names)
    assert table.names[answer.param_index] == name
    # By index: the same answer.
    (again,) = table.read(request_read("", answer.param_index))
    assert (again.param_id, again.param_value) == (answer.param_id, answer.param_value)


def test_unknown_name_gets_no_answer() -> None:
    assert ParamTable(VehicleParams(), "4.6").read(request_read("WP_SPD")) == []
    assert ParamTable(VehicleParams(), "4.7").read(request_read("WPNAV_SPEED")) == []
    assert ParamTable(VehicleParams(), "none").read(request_read("WPNAV_SPEED")) == []
    assert ParamTable(VehicleParams(), "4.6").read(request_read("", 99)) == []


def test_param_set_changes_the_motion_and_answers() -> None:
    values = VehicleParams()
    table = ParamTable(values, "4.6")
    (answer,) = table.set(mavlink.MAVLink_param_set_message(1, 1, b"WPNAV_ACCEL", 100.0, 9))
    assert answer.param_value == pytest.approx(100.0)
    assert values.accel_mps2 == pytest.approx(1.0)
    sim = VehicleSim("ardupilot", ORIGIN, params=values)
    assert sim.acceleration_mps2 == pytest.approx(1.0)
    # A value the vehicle cannot hold is not taken; an unknown name is ignored.
    (kept,) = table.set(mavlink.MAVLink_param_set_message(1, 1, b"WPNAV_ACCEL", -5.0, 9))
    assert kept.param_value == pytest.approx(100.0)
    assert table.set(mavlink.MAVLink_param_set_message(1, 1, b"NOPE", 1.0, 9)) == []
    table.set(mavlink.MAVLink_param_set_message(1, 1, b"GUID_OPTIONS", 64.0, 6))
    assert values.guid_options == 64


def test_guided_starts_at_wpnav_speed() -> None:
    sim = VehicleSim("ardupilot", ORIGIN, params=VehicleParams(speed_mps=7.0))
    sim.armed = True
    sim.set_mode_name("GUIDED")
    assert sim.guided_speed_mps == 7.0
