"""Mission encoding and exports: layout, geodesy, speeds, holds, validation."""

from __future__ import annotations

import json
import math
from typing import Any

import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavlink_bridge import (
    BridgeError,
    Origin,
    build_mission,
    mission_items_json,
    to_qgc_plan,
    to_wpl,
)
from mavlink_bridge.errors import BridgeInputError
from tests.mavlink_bridge.bridge_helpers import ORIGIN, plan_result

WAYPOINT, TAKEOFF, LAND, RTL, SPEED = 16, 22, 21, 20, 178


def test_layout_home_takeoff_speed_before_each_later_waypoint() -> None:
    mission = build_mission(plan_result([[0, 0], [30, 40], [30, 0]]), ORIGIN)
    commands = [i.command for i in mission.items]
    assert commands == [WAYPOINT, TAKEOFF, WAYPOINT, SPEED, WAYPOINT, SPEED, WAYPOINT]
    assert [i.seq for i in mission.items] == list(range(7))
    home, takeoff = mission.items[0], mission.items[1]
    assert (home.frame, home.x, home.y, home.z) == (0, 473977420, 85455940, 488.0)
    assert home.current == 1 and all(i.current == 0 for i in mission.items[1:])
    assert (takeoff.frame, takeoff.z) == (6, 30.0)
    waypoints = [i for i in mission.items[2:] if i.command == WAYPOINT]
    assert all(i.frame == 6 and i.z == 30.0 and i.autocontinue == 1 for i in waypoints)
    speeds = [i for i in mission.items if i.command == SPEED]
    assert [s.param1 for s in speeds] == [1.0, 1.0]  # ground speed
    assert [s.param2 for s in speeds] == pytest.approx([50.0 / 2.0, 40.0 / 2.0])
    assert mission.waypoint_seq == (2, 4, 6)
    assert mission.scheduled_s == (0.0, 2.0, 4.0)


def test_waypoints_convert_with_pymap3d_to_the_centimetre() -> None:
    points = [[0.0, 0.0], [123.4, -567.8], [-1000.0, 2500.5]]
    mission = build_mission(plan_result(points), ORIGIN, takeoff=False)
    for (east, north), seq in zip(points, mission.waypoint_seq, strict=True):
        item = mission.items[seq]
        e, n, _ = pymap3d.geodetic2enu(
            item.x / 1e7, item.y / 1e7, 0.0, ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0
        )
        assert math.hypot(e - east, n - north) < 0.02  # 1e-7 degree is ~1.1 cm


def test_coincident_points_become_one_waypoint_with_a_rounded_hold() -> None:
    points = [[0, 0], [10, 0], [10, 0], [10, 0], [20, 0]]
    mission = build_mission(plan_result(points, slot_s=1.3), ORIGIN)
    hover_seq = mission.waypoint_seq[1]
    assert mission.waypoint_seq[1:4] == (hover_seq,) * 3
    assert mission.items[hover_seq].param1 == 3.0  # 2 * 1.3 = 2.6 s -> 3 s
    (hold,) = mission.holds
    assert (hold.first_point, hold.last_point) == (1, 3)
    assert hold.requested_s == pytest.approx(2.6) and hold.error_s == pytest.approx(0.4)
    assert mission.max_hold_error_s == pytest.approx(0.4)
    exact = build_mission(plan_result(points, slot_s=1.3), ORIGIN, whole_second_holds=False)
    assert exact.items[hover_seq].param1 == pytest.approx(2.6) and exact.holds[0].error_s == 0


@pytest.mark.parametrize(("finish", "last"), [("hover", WAYPOINT), ("land", LAND), ("rtl", RTL)])
def test_finish_action(finish: str, last: int) -> None:
    mission = build_mission(plan_result(), ORIGIN, finish=finish)
    assert mission.items[-1].command == last
    if finish == "land":
        assert (mission.items[-1].x, mission.items[-1].y) == (
            mission.items[-2].x,
            mission.items[-2].y,
        )


def test_px4_omits_home_and_takeoff_is_optional() -> None:
    mission = build_mission(plan_result(), ORIGIN, include_home=False, takeoff=False)
    assert mission.items[0].command == WAYPOINT and mission.items[0].frame == 6
    assert mission.items[0].current == 1


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.integers(-300, 300), st.integers(-300, 300)), min_size=2, max_size=12),
    st.floats(0.5, 10.0),
)
def test_flying_at_the_commanded_speeds_meets_the_schedule(
    points: list[tuple[int, int]], slot_s: float
) -> None:
    """Arrival times recomputed from the mission equal n*T/N (holds unrounded)."""
    result = plan_result([[10.0 * e, 10.0 * n] for e, n in points], slot_s=slot_s)
    mission = build_mission(result, ORIGIN, whole_second_holds=False)
    t, speed, position, arrivals = 0.0, None, None, {}
    for item in mission.items[2:]:
        if item.command == SPEED:
            speed = item.param2
        elif item.command == WAYPOINT:
            e, n, _ = pymap3d.geodetic2enu(
                item.x / 1e7, item.y / 1e7, 0.0, ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0
            )
            if position is not None:
                assert speed is not None and speed > 0
                t += math.dist(position, (e, n)) / speed
            arrivals[item.seq] = t
            t += item.param1
            position = (e, n)
    # Positions are rounded to 1e-7 degree (about 1 cm): a few cm at the slowest speed.
    tolerance_s = 0.05 / min(mission.speeds_m_s, default=1.0)
    for n, seq in enumerate(mission.waypoint_seq):
        if n == 0 or mission.waypoint_seq[n - 1] != seq:
            assert arrivals[seq] == pytest.approx(mission.scheduled_s[n], abs=tolerance_s)


@pytest.mark.parametrize(
    ("result", "field"),
    [
        ({"slot_duration_s": 1, "altitude_m": 1}, "breaking_points_m"),
        (plan_result([[0, 0]]), "breaking_points_m"),
        (plan_result([[0, 0], [1]]), r"breaking_points_m\[1\]"),
        (plan_result([[0, 0], [1, "x"]]), r"breaking_points_m\[1\]\[1\]"),
        (plan_result([[0, 0], [1, float("nan")]]), r"breaking_points_m\[1\]\[1\]"),
        (plan_result(slot_s=0), "slot_duration_s"),
        (plan_result(altitude_m=-5), "altitude_m"),
        ({"breaking_points_m": [[0, 0], [1, 1]], "altitude_m": 1}, "slot_duration_s"),
        ([1, 2], "result"),
    ],
)
def test_bad_input_names_the_field(result: Any, field: str) -> None:
    with pytest.raises(BridgeInputError, match=field):
        build_mission(result, ORIGIN)


def test_bad_origin_and_finish_name_the_field() -> None:
    with pytest.raises(BridgeInputError, match=r"origin\.lat_deg"):
        Origin(91.0, 0.0, 0.0)
    with pytest.raises(BridgeError, match="finish"):
        build_mission(plan_result(), ORIGIN, finish="loiter")


def test_items_json_is_valid_json_with_nan_as_null() -> None:
    items = mission_items_json(build_mission(plan_result(), ORIGIN))
    text = json.dumps(items, allow_nan=False)
    assert json.loads(text)[2]["param4"] is None
    assert set(items[0]) == {
        "seq",
        "frame",
        "command",
        "current",
        "autocontinue",
        "param1",
        "param2",
        "param3",
        "param4",
        "x",
        "y",
        "z",
        "mission_type",
    }


def test_qgc_plan_document() -> None:
    mission = build_mission(plan_result(), ORIGIN)
    plan = to_qgc_plan(mission)
    assert (plan["fileType"], plan["version"], plan["mission"]["version"]) == ("Plan", 1, 2)
    body = plan["mission"]
    assert body["plannedHomePosition"] == [ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m]
    assert len(body["items"]) == len(mission.items) - 1  # home is plannedHomePosition
    assert all(i["type"] == "SimpleItem" for i in body["items"])
    assert body["hoverSpeed"] == pytest.approx(25.0) and body["cruiseSpeed"] > 0
    speeds = [i.param2 for i in mission.items if i.command == SPEED]
    assert body["cruiseSpeed"] == max(speeds)  # the top segment speed, not a constant
    waypoint = body["items"][1]
    assert waypoint["frame"] == 3 and waypoint["params"][4] == pytest.approx(47.397742)
    json.dumps(plan, allow_nan=False)


def test_wpl_text() -> None:
    text = to_wpl(build_mission(plan_result(), ORIGIN))
    lines = text.splitlines()
    assert lines[0] == "QGC WPL 110" and text.endswith("\n")
    assert lines[1].split("\t")[:4] == ["0", "1", "0", "16"]
    assert all(len(line.split("\t")) == 12 for line in lines[1:])
