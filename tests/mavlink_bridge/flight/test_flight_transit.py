"""Planned transits in the controller (sans-IO, a scripted vehicle): the hop to q[0] and the way
home as chains of checked targets, and the vehicle's own fence action named in an override."""

from __future__ import annotations

from collections.abc import Sequence

import pymap3d
import pytest

from mavlink_bridge.codec import Message, mavlink
from mavlink_bridge.flight import FlightController, FlightState
from mavlink_bridge.flight.fence import judge_fence, override_reason
from mavlink_bridge.flight.transit import Transit, path_length_m
from tests.mavlink_bridge.bridge_helpers import ORIGIN
from tests.mavlink_bridge.flight.flight_helpers import (
    ScriptedVehicle,
    feed,
    of,
    run,
    settings,
)

Q0 = (-40.0, 0.0)
DETOUR = [(-10.0, 10.0), (-30.0, 10.0)]  # the planner's bends, then q[0]


def planner(start: tuple[float, float], end: tuple[float, float]) -> Sequence[tuple[float, float]]:
    """A fixed detour north of the straight line (the service plans with the airspace)."""
    if end == Q0:
        return [*DETOUR, end]
    return [(end[0] - 10.0, 10.0), end]  # the way home: one bend


def enu(msg: Message) -> tuple[float, float]:
    e, n, _ = pymap3d.geodetic2enu(
        msg.lat_int / 1e7, msg.lon_int / 1e7, 0.0, ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0
    )
    return round(float(e), 1) + 0.0, round(float(n), 1) + 0.0


def targets(sent: list[Message]) -> list[tuple[float, float]]:
    return [enu(m) for m in of(sent, "SET_POSITION_TARGET_GLOBAL_INT")]


def climbed(c: FlightController, v: ScriptedVehicle, now: float) -> list[Message]:
    sent = run(c, v, c.start(now), now)
    sent += feed(c, v, v.heartbeat(), now)
    sent += feed(c, v, v.position(), now)
    sent += feed(c, v, v.heartbeat(), now)
    v.at(0.0, 0.0, c.settings.altitude_m)
    return sent + feed(c, v, v.position(), now)


def test_hop_is_flown_leg_by_leg_each_checked_before_it_is_sent() -> None:
    checked: list[tuple[tuple[float, float], tuple[float, float]]] = []

    def check(a: tuple[float, float], b: tuple[float, float]) -> str | None:
        checked.append((a, b))
        return None

    c = FlightController(settings(), ORIGIN, Q0, 0.0, target_check=check, transit_planner=planner)
    v = ScriptedVehicle()
    sent = climbed(c, v, 0.0)
    assert targets(sent) == [DETOUR[0]]  # only the first leg, not q[0]
    speeds = [m.param2 for m in of(sent, "COMMAND_LONG", 178)]
    assert speeds == [5.0]  # max_speed_mps
    v.at(*DETOUR[0], 30.0)
    sent = feed(c, v, v.position(), 1.0)
    assert targets(sent) == [DETOUR[1]]
    assert c.state is FlightState.PREPARING
    v.at(*DETOUR[1], 30.0)
    assert targets(feed(c, v, v.position(), 2.0)) == [Q0]
    v.at(*Q0, 30.0)
    feed(c, v, v.position(), 3.0)
    assert c.state is FlightState.READY
    assert checked == [((0.0, 0.0), DETOUR[0]), (DETOUR[0], DETOUR[1]), (DETOUR[1], Q0)]
    hop = c.view()["transits"]["hop"]
    assert hop["path_m"] == [[0.0, 0.0], [-10.0, 10.0], [-30.0, 10.0], [-40.0, 0.0]]
    assert hop["legs"] == 3 and hop["leg"] == 3


def test_a_refused_hop_leg_is_never_sent_and_the_flight_fails_naming_it() -> None:
    def check(a: tuple[float, float], b: tuple[float, float]) -> str | None:
        return "enters no-fly zone 'hall'" if b == DETOUR[1] else None

    c = FlightController(settings(), ORIGIN, Q0, 0.0, target_check=check, transit_planner=planner)
    v = ScriptedVehicle()
    climbed(c, v, 0.0)
    v.at(*DETOUR[0], 30.0)
    sent = feed(c, v, v.position(), 1.0)
    assert targets(sent) == []
    assert c.state is FlightState.FAILED
    assert c.reason == "q[0] refused: hop leg 2/3: enters no-fly zone 'hall'"
    assert v.mode == "LOITER"  # held


def test_no_allowed_hop_fails_before_any_target() -> None:
    c = FlightController(settings(), ORIGIN, Q0, 0.0, transit_planner=lambda a, b: None)
    v = ScriptedVehicle()
    sent = climbed(c, v, 0.0)
    assert targets(sent) == [] and c.state is FlightState.FAILED
    assert c.reason is not None and c.reason.startswith("q[0] refused: no allowed path")


def test_without_a_planner_the_hop_is_one_straight_target_and_no_transits_key() -> None:
    c = FlightController(settings(), ORIGIN, Q0, 0.0)
    v = ScriptedVehicle()
    assert targets(climbed(c, v, 0.0)) == [Q0]
    assert "transits" not in c.view() and "transit" not in c.snapshot()


def at_the_end(finish: str = "rtl") -> tuple[FlightController, ScriptedVehicle, list[Message]]:
    """A one-slot flight with a planner, hop flown, slot 1 (= N) reached: what it sent then."""
    c = FlightController(settings(slots=1, finish=finish), ORIGIN, Q0, 0.0, transit_planner=planner)
    v = ScriptedVehicle()
    climbed(c, v, 0.0)
    for point in [*DETOUR, Q0]:
        v.at(*point, 30.0)
        feed(c, v, v.position(), 1.0)
    assert c.state is FlightState.READY
    run(c, v, c.decide(1, (-40.0, 20.0), 2.0), 2.0)
    v.at(-40.0, 20.0, 30.0)
    return c, v, feed(c, v, v.position(), 3.0)


def test_rtl_with_a_planner_flies_the_path_home_then_lands() -> None:
    c, v, sent = at_the_end()
    assert c.state is FlightState.FINISHING and v.mode == "GUIDED"  # not the autopilot's RTL
    assert targets(sent) == [(-10.0, 10.0)]
    v.at(-10.0, 10.0, 30.0)
    sent = feed(c, v, v.position(), 4.0)
    assert targets(sent) == [(0.0, 0.0)]
    assert of(sent, "COMMAND_LONG", 176) == []
    v.at(0.0, 0.0, 30.0)
    sent = feed(c, v, v.position(), 5.0)
    assert [m.param2 for m in of(sent, "COMMAND_LONG", 176)] == [9.0]  # LAND at home
    assert v.mode == "LAND"
    feed(c, v, v.heartbeat(), 5.1)  # the flight's own LAND is no override
    v.armed = False
    feed(c, v, v.heartbeat(), 6.0)
    assert c.state is FlightState.DONE
    path = c.view()["transits"]["home"]["path_m"]
    assert path[1:] == [[-10.0, 10.0], [0.0, 0.0]]  # from where the vehicle was
    assert path[0] == pytest.approx([-40.0, 20.0], abs=0.05)


def test_a_transit_survives_a_snapshot() -> None:
    c, v, _ = at_the_end()
    snap = c.snapshot()
    assert snap["transit"]["kind"] == "home" and snap["transit"]["index"] == 0
    again = FlightController.restore(snap, 4.0, transit_planner=planner)
    feed(again, v, v.heartbeat(), 4.0)
    v.at(-10.0, 10.0, 30.0)
    assert targets(feed(again, v, v.position(), 4.5)) == [(0.0, 0.0)]


def fence_status(breached: int) -> Message:
    return mavlink.MAVLink_fence_status_message(breached, 1, 3, 1234, 2)


def test_a_mode_change_with_a_breach_is_the_vehicles_fence_action() -> None:
    c = FlightController(settings(), ORIGIN, (0.0, 0.0), 0.0)
    v = ScriptedVehicle()
    climbed(c, v, 0.0)
    feed(c, v, v.position(), 1.0)
    assert c.state is FlightState.READY
    feed(c, v, v._wire(fence_status(1)), 2.0)
    feed(c, v, v.text("Polygon fence breached"), 2.0)
    v.mode = "RTL"
    assert feed(c, v, v.heartbeat(), 2.1) == []  # never fought
    assert c.state is FlightState.OVERRIDDEN
    assert c.reason == (
        "mode changed to RTL by the vehicle: fence breached (FENCE_STATUS breach_count 1, "
        'breach_type boundary; "Polygon fence breached")'
    )


def test_override_reason_without_a_breach_is_someone_else() -> None:
    quiet = {"breach_status": 0, "breach_count": 0, "breach_type": 0, "breach_time": 0}
    assert override_reason("LOITER", quiet, ["hello"]) == "mode changed to LOITER by someone else"
    assert override_reason("LOITER", None, []) == "mode changed to LOITER by someone else"


@pytest.mark.parametrize(
    ("params", "enabled", "said"),
    [
        ({"FENCE_ENABLE": 1, "FENCE_TYPE": 7, "FENCE_ACTION": 1}, True, None),
        ({"FENCE_ENABLE": 1, "FENCE_TYPE": 4, "FENCE_ACTION": 4}, True, None),
        ({"FENCE_ENABLE": 0, "FENCE_TYPE": 7, "FENCE_ACTION": 1}, False, "FENCE_ENABLE reads 0"),
        ({"FENCE_ENABLE": 1, "FENCE_TYPE": 3, "FENCE_ACTION": 1}, False, "FENCE_TYPE 3"),
        ({"FENCE_ENABLE": 1, "FENCE_TYPE": 7, "FENCE_ACTION": 0}, False, "report only"),
    ],
)
def test_judge_fence_ardupilot(params: dict[str, float], enabled: bool, said: str | None) -> None:
    report = judge_fence("ardupilot", "enable", params)
    assert report.enabled is enabled
    assert (report.reason is None) if said is None else (said in str(report.reason))


@pytest.mark.parametrize(("action", "enabled"), [(0, False), (1, False), (2, True), (5, True)])
def test_judge_fence_px4(action: int, enabled: bool) -> None:
    report = judge_fence("px4", "enable", {"GF_ACTION": action})
    assert (report.enabled, report.type, report.action) == (enabled, None, action)


def test_transit_plan_ends_at_the_destination_and_measures_its_length() -> None:
    transit = Transit.plan("hop", lambda a, b: [(3.0, 4.0)], (0.0, 0.0), (3.0, 8.0))
    assert transit is not None
    assert transit.waypoints_m == [(3.0, 4.0), (3.0, 8.0)]
    assert path_length_m(transit.start_m, transit.waypoints_m) == pytest.approx(9.0)
    assert transit.label == "hop leg 1/2"
