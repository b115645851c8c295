"""Issue 21 (bench_flight at speedup 10): positions stamped by the vehicle's clock, and a
short stall of the stream stepped over rather than restarted from the vehicle."""

from __future__ import annotations

import math

from mavlink_bridge.flight import FlightController
from mavlink_bridge.flight.streaming import STREAM_RESTART_S
from tests.mavlink_bridge.bridge_helpers import ORIGIN
from tests.mavlink_bridge.flight.flight_helpers import ScriptedVehicle, feed, fly_to_ready, run
from tests.mavlink_bridge.flight.test_trajectory_stream import T0, TAU, decode, enu, settings
from tests.mavlink_bridge.flight.trajectory_helpers import segments, straight_plan


def _ready() -> tuple[FlightController, ScriptedVehicle]:
    c = FlightController(settings(), ORIGIN, (0.0, 0.0), T0)
    v = ScriptedVehicle()
    fly_to_ready(c, v, T0)
    assert c.state == "ready", c.view()
    return c, v


def _position_at(v: ScriptedVehicle, boot_ms: int):  # type: ignore[no-untyped-def]
    msg = v.position()
    msg.time_boot_ms = boot_ms
    return msg


def test_a_position_handled_late_is_stamped_when_the_vehicle_was_there() -> None:
    c, v = _ready()
    feed(c, v, _position_at(v, 1000), T0 + 10.0)  # the fastest message: the clocks' offset
    feed(c, v, _position_at(v, 1100), T0 + 10.5)  # sent 0.1 s later, handled 0.4 s late
    assert math.isclose(c.flown[-1][0], T0 + 10.1, abs_tol=1e-9)
    feed(c, v, _position_at(v, 1200), T0 + 10.2)  # came faster: the new offset, stamped now
    assert math.isclose(c.flown[-1][0], T0 + 10.2, abs_tol=1e-9)
    feed(c, v, _position_at(v, 1200), T0 + 10.3)  # a clock that does not advance: now
    assert c.flown[-1][0] == T0 + 10.3
    feed(c, v, _position_at(v, 50), T0 + 11.0)  # back (a reboot): now, the offset anew
    assert c.flown[-1][0] == T0 + 11.0
    feed(c, v, _position_at(v, 150), T0 + 11.3)
    assert math.isclose(c.flown[-1][0], T0 + 11.1, abs_tol=1e-9)


def test_a_stall_shorter_than_the_restart_is_stepped_over_not_restarted_from_the_vehicle() -> None:
    assert 1.0 < STREAM_RESTART_S < 3.0  # above a busy machine's stall, below GUID_TIMEOUT
    c, v = _ready()
    points, velocities = straight_plan(6, TAU, 8.0)
    seg = segments(points, velocities, TAU)
    run(c, v, c.decide(1, points[1], T0, seg[0]), T0)
    run(c, v, c.decide(2, points[2], T0, seg[1]), T0)
    now = T0
    last = None
    while now < T0 + 6.0:  # stream (the vehicle stays at q[0]: a restart would go there)
        out = feed(c, v, v.heartbeat(), now) + run(c, v, c.poll(now), now)
        sent = [m for m in out if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"]
        if sent:
            last = decode(sent[-1])
        now += 0.1
    assert last is not None
    before = enu(last.lat_int, last.lon_int)
    feed(c, v, v.heartbeat(), now)
    stall = 1.5  # vehicle s without a setpoint (speedup 1)
    out = run(c, v, c.poll(now + stall), now + stall)
    sent = [decode(m) for m in out if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"]
    assert sent, c.view()
    after = enu(sent[-1].lat_int, sent[-1].lon_int)
    assert after[0] > before[0] + 8.0 * stall * 0.8  # the plan went on east at about 8 m/s
    assert math.dist(after, v.enu[:2]) > 10.0  # not restarted at the vehicle's position
    assert c.state in ("flying", "ready"), c.view()
