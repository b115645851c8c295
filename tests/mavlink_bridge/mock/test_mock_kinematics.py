"""The mock copter's guided kinematics on its own clock (no sockets): ArduCopter-like momentum."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from mavlink_bridge.mock.vehicle import VehicleSim
from tests.mavlink_bridge.bridge_helpers import ORIGIN

A_MPS2, V_MPS = 2.5, 4.0


def cruising_east() -> VehicleSim:
    """A vehicle in GUIDED at 10 m, cruising east at 4 m/s (50 m into a 100 m leg)."""
    sim = VehicleSim("ardupilot", ORIGIN, acceleration_mps2=A_MPS2)
    sim.armed, sim.mode, sim.enu, sim.guided_speed_mps = True, "GUIDED", [0.0, 0.0, 10.0], V_MPS
    sim.fly_to((100.0, 0.0, 10.0), 0, 0)
    until(sim, lambda s: s.enu[0] >= 50.0)
    assert sim.velocity_mps == pytest.approx([V_MPS, 0.0, 0.0])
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


def test_leg_from_a_standstill_enters_2_m_after_trapezoid_time() -> None:
    sim = VehicleSim("ardupilot", ORIGIN, acceleration_mps2=A_MPS2)
    sim.armed, sim.mode, sim.enu, sim.guided_speed_mps = True, "GUIDED", [0.0, 0.0, 10.0], V_MPS
    sim.fly_to((20.0, 0.0, 10.0), 0, 0)
    # 1.6 s to 4 m/s (3.2 m), cruise to the braking point at 16.8 m, 0.34 s braking to 18 m.
    assert until(sim, within((20.0, 0.0, 10.0), 2.0)) == pytest.approx(5.33, abs=0.03)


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
    # It keeps going east until its 4 m/s are braked away (v^2 / 2a = 3.2 m).
    assert farthest - x0 == pytest.approx(V_MPS**2 / (2 * A_MPS2), abs=0.05)
    assert sim.time_s - t0 > 5.33 + V_MPS / A_MPS2  # the stop and the way back on top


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
