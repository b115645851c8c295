"""The commanded speed makes up for acceleration and for the velocity the vehicle already has."""

from __future__ import annotations

import pytest

from mavlink_bridge.flight import FlightController, required_speed_mps
from tests.mavlink_bridge.bridge_helpers import ORIGIN
from tests.mavlink_bridge.flight.flight_helpers import ScriptedVehicle, feed, fly_to_ready, settings

T0 = 1_800_000_000.0
A = 2.5


def leg_time_s(d: float, u: float, v: float) -> float:
    """Time to fly ``d`` starting at ``u`` towards the target, cruising at v, to a stop."""
    if v >= u:
        return (v - u) / A + (d - (2 * v * v - u * u) / (2 * A)) / v + v / A
    return (u - v) / A + (d - u * u / (2 * A)) / v + v / A


def test_speed_from_a_standstill_is_the_root_of_d_over_v_plus_v_over_a() -> None:
    v = required_speed_mps(30.0, 10.0, A, 8.0, along_mps=0.0, across_mps=0.0)
    assert v == required_speed_mps(30.0, 10.0, A, 8.0)
    assert 30.0 / v + v / A == pytest.approx(10.0)


def test_speed_moving_away_from_the_target_is_higher_and_on_time() -> None:
    still = required_speed_mps(20.0, 10.0, A, 8.0)
    away = required_speed_mps(20.0, 10.0, A, 8.0, along_mps=-3.0)
    assert away > still
    assert leg_time_s(20.0, -3.0, away) == pytest.approx(10.0)


def test_speed_moving_towards_the_target_is_lower_and_on_time() -> None:
    still = required_speed_mps(20.0, 10.0, A, 8.0)
    towards = required_speed_mps(20.0, 10.0, A, 8.0, along_mps=2.0)
    assert towards < still
    assert leg_time_s(20.0, 2.0, towards) == pytest.approx(10.0)


def test_speed_faster_than_needed_already_slows_down_on_the_way() -> None:
    v = required_speed_mps(10.0, 10.0, A, 8.0, along_mps=4.0)
    assert v < 4.0
    assert leg_time_s(10.0, 4.0, v) == pytest.approx(10.0)


def test_sideways_speed_costs_time_so_the_speed_rises() -> None:
    assert required_speed_mps(20.0, 10.0, A, 8.0, across_mps=3.0) > required_speed_mps(
        20.0, 10.0, A, 8.0
    )


def test_speed_out_of_reach_is_the_fastest_allowed() -> None:
    assert required_speed_mps(19.0, 5.0, A, 4.0, along_mps=-4.0) == 4.0


def test_controller_uses_the_velocity_reported_in_global_position_int() -> None:
    c = FlightController(settings(), ORIGIN, (0.0, 0.0), T0)
    v = ScriptedVehicle()
    fly_to_ready(c, v, T0)
    still = c.decide(1, (20.0, 0.0), T0)[0].param2
    c2 = FlightController(settings(), ORIGIN, (0.0, 0.0), T0)
    v2 = ScriptedVehicle()
    fly_to_ready(c2, v2, T0)
    v2.velocity_enu = (-3.0, 0.0, 0.0)  # flying west, away from the target in the east
    feed(c2, v2, v2.position(), T0)
    away = c2.decide(1, (20.0, 0.0), T0)[0].param2
    assert away == pytest.approx(required_speed_mps(20.0, 10.0, A, 5.0, along_mps=-3.0), rel=1e-6)
    assert away > still
