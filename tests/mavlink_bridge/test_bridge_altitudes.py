"""Issue 12: missions with per-point altitudes; without them the encoding is byte for byte."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import pytest

from mavlink_bridge import Origin, build_mission, mission_items_json, to_qgc_plan, to_wpl
from mavlink_bridge.encoding import (
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
)
from mavlink_bridge.errors import BridgeInputError

BASELINE = Path(__file__).parent / "data" / "encoding_before_issue12.json"
ORIGIN = Origin(47.397742, 8.545594, 488.0)


@pytest.mark.parametrize("case", sorted(json.loads(BASELINE.read_text())))
def test_plans_without_altitudes_encode_byte_for_byte_as_before(case: str) -> None:
    stored = json.loads(BASELINE.read_text())[case]
    mission = build_mission(stored["result"], ORIGIN, **stored["kwargs"])
    assert json.dumps(mission_items_json(mission)) == json.dumps(stored["items"])
    qgc, before = to_qgc_plan(mission), copy.deepcopy(stored["qgc"])
    # Issue 13 changed one field on purpose: cruiseSpeed is the plan's top segment speed
    # (it was a constant 15 m/s); everything else is as before.
    assert qgc["mission"].pop("cruiseSpeed") == max(mission.speeds_m_s)
    before["mission"].pop("cruiseSpeed")
    assert json.dumps(qgc, sort_keys=True) == json.dumps(before, sort_keys=True)
    assert to_wpl(mission) == stored["wpl"]
    assert mission.altitudes_m == ()


def _result() -> dict[str, Any]:
    return {
        "breaking_points_m": [[0.0, 0.0], [12.0, 5.0], [12.0, 5.0], [20.0, 5.0]],
        "slot_duration_s": 2.0,
        "altitude_m": 30.0,
        "altitudes_m": [30.0, 36.0, 40.0, 40.0],
    }


def test_waypoints_fly_each_points_altitude_at_3d_speeds() -> None:
    mission = build_mission(_result(), ORIGIN)
    waypoints = [i for i in mission.items[1:] if i.command == MAV_CMD_NAV_WAYPOINT]
    assert [w.z for w in waypoints] == [30.0, 36.0, 40.0, 40.0]
    assert all(w.frame == MAV_FRAME_GLOBAL_RELATIVE_ALT_INT for w in waypoints)
    # q[1] and q[2] coincide horizontally but not in height: two waypoints, no hold.
    assert mission.holds == ()
    speeds = [i.param2 for i in mission.items if i.command == MAV_CMD_DO_CHANGE_SPEED]
    assert speeds == pytest.approx(
        [math.sqrt(13.0**2 + 6.0**2) / 2.0, 4.0 / 2.0, 8.0 / 2.0], rel=1e-12
    )
    takeoff = [i for i in mission.items if i.command == MAV_CMD_NAV_TAKEOFF]
    assert takeoff[0].z == 30.0
    assert mission.altitudes_m == (30.0, 36.0, 40.0, 40.0)


def test_exports_carry_the_per_point_altitudes() -> None:
    mission = build_mission(_result(), ORIGIN)
    plan = to_qgc_plan(mission)
    waypoints = [
        item for item in plan["mission"]["items"] if item["command"] == MAV_CMD_NAV_WAYPOINT
    ]
    assert [w["params"][6] for w in waypoints] == [30.0, 36.0, 40.0, 40.0]
    lines = [line.split("\t") for line in to_wpl(mission).splitlines()[1:]]
    wpl_waypoints = [row for row in lines if int(row[3]) == MAV_CMD_NAV_WAYPOINT][1:]  # not home
    assert [float(row[10]) for row in wpl_waypoints] == [30.0, 36.0, 40.0, 40.0]


def test_coincident_points_at_one_altitude_still_merge_into_a_hold() -> None:
    result = _result()
    result["altitudes_m"] = [30.0, 36.0, 36.0, 40.0]
    mission = build_mission(result, ORIGIN)
    assert len(mission.holds) == 1 and mission.holds[0].requested_s == 2.0


@pytest.mark.parametrize(
    ("altitudes", "field"),
    [
        ([30.0, 36.0], "altitudes_m"),
        ([30.0, 36.0, -1.0, 40.0], "altitudes_m[2]"),
        ([30.0, "high", 40.0, 40.0], "altitudes_m[1]"),
        ([30.0, float("nan"), 40.0, 40.0], "altitudes_m[1]"),
    ],
)
def test_bad_altitudes_name_the_field(altitudes: list[Any], field: str) -> None:
    result = _result()
    result["altitudes_m"] = altitudes
    with pytest.raises(BridgeInputError) as err:
        build_mission(result, ORIGIN)
    assert err.value.field == field
