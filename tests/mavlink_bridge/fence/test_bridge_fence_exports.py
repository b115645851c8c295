"""The geofence in the exports and the CLI; MAVSDK as an independent reader and peer.

The ``.plan`` geoFence is checked against the request itself (coordinates
back to local metres with pymap3d), then loaded by MAVSDK, which must still
import the mission and must read the fence as the items the bridge uploads.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pymap3d
import pytest

from mavlink_bridge import (
    MockAutopilot,
    VehicleLink,
    build_mission,
    fence_for_result,
    to_qgc_plan,
)
from mavlink_bridge.mission.verify import compare_items
from service.cli import main
from tests.mavlink_bridge.bridge_helpers import ORIGIN, from_raw
from tests.mavlink_bridge.fence.fence_helpers import (
    AIRSPACE,
    AROUND,
    THROUGH_SCHOOL,
    airspace_result,
    geodetic,
)

ORIGIN_ARG = f"{ORIGIN.lat_deg},{ORIGIN.lon_deg},{ORIGIN.alt_m}"
Factory = Callable[..., MockAutopilot]


def local_m(lat_lon: list[float]) -> tuple[float, float]:
    east, north, _ = pymap3d.geodetic2enu(
        lat_lon[0], lat_lon[1], 0.0, ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0
    )
    return float(east), float(north)


def check_geofence_matches_the_request(geofence: dict[str, Any]) -> None:
    assert geofence["version"] == 2
    boundary, school = geofence["polygons"]
    assert (boundary["inclusion"], school["inclusion"]) == (True, False)
    assert boundary["version"] == school["version"] == 1
    for section, expected in (
        (boundary, AIRSPACE["boundary_m"]),
        (school, AIRSPACE["no_fly"][0]["polygon_m"]),
    ):
        assert len(section["polygon"]) == len(expected)
        for lat_lon, point in zip(section["polygon"], expected, strict=True):
            assert len(lat_lon) == 2
            assert math.dist(local_m(lat_lon), point) < 0.02  # 1e-7 degree is about 1 cm
    (mast,) = geofence["circles"]
    assert mast["inclusion"] is False and mast["version"] == 1
    assert mast["circle"]["radius"] == AIRSPACE["no_fly"][1]["radius_m"]
    assert math.dist(local_m(mast["circle"]["center"]), AIRSPACE["no_fly"][1]["center_m"]) < 0.02


def test_qgc_plan_geofence_is_the_request() -> None:
    result = airspace_result(AROUND)
    plan = to_qgc_plan(build_mission(result, ORIGIN), fence_for_result(result, ORIGIN))
    check_geofence_matches_the_request(json.loads(json.dumps(plan))["geoFence"])
    empty = to_qgc_plan(build_mission(result, ORIGIN))["geoFence"]
    assert empty == {"circles": [], "polygons": [], "version": 2}


# -- MAVSDK ------------------------------------------------------------------------------------

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.mission_raw.mission_raw import MissionItem as RawItem  # noqa: E402


def test_qgc_plan_with_geofence_imports_in_mavsdk(
    tmp_path: Path, mock: MockAutopilot, mission_raw_for: Callable[[MockAutopilot], Any]
) -> None:
    result = airspace_result(AROUND)
    mission = build_mission(result, ORIGIN, finish="land")
    fence = fence_for_result(result, ORIGIN)
    assert fence is not None
    path = tmp_path / "mission.plan"
    path.write_text(json.dumps(to_qgc_plan(mission, fence)), encoding="utf-8")
    imported = mission_raw_for(mock).import_qgroundcontrol_mission(str(path))
    # The mission still imports, item for item.
    assert compare_items(mission.items, [from_raw(i) for i in imported.mission_items],
                         ignore_seq0=False) == []  # fmt: skip
    # MAVSDK reads the geoFence as the very items the bridge uploads (it marks seq 0 current).
    geofence = [from_raw(i) for i in imported.geofence_items]
    assert [i.to_dict() | {"current": 0} for i in geofence] == [i.to_dict() for i in fence.items]


def test_mavsdk_and_the_bridge_read_each_others_fence(
    mock: MockAutopilot, mission_raw_for: Callable[[MockAutopilot], Any]
) -> None:
    fence = fence_for_result(airspace_result(AROUND), ORIGIN)
    assert fence is not None
    raw = mission_raw_for(mock)
    raw.upload_geofence([RawItem(**i.__dict__) for i in fence.items])
    with VehicleLink(mock.connection) as link:
        by_bridge = link.download(1)
        assert compare_items(fence.items, by_bridge, ignore_seq0=False) == []
        link.clear(1)
        assert link.upload_fence(fence).fence_verified
    by_mavsdk = [from_raw(i) for i in raw.download_geofence()]
    assert compare_items(fence.items, by_mavsdk, ignore_seq0=False) == []


# -- the CLI -----------------------------------------------------------------------------------


@pytest.fixture
def airspace_file(tmp_path: Path) -> Path:
    path = tmp_path / "result.json"
    path.write_text(json.dumps(airspace_result(AROUND)), encoding="utf-8")
    return path


def upload_args(path: Path, mock: MockAutopilot, *extra: str) -> list[str]:
    return ["mission", "upload", str(path), "--connect", mock.connection, "--origin", ORIGIN_ARG,
            *extra]  # fmt: skip


def test_cli_upload_sends_mission_and_fence_and_download_reads_the_fence(
    mock: MockAutopilot, airspace_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(upload_args(airspace_file, mock)) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["verified"] is True and report["items_sent"] == len(mock.mission())
    assert (report["fence_items_sent"], report["fence_verified"]) == (9, True)
    assert report["fence"].startswith("9 fence items: inclusion polygon of 4 vertices")
    assert main(["mission", "download", "--connect", mock.connection, "--type", "fence"]) == 0
    items = json.loads(capsys.readouterr().out)
    assert [i["command"] for i in items] == [5001] * 4 + [5002] * 4 + [5004]
    assert {i["mission_type"] for i in items} == {1}
    assert items == [i.to_dict() for i in mock.fence()]
    assert main(["mission", "download", "--connect", mock.connection, "--type", "rally"]) == 0
    assert json.loads(capsys.readouterr().out) == []


def test_cli_upload_no_fence_leaves_the_fence_alone(
    mock: MockAutopilot, airspace_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(upload_args(airspace_file, mock, "--no-fence")) == 0
    report = json.loads(capsys.readouterr().out)
    assert (report["fence_items_sent"], report["fence_verified"], report["fence"]) == (
        0,
        None,
        None,
    )
    assert mock.fence() == [] and mock.mission() != []


def test_cli_export_plan_has_the_geofence_and_wpl_says_it_has_none(
    airspace_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plan = tmp_path / "m.plan"
    args = ["mission", "export", str(airspace_file), "--origin", ORIGIN_ARG]
    assert main([*args, "--format", "qgc-plan", "-o", str(plan)]) == 0
    check_geofence_matches_the_request(json.loads(plan.read_text(encoding="utf-8"))["geoFence"])
    assert capsys.readouterr().err == ""
    wpl = tmp_path / "m.waypoints"
    assert main([*args, "--format", "wpl", "-o", str(wpl)]) == 0
    err = capsys.readouterr().err
    assert "WPL format has no geofence" in err and "9 fence items" in err
    assert wpl.read_text(encoding="utf-8").startswith("QGC WPL 110")


def test_cli_bad_airspace_is_exit_2_naming_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = airspace_result(AROUND)
    bad["airspace"] = {"no_fly": [AIRSPACE["no_fly"][0], {"name": "m", "center_m": [0, 0],
                                                          "radius_m": 0}]}  # fmt: skip
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(bad), encoding="utf-8")
    code = main(["mission", "export", str(path), "--origin", ORIGIN_ARG, "--format", "qgc-plan",
                 "-o", str(tmp_path / "x.plan")])  # fmt: skip
    assert code == 2
    assert "airspace.no_fly[1].radius_m" in capsys.readouterr().err


def test_mock_autopilot_fence_capacity_option(
    mock_factory: Callable[..., MockAutopilot], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["mock-autopilot", "--listen", "tcp:127.0.0.1:0", "--fence-capacity", "-1"]) == 2
    assert "--fence-capacity: must be >= 0" in capsys.readouterr().err
    small = mock_factory(fence_capacity=4)
    fence = fence_for_result(airspace_result(AROUND), ORIGIN)
    assert fence is not None
    with VehicleLink(small.connection) as link, pytest.raises(Exception, match="PX4 stores 64"):
        link.upload_fence(fence)


@pytest.mark.parametrize(("points", "breaches"), [(AROUND, False), (THROUGH_SCHOOL, True)])
def test_cli_fly_reports_the_fence_status(
    mock_factory: Callable[..., MockAutopilot],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    points: list[list[float]],
    breaches: bool,
) -> None:
    # The vehicle stands at q[0]; slow enough (5x) that a 1 Hz FENCE_STATUS reaches the fly link.
    mock = mock_factory(speedup=5.0, home=geodetic(points[0]))
    path = tmp_path / "result.json"
    path.write_text(json.dumps(airspace_result(points)), encoding="utf-8")
    assert main(upload_args(path, mock)) == 0
    capsys.readouterr()
    assert main(["mission", "fly", "--connect", mock.connection, "--max-time-s", "60"]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert summary["last_item"] in summary["reached_items"]
    assert summary["fence_breach_count"] is not None  # FENCE_STATUS was heard
    assert (summary["fence_breach_count"] >= 1) is breaches
    assert ("geofence:" in captured.err) is breaches
