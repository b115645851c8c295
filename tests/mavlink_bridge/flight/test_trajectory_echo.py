"""Issue 21: the trajectory stream confirmed by the vehicle's POSITION_TARGET_GLOBAL_INT echo.

Driven sans-IO with the scripted vehicle: it echoes every SET_POSITION_TARGET_GLOBAL_INT
it takes in GUIDED (as ArduCopter streams its current target to a link that asks), or
refuses / never sends the echo; then the stream is confirmed by the vehicle's motion.
"""

from __future__ import annotations

from typing import Any

from mavlink_bridge.codec import Message
from mavlink_bridge.flight import FlightController
from tests.mavlink_bridge.bridge_helpers import ORIGIN
from tests.mavlink_bridge.flight.flight_helpers import ScriptedVehicle, feed, fly_to_ready, of, run
from tests.mavlink_bridge.flight.test_trajectory_stream import T0, TAU, decode, enu, settings
from tests.mavlink_bridge.flight.trajectory_helpers import segments, straight_plan

ECHO_S = 3.0  # the settings' echo_timeout_s (default)


class RefusingVehicle(ScriptedVehicle):
    """Refuses SET_MESSAGE_INTERVAL for message 87 (POSITION_TARGET_GLOBAL_INT)."""

    def _command(self, msg: Message) -> list[Message]:
        if int(msg.command) == 511 and int(msg.param1) == 87:
            return [self.ack(511, 4)]
        return super()._command(msg)


def _ready(v: ScriptedVehicle, flavor_echo: bool) -> FlightController:
    c = FlightController(settings(), ORIGIN, (0.0, 0.0), T0)
    v.echo = flavor_echo
    fly_to_ready(c, v, T0)
    assert c.state == "ready", c.view()
    return c


def _fly(
    c: FlightController, v: ScriptedVehicle, t_from: float, t_to: float, *, track: bool
) -> list[Message]:
    """Poll at the controller's deadlines; with ``track`` the vehicle reports itself at
    each setpoint sent (it follows the stream), else it stays where it is."""
    sent: list[Message] = []
    now, beat = t_from, t_from
    while now < t_to and c.state not in ("failed", "done"):
        out: list[Message] = []
        if now >= beat:
            beat = now + 0.5
            out += feed(c, v, v.heartbeat(), now)
        out += run(c, v, c.poll(now), now)
        sent += out
        setpoints = [m for m in out if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"]
        if setpoints:
            sp = decode(setpoints[-1])
            if track:
                e, n = enu(sp.lat_int, sp.lon_int)
                v.at(e, n, 30.0)
            sent += feed(c, v, v.position(), now)
        deadline = c.deadline()
        now = max(now + 1e-4, min(deadline if deadline is not None else t_to, t_to))
    return sent


def _plan(speed: float) -> Any:
    points, velocities = straight_plan(6, TAU, speed)
    return points, segments(points, velocities, TAU)


def test_echoed_stream_flies_then_a_dropped_stream_fails_dropped_and_holds() -> None:
    v = ScriptedVehicle()
    c = _ready(v, True)
    points, seg = _plan(4.0)
    run(c, v, c.decide(1, points[1], T0, seg[0]), T0)
    _fly(c, v, T0, T0 + TAU, track=False)  # echoes alone confirm (the vehicle is still)
    run(c, v, c.decide(2, points[2], T0 + TAU, seg[1]), T0 + TAU)
    _fly(c, v, T0 + TAU, T0 + 2 * TAU, track=False)
    assert c.state == "flying", c.view()
    assert c.view()["target_confirmation"]["echo"] == "streaming"
    assert c.stream_confirmed_at is not None and c.stream_confirmed_at > T0 + 2 * TAU - 0.5
    # The vehicle stops taking the stream (no echo of any setpoint from now on).
    v.echo = False
    t = T0 + 2 * TAU
    run(c, v, c.decide(3, points[3], t, seg[2]), t)
    out = _fly(c, v, t, t + 2 * ECHO_S + 1.0, track=False)
    assert c.state == "failed", c.view()
    assert c.failure is not None and c.failure["kind"] == "dropped"
    assert "setpoint stream not followed" in (c.reason or "")
    assert "no POSITION_TARGET_GLOBAL_INT echo" in (c.reason or "")
    assert of(out, "COMMAND_LONG", 176)  # left holding (LOITER)
    # Nothing streamed after the failure.
    last = max(i for i, m in enumerate(out) if m.get_type() == "COMMAND_LONG")
    assert not any(m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT" for m in out[last + 1 :])


def test_a_single_lost_echo_window_is_a_grace_not_a_failure() -> None:
    v = ScriptedVehicle()
    c = _ready(v, True)
    points, seg = _plan(4.0)
    run(c, v, c.decide(1, points[1], T0, seg[0]), T0)
    _fly(c, v, T0, T0 + 1.0, track=False)
    v.echo = False
    _fly(c, v, T0 + 1.0, T0 + 1.0 + ECHO_S + 1.0, track=False)  # one window missed
    assert c.state == "flying", c.view()
    v.echo = True
    _fly(c, v, T0 + 5.0, T0 + TAU, track=False)
    run(c, v, c.decide(2, points[2], T0 + TAU, seg[1]), T0 + TAU)
    _fly(c, v, T0 + TAU, T0 + 2 * TAU, track=False)
    assert c.state == "flying", c.view()


def _motion_case(v: ScriptedVehicle, reason_word: str) -> None:
    c = _ready(v, False)
    points, seg = _plan(4.0)
    run(c, v, c.decide(1, points[1], T0, seg[0]), T0)
    _fly(c, v, T0, T0 + TAU, track=True)  # the vehicle follows: confirmed by its motion
    run(c, v, c.decide(2, points[2], T0 + TAU, seg[1]), T0 + TAU)
    _fly(c, v, T0 + TAU, T0 + 2 * TAU, track=True)
    view = c.view()
    assert c.state == "flying", view
    assert view["target_confirmation"]["by"] == "motion"
    assert reason_word in (view["target_confirmation"]["reason"] or "")
    # The vehicle stops where it is while the stream goes on east at 4 m/s.
    out: list[Message] = []
    for n in (3, 4, 5):
        t = T0 + (n - 1) * TAU
        run(c, v, c.decide(n, points[n], t, seg[n - 1]), t)
        out += _fly(c, v, t, t + TAU, track=False)
    assert c.state == "failed", c.view()
    assert c.failure is not None and c.failure["kind"] == "dropped"
    assert "target echoes unavailable" in (c.reason or "")
    assert of(out, "COMMAND_LONG", 176)


def test_never_echoed_stream_is_confirmed_by_motion_then_a_still_vehicle_fails() -> None:
    _motion_case(ScriptedVehicle(), "although asked for")


def test_refused_echo_stream_is_confirmed_by_motion_then_a_still_vehicle_fails() -> None:
    _motion_case(RefusingVehicle(), "refused with MAV_RESULT 4")


def test_px4_stream_needs_no_echo() -> None:
    v = ScriptedVehicle("px4")
    c = _ready(v, False)
    points, seg = _plan(4.0)
    run(c, v, c.decide(1, points[1], T0, seg[0]), T0)
    _fly(c, v, T0, T0 + TAU, track=False)
    run(c, v, c.decide(2, points[2], T0 + TAU, seg[1]), T0 + TAU)
    _fly(c, v, T0 + TAU, T0 + 2 * TAU, track=False)
    assert c.state == "flying", c.view()
