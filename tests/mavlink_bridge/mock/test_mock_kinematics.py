"""The mock copter's guided kinematics on its own clock (no sockets): ArduCopter-like shaping."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from mavlink_bridge.mock.params import VehicleParams
from mavlink_bridge.mock.vehicle import VehicleSim
from tests.mavlink_bridge.bridge_helpers import ORIGIN

A_MPS2, V_MPS, J_MPS3 = 2.5, 4.0, 5.0


def cruising_east() -> VehicleSim:
    """A vehicle in GUIDED at 10 m, cruising east at 4 m/s (50 m into a 100 m leg)."""
    sim = hovering(V_MPS, accel_mps2=A_MPS2)
    sim.fly_to((100.0, 0.0, 10.0), 0, 0)
    until(sim, lambda s: s.enu[0] >= 50.0)
    assert sim.velocity_mps == pytest.approx([V_MPS, 0.0, 0.0], abs=1e-3)
    return sim


def until(sim: VehicleSim, done: Callable[[VehicleSim], bool], limit_s: float = 30.0) -> float:
    """Step 10 ms at a time until ``done``; the vehicle seconds it took."""
    t0 = sim.time_s
    while not done(sim):
        assert sim.time_s - t0 < limit_s, "not reached"
        sim.step(0.01)
    return sim.time_s - t0


def within(point: tuple[float, float, float], radius_m: float) -> Callable[[VehicleSim], bool]:
    return lambda s: math.dist(s.enu, point) <= radius_m


def hovering(speed_mps: float, **params: float) -> VehicleSim:
    """A vehicle in GUIDED at rest at 10 m, DO_CHANGE_SPEED ``speed_mps`` done."""
    sim = VehicleSim("ardupilot", ORIGIN, params=VehicleParams(**params))
    sim.armed, sim.mode, sim.enu, sim.guided_speed_mps = True, "GUIDED", [0.0, 0.0, 10.0], speed_mps
    return sim


@pytest.mark.parametrize(("speed_mps", "sitl_s"), [(5.0, 6.6), (3.0, 10.6)])
def test_calibration_against_arducopter_sitl(speed_mps: float, sitl_s: float) -> None:
    """From a standstill, 30 m away: SITL entered the 2 m radius after 6.6 s / 10.6 s."""
    sim = hovering(speed_mps)
    sim.fly_to((30.0, 0.0, 10.0), 0, 0)
    entered = until(sim, within((30.0, 0.0, 10.0), 2.0))
    assert entered == pytest.approx(sitl_s, abs=0.5)
    # Harder than the jerk-free trapezoid d/v + v/2a - r/v would be.
    assert entered > 30.0 / speed_mps + speed_mps / (2 * A_MPS2) - 2.0 / speed_mps


def test_position_target_is_a_place_to_stop_within_speed_accel_and_jerk() -> None:
    sim = hovering(V_MPS)
    sim.fly_to((20.0, 0.0, 10.0), 0, 0)
    speeds, accels, jerks, prev = [], [], [], [0.0, 0.0]
    while sim.leg.target is not None:
        sim.step(0.01)
        speeds.append(sim.ground_speed_mps)
        accels.append(math.hypot(*sim.accel_en))
        jerks.append(math.dist(sim.accel_en, prev) / 0.01)
        prev = list(sim.accel_en)
        assert sim.time_s < 30.0
    assert max(speeds) <= V_MPS + 1e-9
    assert max(speeds) > V_MPS - 0.01  # it does cruise
    assert max(accels) <= A_MPS2 + 1e-9
    assert max(jerks) <= J_MPS3 + 1e-6
    assert sim.enu == [20.0, 0.0, 10.0] and sim.velocity_mps == [0.0, 0.0, 0.0]


def test_parameters_drive_the_motion() -> None:
    """A lower WPNAV_ACCEL / PSC_JERK_XY is slower; a low ANGLE_MAX caps the acceleration."""
    times = {}
    for name, params in {
        "default": {},
        "accel": {"accel_mps2": 1.0},
        "jerk": {"jerk_mps3": 1.0},
        "angle": {"angle_max_deg": 5.0},  # g tan 5 deg = 0.86 m/s^2
    }.items():
        sim = hovering(5.0, **params)
        sim.fly_to((30.0, 0.0, 10.0), 0, 0)
        peak = 0.0
        t0 = sim.time_s
        while not within((30.0, 0.0, 10.0), 2.0)(sim):
            sim.step(0.01)
            peak = max(peak, math.hypot(*sim.accel_en))
        times[name] = sim.time_s - t0
        if name == "angle":
            assert peak <= 9.80665 * math.tan(math.radians(5.0)) + 1e-9
    assert times["accel"] > times["default"] + 1.0
    assert times["jerk"] > times["default"] + 0.5
    assert times["angle"] > times["accel"]


def test_target_behind_a_moving_vehicle_costs_the_braking() -> None:
    sim = cruising_east()
    x0 = sim.enu[0]
    target = (x0 - 20.0, 0.0, 10.0)
    sim.fly_to(target, 0, 0)
    farthest = x0
    t0 = sim.time_s
    while not within(target, 2.0)(sim):
        farthest = max(farthest, sim.enu[0])
        sim.step(0.01)
    # It keeps going east until its 4 m/s are braked away, jerk-limited:
    # v (v/A + A/J) / 2 = 4.2 m (without the jerk limit v^2 / 2A = 3.2 m).
    braking_m = V_MPS * (V_MPS / A_MPS2 + A_MPS2 / J_MPS3) / 2
    assert farthest - x0 == pytest.approx(braking_m, abs=0.1)
    assert sim.time_s - t0 > 5.67 + V_MPS / A_MPS2  # the stop and the way back on top


def test_turn_is_flown_with_the_momentum_not_at_once() -> None:
    sim = cruising_east()
    x0 = sim.enu[0]
    sim.fly_to((x0, 20.0, 10.0), 0, 0)
    for _ in range(100):  # one second
        before = list(sim.velocity_mps)
        sim.step(0.01)
        change = math.dist(before, sim.velocity_mps)
        assert change <= A_MPS2 * 0.01 + 1e-9
    assert sim.enu[0] > x0 + 2.0  # still drifting east a second later
    assert sim.velocity_mps[0] > 0.0


def test_position_report_carries_the_velocity_north_east_down() -> None:
    sim = cruising_east()
    msg = sim.position_msg()
    assert (msg.vx, msg.vy, msg.vz) == (0, 400, 0)  # cm/s: north, east, down
