"""Trajectory guidance over real loopback MAVLink against the mock autopilot (both flavours)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import pytest

from mavlink_bridge import MockAutopilot, VehicleLink
from mavlink_bridge.flight import FlightSettings, GuidedFlight
from tests.mavlink_bridge.bridge_helpers import FAST, ORIGIN
from tests.mavlink_bridge.flight.trajectory_helpers import segments, straight_plan

Factory = Callable[..., MockAutopilot]
TAU, SLOTS, SPEEDUP = 5.0, 4, 5.0


@pytest.mark.parametrize("flavor", ["ardupilot", "px4"])
def test_trajectory_flight_streams_3072_and_reaches_every_point(
    mock_factory: Factory, flavor: str
) -> None:
    points, velocities = straight_plan(SLOTS, TAU, 3.0)
    segs = segments(points, velocities, TAU)
    mock = mock_factory(home=ORIGIN, flavor=flavor, speedup=SPEEDUP)
    link = VehicleLink(mock.connection, settings=FAST)
    settings = FlightSettings(
        altitude_m=10.0,
        max_speed_mps=5.0,
        slot_duration_s=TAU,
        slots=SLOTS,
        speedup=SPEEDUP,
        position_rate_hz=10.0,
        link_timeout_s=2.0,
        guidance="trajectory",
        max_accel_mps2=2.5,
        max_jerk_mps3=5.0,
    )
    events: list[dict[str, Any]] = []
    flight = GuidedFlight(link, settings, ORIGIN, points[0], on_event=events.append)
    try:
        flight.start()
        flight.wait_accepted(10.0)
        flight.wait_ready(20.0)
        time.sleep(1.5)  # PX4: OFFBOARD is asked after 1 s of stream
        t1 = time.time()
        for n in range(1, SLOTS + 1):
            time.sleep(max(t1 + (n - 1) * TAU / SPEEDUP - time.time(), 0.0))
            flight.decide(n, points[n], segs[n - 1])
        view = flight.wait_state({"done"}, 15.0)
        assert [t["slot"] for t in view["targets"]] == [1, 2, 3, 4]
        assert all(t["reached_at"] is not None for t in view["targets"]), view["targets"]
        assert view["guidance"] == "trajectory" and view["setpoints_sent"] > 50
        received = [t for t in mock.targets_received() if t["kind"] != "DO_REPOSITION"]
        streamed = [t for t in received if t["type_mask"] == 3072]
        assert len(streamed) >= 50
        assert all(t["frame"] == 6 for t in streamed)
        mode = "OFFBOARD" if flavor == "px4" else "GUIDED"
        assert sum(t["accepted"] for t in streamed) >= 40
        assert all(t["mode"] == mode for t in streamed if t["accepted"])
        if flavor == "px4":
            # The stream ran (ignored in Hold) before OFFBOARD took it.
            first_accepted = next(i for i, t in enumerate(streamed) if t["accepted"])
            assert first_accepted >= 2
        flown = flight.flown()
        assert len(flown) > 20
        last = flown[-1]
        assert math.dist(last[1:3], points[-1]) < 3.0
    finally:
        flight.close()
        link.close()
