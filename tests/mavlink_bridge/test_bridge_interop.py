"""Interop with implementations nobody here wrote: MAVSDK (C++ core) and pymavlink's mavwp."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavwp

from mavlink_bridge import (
    MockAutopilot,
    build_mission,
    download_mission,
    to_qgc_plan,
    to_wpl,
    upload_mission,
)
from mavlink_bridge.encoding import MissionItem
from mavlink_bridge.mission.verify import compare_items
from tests.mavlink_bridge.bridge_helpers import ORIGIN, from_raw, mission_of_size, plan_result

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.mission_raw.mission_raw import MissionItem as RawItem  # noqa: E402

Factory = Callable[..., MockAutopilot]


def to_raw(item: MissionItem) -> Any:
    return RawItem(**item.__dict__)



@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_mavsdk_uploads_and_downloads_back(
    mock_factory: Factory, mission_raw_for: Callable[[MockAutopilot], Any], flavor: str
) -> None:
    mock = mock_factory(flavor=flavor)
    mission = build_mission(plan_result(), ORIGIN, include_home=flavor == "ardupilot")
    raw = mission_raw_for(mock)
    raw.upload_mission([to_raw(i) for i in mission.items])
    back = [from_raw(i) for i in raw.download_mission()]
    if flavor == "px4":
        assert [i.to_dict() for i in back] == [i.to_dict() for i in mission.items]  # unchanged
    else:
        # ArduPilot's documented rewrites only (home at seq 0, frames, NaN -> 0).
        assert compare_items(mission.items, back, ignore_seq0=True) == []
        assert back[0].x == round(ORIGIN.lat_deg * 1e7)


def test_bridge_uploads_and_mavsdk_downloads_the_same_items(
    mock: MockAutopilot, mission_raw_for: Callable[[MockAutopilot], Any]
) -> None:
    mission = mission_of_size(20)
    assert upload_mission(mock.connection, mission).verified
    raw = mission_raw_for(mock)
    by_mavsdk = [from_raw(i) for i in raw.download_mission()]
    by_bridge = download_mission(mock.connection)
    assert [i.to_dict() for i in by_mavsdk] == [i.to_dict() for i in by_bridge]
    assert compare_items(mission.items, by_mavsdk, ignore_seq0=True) == []


def test_qgc_plan_imports_in_mavsdk(
    tmp_path: Path, mock: MockAutopilot, mission_raw_for: Callable[[MockAutopilot], Any]
) -> None:
    mission = build_mission(plan_result(), ORIGIN, finish="land")
    path = tmp_path / "mission.plan"
    path.write_text(json.dumps(to_qgc_plan(mission)), encoding="utf-8")
    imported = mission_raw_for(mock).import_qgroundcontrol_mission(str(path))
    items = [from_raw(i) for i in imported.mission_items]
    # MAVSDK puts plannedHomePosition at seq 0 for ArduPilot, as our home item.
    assert compare_items(mission.items, items, ignore_seq0=False) == []


def test_wpl_loads_in_mavwp(tmp_path: Path) -> None:
    mission = build_mission(plan_result(), ORIGIN, finish="rtl")
    path = tmp_path / "mission.waypoints"
    path.write_text(to_wpl(mission), encoding="utf-8")
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(path)) == len(mission.items)
    for item in mission.items:
        wp = loader.wp(item.seq)
        assert (wp.seq, wp.command, wp.autocontinue) == (item.seq, item.command, item.autocontinue)
        if item.command in (16, 21, 22):
            assert wp.frame in (0, 3)
            assert wp.x == pytest.approx(item.x / 1e7, abs=1e-8)
            assert wp.y == pytest.approx(item.y / 1e7, abs=1e-8)
            assert wp.z == pytest.approx(item.z, abs=1e-6)
        for name in ("param1", "param2", "param3", "param4"):
            mine, theirs = getattr(item, name), getattr(wp, name)
            assert (math.isnan(mine) and math.isnan(theirs)) or mine == pytest.approx(theirs)
