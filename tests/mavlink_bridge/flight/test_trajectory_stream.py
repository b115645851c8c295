"""Trajectory guidance (issue 21): the type_mask 3072 stream, its checks, braking when late.

The controller is driven sans-IO with a scripted vehicle; the bytes it sends
are decoded by pymavlink's own parser (an independent peer), and every
setpoint is checked here against V_max, A and J with finite differences of
the decoded messages (not with the module's own check).
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as pymav

from mavlink_bridge.codec import Codec, Message
from mavlink_bridge.errors import BridgeInputError
from mavlink_bridge.flight import FlightController
from mavlink_bridge.flight.streaming import OFFBOARD_LEAD_S
from mavlink_bridge.flight.trajectory import (
    Limits,
    Segment,
    Setpoint,
    SetpointStream,
    check_segment,
    check_setpoint,
)
from tests.mavlink_bridge.bridge_helpers import ORIGIN
from tests.mavlink_bridge.flight.flight_helpers import ScriptedVehicle, feed, fly_to_ready, run
from tests.mavlink_bridge.flight.flight_helpers import settings as base_settings
from tests.mavlink_bridge.flight.trajectory_helpers import segments, straight_plan

T0 = 1_800_000_000.0
TAU = 5.0
V, A, J = 10.0, 2.5, 5.0
RATE_HZ = 10.0


def settings(**kw: Any) -> Any:
    base = {
        "slot_duration_s": TAU,
        "slots": 6,
        "max_speed_mps": V,
        "guidance": "trajectory",
        "max_accel_mps2": A,
        "max_jerk_mps3": J,
        "setpoint_rate_hz": RATE_HZ,
        "position_rate_hz": 10.0,
    }
    return base_settings(**{**base, **kw})


def ready(flavor: str = "ardupilot", **kw: Any) -> tuple[FlightController, ScriptedVehicle]:
    c = FlightController(settings(**kw), ORIGIN, (0.0, 0.0), T0)
    v = ScriptedVehicle(flavor)  # it echoes every setpoint it takes (the stream's check)
    fly_to_ready(c, v, T0)
    assert c.state == "ready", c.view()
    return c, v


def decode(msg: Message) -> Any:
    """``msg`` packed by the bridge's codec and parsed back by pymavlink itself."""
    raw = Codec(255, 190).pack(msg)
    parser = pymav.MAVLink(None)
    parsed = parser.parse_buffer(raw)
    assert parsed is not None and len(parsed) == 1
    return parsed[0]


def enu(lat_e7: int, lon_e7: int) -> tuple[float, float]:
    o = ORIGIN
    e, n, _ = pymap3d.geodetic2enu(lat_e7 / 1e7, lon_e7 / 1e7, 0.0, o.lat_deg, o.lon_deg, 0.0)
    return float(e), float(n)


def stream(c: FlightController, v: ScriptedVehicle, t_from: float, t_to: float) -> list[Any]:
    """Poll at the controller's deadlines from ``t_from`` to ``t_to``; the decoded setpoints."""
    out: list[Any] = []
    now, beat = t_from, t_from
    while now < t_to:
        sent = []
        if now >= beat:  # the vehicle's HEARTBEAT at 2 Hz keeps the link
            beat = now + 0.5
            sent += feed(c, v, v.heartbeat(), now)
        sent += run(c, v, c.poll(now), now)
        out += [(now, decode(m)) for m in sent if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"]
        deadline = c.deadline()
        now = max(now + 1e-4, min(deadline if deadline is not None else t_to, t_to))
    return out


def independent_limits(setpoints: list[tuple[float, Any]], speedup: float = 1.0) -> None:
    """V_max, A, J hold between every two decoded setpoints (finite differences, NED)."""
    for (t0, a), (t1, b) in itertools.pairwise(setpoints):
        dt = (t1 - t0) * speedup
        assert math.hypot(b.vx, b.vy) <= V * (1 + 1e-5)
        assert math.hypot(b.afx, b.afy) <= A * (1 + 1e-5)
        assert math.hypot(b.vx - a.vx, b.vy - a.vy) <= A * dt * (1 + 1e-4) + 1e-6
        assert math.hypot(b.afx - a.afx, b.afy - a.afy) <= J * dt * (1 + 1e-4) + 1e-6
        pa, pb = enu(a.lat_int, a.lon_int), enu(b.lat_int, b.lon_int)
        assert math.dist(pa, pb) <= V * dt + 0.02  # lat/lon * 1e7 is ~1 cm


# -- byte layout ----------------------------------------------------------------
@pytest.mark.parametrize("flavor", ["ardupilot", "px4"])
def test_stream_byte_layout_frame_6_type_mask_3072_ned(flavor: str) -> None:
    c, v = ready(flavor)
    points, velocities = straight_plan(6, TAU, 4.0)
    # A run north-east: rotate the east run by 90 degrees to north to tell vx from vy.
    north = [(p[1], p[0]) for p in points]
    north_v = [(w[1], w[0]) for w in velocities]
    seg = segments(north, north_v, TAU)
    sent = run(c, v, c.decide(1, north[1], T0 + 1.0, seg[0]), T0 + 1.0)
    assert not [m for m in sent if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"]
    setpoints = stream(c, v, T0 + 1.0, T0 + 1.0 + 4.0)
    assert setpoints
    for _, m in setpoints:
        assert m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"
        assert m.coordinate_frame == 6 and m.type_mask == 3072
        assert (m.target_system, m.target_component) == (1, 1)
        assert m.alt == pytest.approx(30.0)
        assert m.vz == 0.0 and m.afz == 0.0
        assert m.yaw == 0.0 and m.yaw_rate == 0.0
        assert m.vy == pytest.approx(0.0, abs=1e-6)  # east: nothing
        assert m.afy == pytest.approx(0.0, abs=1e-6)
    if flavor == "px4":
        # Hover setpoints first (HOLD), then OFFBOARD, then the plan.
        modes = [m for m in v.sent if m.get_type() == "COMMAND_LONG" and int(m.command) == 176]
        assert modes and (modes[-1].param2, modes[-1].param3) == (6.0, 0.0)
        lead = [t for t, _ in setpoints if t < T0 + 1.0 + OFFBOARD_LEAD_S]
        assert len(lead) >= 2 * OFFBOARD_LEAD_S  # >= 2 Hz before the switch
    moving = [(t, m) for t, m in setpoints if m.vx > 0.1]
    assert moving, "the stream follows the plan north"
    t, m = moving[-1]
    plan_t = t - (T0 + 1.0)
    sample = Segment.from_json(seg[0], 0.0).sample(plan_t)
    if flavor == "ardupilot":  # on schedule from the start: the stream is the plan
        assert m.vx == pytest.approx(sample.velocity_mps[1], abs=0.02)
        assert m.afx == pytest.approx(sample.acceleration_mps2[1], abs=0.02)
        assert enu(m.lat_int, m.lon_int)[1] == pytest.approx(sample.position_m[1], abs=0.03)
    assert 1 / RATE_HZ * 0.99 <= setpoints[1][0] - setpoints[0][0] <= 1 / RATE_HZ * 1.01
    independent_limits(setpoints)


def test_stream_runs_at_the_rate_in_vehicle_time() -> None:
    c, v = ready(speedup=10.0)
    points, velocities = straight_plan(6, TAU, 4.0)
    seg = segments(points, velocities, TAU)
    run(c, v, c.decide(1, points[1], T0 + 1.0, seg[0]), T0 + 1.0)
    setpoints = stream(c, v, T0 + 1.0, T0 + 1.3)
    gaps = [b - a for (a, _), (b, _) in itertools.pairwise(setpoints)]
    assert gaps and all(abs(g - 0.01) < 1e-6 for g in gaps)  # 10 Hz vehicle = 100 Hz wall


# -- braking on a late decision ---------------------------------------------------
def test_late_decision_brakes_to_a_hover_waiting_then_joins_from_there() -> None:
    c, v = ready()
    points, velocities = straight_plan(6, TAU, 4.0)
    seg = segments(points, velocities, TAU)
    run(c, v, c.decide(1, points[1], T0, seg[0]), T0)
    setpoints = stream(c, v, T0, T0 + TAU)
    run(c, v, c.decide(2, points[2], T0 + TAU, seg[1]), T0 + TAU)
    setpoints += stream(c, v, T0 + TAU, T0 + 2 * TAU)
    cruising = setpoints[-1][1]
    assert cruising.vy == pytest.approx(4.0, abs=0.05)  # east at 4 m/s at the end of slot 2
    # Slot 3 is not decided: the stream brakes.
    late = stream(c, v, T0 + 2 * TAU, T0 + 2 * TAU + 4.0)
    assert c.state == "waiting"
    speeds = [math.hypot(m.vx, m.vy) for _, m in late]
    assert speeds[-1] == 0.0 and max(math.hypot(m.afx, m.afy) for _, m in late) <= A + 1e-6
    assert max(speeds) <= speeds[0] + 0.02  # coasts, then only slows
    assert all(b <= a + 1e-9 for a, b in itertools.pairwise(speeds[6:]))
    independent_limits(setpoints + late)
    hover = enu(late[-1][1].lat_int, late[-1][1].lon_int)
    # 0.75 s of coasting at 4 m/s (the grace before a decision is late), then from 4 m/s
    # at <= 2.5 m/s^2 (jerk 5): 3.2 m at least, and not far past that.
    assert 3.0 + 3.2 <= hover[0] - points[2][0] <= 9.0
    # The late decision's segment is joined from where the vehicle is (the hover).
    t_late = T0 + 2 * TAU + 4.0
    run(c, v, c.decide(3, points[3], t_late, seg[2]), t_late)
    joined = stream(c, v, t_late, T0 + 3 * TAU)
    first = enu(joined[0][1].lat_int, joined[0][1].lon_int)
    assert math.dist(first, hover) < 0.05
    independent_limits(late + joined)
    assert c.state == "flying"


def test_a_setpoint_that_breaks_a_limit_is_never_sent_and_the_flight_holds() -> None:
    c, v = ready()
    points, velocities = straight_plan(6, TAU, 4.0)
    seg = segments(points, velocities, TAU)
    run(c, v, c.decide(1, points[1], T0, seg[0]), T0)
    setpoints = stream(c, v, T0, T0 + 1.0)
    assert c.stream is not None and c.stream.last is not None
    # The check before sending is independent of the generator: with a far tighter J than
    # the generator's (as a generator bug would look), the next setpoint is refused.
    c.plan_limits = Limits(V, A, 0.01)
    after = stream(c, v, T0 + 1.0, T0 + 1.5)
    assert c.state == "failed" and "setpoint refused" in str(c.reason)
    assert "jerk" in str(c.reason)
    assert not after
    modes = [m for m in v.sent if m.get_type() == "COMMAND_LONG" and int(m.command) == 176]
    assert modes[-1].param2 == 5.0  # LOITER
    assert setpoints


def test_a_segment_beyond_the_limits_fails_the_flight_unsent() -> None:
    c, v = ready()
    points, velocities = straight_plan(6, TAU, 4.0)
    seg = segments(points, velocities, TAU)
    fast = dict(seg[0])
    fast["velocity_mps"] = [[x * 3, y] for x, y in seg[0]["velocity_mps"]]
    sent = run(c, v, c.decide(1, points[1], T0, fast), T0)
    assert c.state == "failed" and "speed" in str(c.reason)
    assert not [m for m in sent if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"]
    with pytest.raises(BridgeInputError, match=r"trajectory\.position_m"):
        ready()[0].decide(1, points[1], T0, {"dt_s": 0.1, "position_m": [[0, 0]]})


def test_check_functions_refuse_what_breaks_a_limit() -> None:
    lim = Limits(V, A, J)
    a = Setpoint(0.0, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    assert check_setpoint(a, Setpoint(0.1, (0.0, 0.0), (0.0, 0.0), (0.4, 0.0)), lim) is None
    assert "jerk" in str(check_setpoint(a, Setpoint(0.1, (0.0, 0.0), (0.0, 0.0), (0.6, 0.0)), lim))
    assert "velocity" in str(check_setpoint(a, Setpoint(0.1, (0.0, 0.0), (0.3, 0.0), (0, 0)), lim))
    assert "jumps" in str(check_setpoint(a, Setpoint(0.1, (0.5, 0.0), (0.0, 0.0), (0, 0)), lim))
    assert "speed" in str(check_setpoint(None, Setpoint(0.1, (0, 0), (11.0, 0.0), (0, 0)), lim))
    points, velocities = straight_plan(6, TAU, 4.0)
    seg = Segment.from_json(segments(points, velocities, TAU)[0], 0.0)
    assert check_segment(seg, lim, points[1], TAU) is None
    assert "ends" in str(check_segment(seg, lim, (points[1][0] + 1, 0.0), TAU))
    assert "spans" in str(check_segment(seg, lim, points[1], 2 * TAU))


def test_stream_follows_an_on_schedule_plan_exactly_and_stays_within_limits() -> None:
    lim = Limits(V, A, J)
    points, velocities = straight_plan(6, TAU, 8.0)
    seg = [Segment.from_json(s, n * TAU) for n, s in enumerate(segments(points, velocities, TAU))]
    s = SetpointStream(lim, TAU)
    s.begin(0.0, (0.0, 0.0))
    worst = 0.0
    for k in range(1, int(6 * TAU / 0.1) + 1):
        t = k * 0.1
        n = min(int(t / TAU - 1e-9) + 1, 6)
        if n not in s.segments:
            s.decide(n, points[n], seg[n - 1], t)
        sp, kind = s.step(t)
        assert check_setpoint(s.last, sp, lim) is None
        s.commit(sp)
        assert kind == "segment"
        worst = max(worst, math.dist(sp.position_m, seg[n - 1].sample(t).position_m))
    assert worst < 0.02


def test_snapshot_restore_keeps_the_stream() -> None:
    c, v = ready()
    points, velocities = straight_plan(6, TAU, 4.0)
    seg = segments(points, velocities, TAU)
    run(c, v, c.decide(1, points[1], T0, seg[0]), T0)
    run(c, v, c.decide(2, points[2], T0 + TAU * 0.9, seg[1]), T0 + TAU * 0.9)
    stream(c, v, T0, T0 + 2.0)
    snap = c.snapshot()
    r = FlightController.restore(snap, T0 + 2.5)
    assert r.stream is not None and {1, 2} <= set(r.stream.segments)
    feed(r, v, v.heartbeat(), T0 + 2.5)
    again = stream(r, v, T0 + 2.5, T0 + 3.0)
    assert again and all(m.type_mask == 3072 for _, m in again)
