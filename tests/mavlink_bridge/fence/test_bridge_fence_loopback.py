"""The geofence end to end over real MAVLink 2 on loopback: upload, read-back, flight, breach.

The flights put the mock's home at the plan's q[0] (the vehicle stands where
the plan starts), fly the mission at 20x and read the FENCE_STATUS the mock
sends while it flies.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import pytest

from mavlink_bridge import FaultConfig, MockAutopilot, VehicleLink, build_mission, errors
from mavlink_bridge.encoding import MissionItem
from mavlink_bridge.fence.items import build_fence, fence_for_result
from mavlink_bridge.mission.timeline import nav_reached
from tests.mavlink_bridge.bridge_helpers import FAST, ORIGIN, mission_of_size
from tests.mavlink_bridge.fence.fence_helpers import (
    AIRSPACE,
    AROUND,
    OUT_OF_BOUNDARY,
    THROUGH_MAST,
    THROUGH_SCHOOL,
    airspace_result,
    geodetic,
)

Factory = Callable[..., MockAutopilot]
RALLY = [
    MissionItem(0, 0, 5100, 0, 1, 0.0, 0.0, 0.0, 0.0, 473977420, 85455940, 30.0, 2),
    MissionItem(1, 0, 5100, 0, 1, 0.0, 0.0, 0.0, 0.0, 473978420, 85456940, 30.0, 2),
]


@pytest.mark.parametrize("flavor", ["ardupilot", "px4"])
def test_mission_and_fence_upload_verified_and_stored_apart(
    mock_factory: Factory, flavor: str
) -> None:
    mock = mock_factory(flavor=flavor)
    fence = build_fence(AIRSPACE, ORIGIN)
    mission = (
        mission_of_size(12)
        if flavor == "ardupilot"
        else build_mission(airspace_result(AROUND), ORIGIN, include_home=False)
    )
    with VehicleLink(mock.connection, settings=FAST) as link:
        report = link.upload(mission, fence)
        assert report.verified and report.items_sent == len(mission.items)
        assert (report.fence_items_sent, report.fence_verified) == (9, True)
        assert report.fence_opaque_id == mock.fence_server.opaque_id != 0
        assert report.to_dict()["fence_items_sent"] == 9
        assert [i.to_dict() for i in link.download(1)] == [i.to_dict() for i in fence.items]
        assert [i.to_dict() for i in mock.fence()] == [i.to_dict() for i in fence.items]
        assert len(mock.mission()) == len(mission.items)
        assert all(i.mission_type == 0 for i in link.download())
        # Rally points (mission_type 2) are a third store; clearing one type keeps the others.
        rally_report = link.upload_rally(RALLY)
        assert rally_report.verified and len(mock.rally()) == 2
        link.clear(1)
        assert mock.fence() == [] and link.download(1) == []
        assert len(mock.rally()) == 2 and len(mock.mission()) == len(mission.items)


def test_lossy_fence_uploads_verify_or_fail_clearly(mock_factory: Factory) -> None:
    faults = FaultConfig(drop=0.2, duplicate=0.05, reorder=0.05, seed=5)
    mock = mock_factory(faults=faults, rerequest_interval_s=0.25)
    fence = build_fence(AIRSPACE, ORIGIN)
    outcomes = []
    with VehicleLink(mock.connection, settings=FAST) as link:
        for _ in range(4):
            try:
                report = link.upload_fence(fence)
            except errors.BridgeError as exc:
                outcomes.append(type(exc).__name__)
                continue
            assert report.fence_verified
            # A reported success always means the vehicle holds this fence.
            assert [i.to_dict() for i in mock.fence()] == [i.to_dict() for i in fence.items]
            outcomes.append("ok")
    assert outcomes.count("ok") >= 3, outcomes
    assert sum(mock.fault_counts().values()) > 0


def test_upload_fence_alone_and_a_mission_without_fence_leaves_it(mock: MockAutopilot) -> None:
    fence = build_fence(AIRSPACE, ORIGIN)
    with VehicleLink(mock.connection, settings=FAST) as link:
        alone = link.upload_fence(fence)
        assert (alone.items_sent, alone.fence_items_sent, alone.fence_verified) == (9, 9, True)
        report = link.upload(mission_of_size(8))
        assert (report.fence_items_sent, report.fence_verified) == (0, None)
    assert len(mock.fence()) == 9


def test_fence_no_space_over_loopback_is_a_clear_error(mock_factory: Factory) -> None:
    mock = mock_factory(flavor="px4")
    # 70 vertices on a circle: a simple polygon that PX4's 64 fence items cannot hold.
    ring = {
        "boundary_m": [
            [50 * math.cos(2 * math.pi * k / 70), 50 * math.sin(2 * math.pi * k / 70)]
            for k in range(70)
        ]
    }
    with VehicleLink(mock.connection, settings=FAST) as link:
        with pytest.raises(errors.MissionNoSpaceError) as info:
            link.upload(mission_of_size(8), build_fence(ring, ORIGIN))
        assert "PX4 stores 64" in str(info.value) and "70 vertices" in str(info.value)
    assert mock.fence() == [] and mock.mission() == []  # the mission is not sent without it


def fly(
    mock_factory: Factory, points: list[list[float]]
) -> tuple[MockAutopilot, dict[str, object]]:
    """Upload plan + fence to a mock standing at q[0], fly to the end; the fence status seen."""
    result = airspace_result(points)
    mock = mock_factory(speedup=20.0, home=geodetic(points[0]))
    mission = build_mission(result, ORIGIN, finish="hover")
    fence = fence_for_result(result, ORIGIN)
    assert fence is not None
    with VehicleLink(mock.connection, settings=FAST) as link:
        assert link.upload(mission, fence).fence_verified
        link.start()
        status = link.wait_reached(len(mission.items) - 1, timeout_s=30)
        # FENCE_STATUS goes out at 1 Hz and at once on a change: wait for one after the end.
        end = time.monotonic() + 3.0
        while time.monotonic() < end and link.status().fence_breach_count is None:
            time.sleep(0.05)
        seen = link.status()
    assert set(mission.waypoint_seq) <= set(nav_reached(mission.items, status.reached_at_s))
    return mock, {"breached": seen.fence_breached, "count": seen.fence_breach_count}


def test_flown_plan_around_the_zones_never_breaches(mock_factory: Factory) -> None:
    mock, seen = fly(mock_factory, AROUND)
    assert seen == {"breached": False, "count": 0}  # FENCE_STATUS was received, and clean
    status = mock.fence_status()
    assert status["active"] and status["breach_count"] == 0 and status["breaches"] == []


@pytest.mark.parametrize(
    ("points", "where"),
    [(THROUGH_SCHOOL, "school"), (THROUGH_MAST, "mast"), (OUT_OF_BOUNDARY, "boundary")],
)
def test_a_path_crossing_a_zone_is_reported_as_a_breach(
    mock_factory: Factory, points: list[list[float]], where: str
) -> None:
    mock, seen = fly(mock_factory, points)
    assert seen["count"] is not None and int(seen["count"]) >= 1, where  # type: ignore[call-overload]
    breaches = mock.fence_status()["breaches"]
    assert breaches, where
    _, east_m, north_m = breaches[0]  # type: ignore[index]
    # Where the first breach began, in the mock's frame (home = q[0]), back in plan metres.
    east_m += points[0][0]
    north_m += points[0][1]
    if where == "school":
        assert -10.5 <= east_m <= -9.5 and -5 <= north_m <= 12
    elif where == "mast":
        assert 5.5 < ((east_m - 25) ** 2 + (north_m - 10) ** 2) ** 0.5 <= 6.01
    else:
        assert -60.5 <= east_m <= -59.5
