"""The geofence: airspace -> fence items, the fence transfer on a fake clock, the mock's check.

Protocol cases cross real MAVLink 2 bytes one byte at a time
(:func:`tests.mavlink_bridge.bridge_helpers.wire`), and every message of every transfer is
recorded so the tests can check that each one carries ``mission_type`` 1.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import pymap3d
import pytest
import shapely

from mavlink_bridge import errors
from mavlink_bridge.codec import Codec, Message, mission_ack
from mavlink_bridge.encoding import MissionItem
from mavlink_bridge.fence.items import (
    MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
    MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
    build_fence,
    fence_for_result,
)
from mavlink_bridge.mission.protocol import (
    MissionClient,
    MissionServer,
    ServerConfig,
    TransferSettings,
)
from mavlink_bridge.mission.verify import compare_items
from mavlink_bridge.mock.geofence import FenceMonitor
from tests.mavlink_bridge.bridge_helpers import ORIGIN, FakeClock, mission_of_size, wire
from tests.mavlink_bridge.fence.fence_helpers import AIRSPACE, AROUND

FENCE_SETTINGS = TransferSettings(mission_type=1)

# -- encoding ------------------------------------------------------------------------------


def enu_of(item: MissionItem) -> tuple[float, float]:
    east, north, _ = pymap3d.geodetic2enu(
        item.x / 1e7, item.y / 1e7, 0.0, ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0
    )
    return float(east), float(north)


def test_fence_items_follow_the_request() -> None:
    fence = build_fence(AIRSPACE, ORIGIN)
    commands = [i.command for i in fence.items]
    assert commands == [MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION] * 4 + [
        MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
    ] * 4 + [MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION]
    assert [i.seq for i in fence.items] == list(range(9))
    assert {(i.frame, i.mission_type, i.current, i.autocontinue) for i in fence.items} == {
        (0, 1, 0, 0)
    }
    assert [i.param1 for i in fence.items] == [4.0] * 8 + [6.0]
    assert {(i.param2, i.param3, i.param4, i.z) for i in fence.items} == {(0.0, 0.0, 0.0, 0.0)}
    expected = [*AIRSPACE["boundary_m"], *AIRSPACE["no_fly"][0]["polygon_m"]]
    expected.append(AIRSPACE["no_fly"][1]["center_m"])
    for item, point in zip(fence.items, expected, strict=True):
        # 1e-7 degree of latitude is 1.1 cm.
        assert math.dist(enu_of(item), point) < 0.02
    assert [p.name for p in fence.polygons] == ["boundary", "school"]
    assert [p.inclusion for p in fence.polygons] == [True, False]
    assert [(c.name, c.radius_m, c.inclusion) for c in fence.circles] == [("mast", 6.0, False)]
    assert fence.margin_m == 2.0
    assert fence.summary() == (
        "9 fence items: inclusion polygon of 4 vertices, exclusion polygon of 4 vertices, 1 circle"
    )


def test_a_closing_vertex_is_dropped_and_nothing_else_changes() -> None:
    closed = {"boundary_m": [*AIRSPACE["boundary_m"], AIRSPACE["boundary_m"][0]]}
    fence = build_fence(closed, ORIGIN)
    assert len(fence.items) == 4 and fence.items[0].param1 == 4.0
    assert fence.polygons[0].vertices_m == tuple(
        tuple(map(float, v)) for v in AIRSPACE["boundary_m"]
    )


def test_result_without_airspace_has_no_fence() -> None:
    assert fence_for_result({"breaking_points_m": [[0, 0], [1, 1]]}, ORIGIN) is None
    assert fence_for_result({"airspace": {"no_fly": []}}, ORIGIN) is None
    fence = fence_for_result({"airspace": AIRSPACE}, ORIGIN)
    assert fence is not None and len(fence.items) == 9


@pytest.mark.parametrize(
    ("airspace", "field"),
    [
        ({"no_fly": [AIRSPACE["no_fly"][0], {"name": "m", "center_m": [0, 0], "radius_m": 0}]},
         "airspace.no_fly[1].radius_m"),
        ({"no_fly": [{"name": "m", "center_m": [0, 0], "radius_m": -3}]},
         "airspace.no_fly[0].radius_m"),
        ({"boundary_m": [[0, 0], [10, 0], [0, 10], [10, 10]]}, "airspace.boundary_m"),
        ({"boundary_m": [[0, 0], [10, 0], [0, 0]]}, "airspace.boundary_m"),
        ({"boundary_m": [[0, 0], [10, 0], [20, 0]]}, "airspace.boundary_m"),
        ({"boundary_m": [[0, 0], [10, 0], [0, "x"]]}, "airspace.boundary_m[2][1]"),
        ({"no_fly": [{"name": "z", "polygon_m": [[0, 0], [1, 0]]}]},
         "airspace.no_fly[0].polygon_m"),
        ({"no_fly": [{"name": "z"}]}, "airspace.no_fly[0]"),
        ({"no_fly": [{"name": "", "center_m": [0, 0], "radius_m": 1}]}, "airspace.no_fly[0].name"),
        ({"margin_m": -1}, "airspace.margin_m"),
        ({"no_fly": {"name": "z"}}, "airspace.no_fly"),
    ],
)  # fmt: skip
def test_bad_airspace_names_the_field(airspace: dict[str, object], field: str) -> None:
    with pytest.raises(errors.BridgeInputError) as info:
        build_fence(airspace, ORIGIN)
    assert info.value.field == field


# -- the fence transfer, sans-IO --------------------------------------------------------------


class Recorder:
    """A fence (or mission) server behind bytes; records every message both ways."""

    def __init__(self, server: MissionServer) -> None:
        self.server = server
        self.seen: list[Message] = []

    def send(self, msgs: list[Message], now: float) -> list[Message]:
        out: list[Message] = []
        for msg in wire(msgs, Codec(255, 190), Codec(1, 1)):
            self.seen.append(msg)
            out += [m for _, m in self.server.receive(msg, now, "link")]
        return self._back(out)

    def poll(self, now: float) -> list[Message]:
        return self._back([m for _, m in self.server.poll(now)])

    def _back(self, msgs: list[Message]) -> list[Message]:
        received = wire(msgs, Codec(1, 1), Codec(255, 190))
        self.seen += received
        return received


def fence_server(flavor: str = "ardupilot", **overrides: object) -> MissionServer:
    home = MissionItem(0, 0, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, 473977420, 85455940, 488.0)
    return MissionServer(ServerConfig.fence_for_flavor(flavor, **overrides), lambda: home)


def run(client: MissionClient, vehicle: Recorder, first: list[Message], clock: FakeClock) -> None:
    pending = vehicle.send(first, clock())
    for _ in range(2000):
        if client.done:
            return
        out: list[Message] = []
        for msg in pending:
            out += client.receive(msg, clock())
        out += client.poll(clock())
        pending = vehicle.send(out, clock()) + vehicle.poll(clock.advance(0.05))
    raise AssertionError("transfer did not finish")


def mission_protocol_messages(seen: list[Message]) -> list[Message]:
    return [m for m in seen if m.get_type().startswith("MISSION_")]


@pytest.mark.parametrize("flavor", ["ardupilot", "px4"])
def test_fence_upload_and_readback_carry_mission_type_1(clock: FakeClock, flavor: str) -> None:
    fence = build_fence(AIRSPACE, ORIGIN)
    vehicle = Recorder(fence_server(flavor))
    up = MissionClient(settings=FENCE_SETTINGS)
    run(up, vehicle, up.upload(fence.items, clock()), clock)
    assert up.result is not None, up.error
    down = MissionClient(settings=FENCE_SETTINGS)
    run(down, vehicle, down.download(clock()), clock)
    assert down.result is not None, down.error
    assert compare_items(fence.items, down.result.items, ignore_seq0=False) == []
    # ArduPilot reports fence items unchanged (frame 0, mission_type 1): field for field.
    assert [i.to_dict() for i in down.result.items] == [i.to_dict() for i in fence.items]
    kinds = [m.get_type() for m in mission_protocol_messages(vehicle.seen)]
    asked = [
        m.get_type() for m in vehicle.seen if m.get_srcSystem() == 1 and "REQUEST" in m.get_type()
    ]
    request = "MISSION_REQUEST_INT" if flavor == "px4" else "MISSION_REQUEST"
    assert asked == [request] * 9  # the vehicle asks for each fence item as for a mission
    for kind in ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ACK", "MISSION_REQUEST_LIST"):
        assert kind in kinds
    assert {m.mission_type for m in mission_protocol_messages(vehicle.seen)} == {1}


def test_fence_server_ignores_the_mission_and_vice_versa(clock: FakeClock) -> None:
    fence_vehicle = Recorder(fence_server())
    mission = MissionClient()
    assert fence_vehicle.send(mission.upload(mission_of_size(6).items, clock()), clock()) == []
    assert fence_vehicle.server.upload is None and fence_vehicle.server.items == []
    home = fence_vehicle.server.home
    mission_vehicle = Recorder(MissionServer(ServerConfig.for_flavor("ardupilot"), home))
    client = MissionClient(settings=FENCE_SETTINGS)
    first = client.upload(build_fence(AIRSPACE, ORIGIN).items, clock())
    assert mission_vehicle.send(first, clock()) == []
    assert mission_vehicle.server.upload is None


@pytest.mark.parametrize(("flavor", "capacity"), [("ardupilot", 8), ("px4", 64)])
def test_fence_no_space_names_the_vertex_limits(
    clock: FakeClock, flavor: str, capacity: int
) -> None:
    big = {"boundary_m": [[math.cos(a) * 50, math.sin(a) * 50] for a in
                          (2 * math.pi * k / 70 for k in range(70))]}  # fmt: skip
    airspace = big if capacity == 64 else AIRSPACE
    vehicle = Recorder(fence_server(flavor, capacity=capacity))
    client = MissionClient(settings=FENCE_SETTINGS)
    run(client, vehicle, client.upload(build_fence(airspace, ORIGIN).items, clock()), clock)
    assert isinstance(client.error, errors.MissionNoSpaceError)
    text = str(client.error)
    assert "255 vertices per polygon" in text and "PX4 stores 64" in text
    assert ("inclusion polygon of 70 vertices" if capacity == 64 else "9 fence items") in text
    assert vehicle.server.items == []


def test_more_than_255_vertices_is_refused_with_the_limit(clock: FakeClock) -> None:
    ring = [
        [math.cos(a) * 50, math.sin(a) * 50] for a in (2 * math.pi * k / 300 for k in range(300))
    ]
    vehicle = Recorder(fence_server(capacity=1000))
    client = MissionClient(settings=FENCE_SETTINGS)
    run(
        client,
        vehicle,
        client.upload(build_fence({"boundary_m": ring}, ORIGIN).items, clock()),
        clock,
    )
    assert isinstance(client.error, errors.MissionInvalidParam1Error)
    assert "at most 255 vertices" in str(client.error)


def test_a_polygon_whose_items_disagree_with_its_count_is_refused(clock: FakeClock) -> None:
    items = list(build_fence(AIRSPACE, ORIGIN).items)
    del items[3]  # the boundary announces 4 vertices, only 3 are sent
    items = [dataclasses.replace(item, seq=i) for i, item in enumerate(items)]
    vehicle = Recorder(fence_server())
    client = MissionClient(settings=FENCE_SETTINGS)
    run(client, vehicle, client.upload(items, clock()), clock)
    assert isinstance(client.error, errors.MissionError)
    assert vehicle.server.items == []


# -- the mock's fence check ---------------------------------------------------------------------


def monitor_for(airspace: dict[str, object]) -> FenceMonitor:
    monitor = FenceMonitor(ORIGIN)
    monitor.load(build_fence(airspace, ORIGIN).items)
    return monitor


def test_monitor_accepts_the_path_around_and_rejects_each_zone() -> None:
    monitor = monitor_for(AIRSPACE)
    for a, b in itertools.pairwise(AROUND):
        assert not monitor.outside(tuple(a), tuple(b))  # type: ignore[arg-type]
    assert monitor.outside((-20.0, 0.0), (20.0, 0.0))  # through the school
    assert monitor.outside((25.0, -20.0), (25.0, 30.0))  # through the mast circle
    assert monitor.outside((50.0, 0.0), (70.0, 0.0))  # out of the boundary
    assert monitor.outside((0.0, 0.0), (0.0, 0.0))  # standing inside the school


def test_monitor_circle_is_exact_not_a_polygon() -> None:
    monitor = monitor_for({"no_fly": [{"name": "c", "center_m": [0, 0], "radius_m": 10}]})
    # A chord passing 10.003 m from the centre stays out; 9.997 m cuts in.  A
    # 64-gon inscribed in the circle would let the second one through.
    half_angle = math.pi / 64
    inner = 10 * math.cos(half_angle)  # the inscribed 64-gon's apothem: 9.988 m
    assert not monitor.outside((-20.0, 10.003), (20.0, 10.003))
    assert monitor.outside((-20.0, 9.997), (20.0, 9.997))
    assert inner < 9.997


def test_monitor_counts_breaches_only_while_armed() -> None:
    monitor = monitor_for(AIRSPACE)
    monitor.update((0.0, 0.0), (0.0, 0.0), 1.0, armed=False)
    assert (monitor.breached, monitor.breach_count) == (False, 0)
    monitor.update((-20.0, 0.0), (0.0, 0.0), 2.0, armed=True)
    monitor.update((0.0, 0.0), (1.0, 0.0), 2.1, armed=True)
    monitor.update((-20.0, -20.0), (-21.0, -20.0), 3.0, armed=True)
    monitor.update((-20.0, 0.0), (0.0, 0.0), 4.0, armed=True)
    assert monitor.breach_count == 2 and monitor.breached
    msg = monitor.status_msg()
    assert (msg.breach_status, msg.breach_count, msg.breach_type, msg.breach_time) == (
        1,
        2,
        3,
        4000,
    )


def test_shapely_agrees_the_around_path_keeps_the_margin() -> None:
    # Independent of the monitor: the fixture path keeps margin_m from every zone.
    path = shapely.LineString(AROUND)
    school = shapely.Polygon(AIRSPACE["no_fly"][0]["polygon_m"])
    mast = shapely.Point(AIRSPACE["no_fly"][1]["center_m"]).buffer(6, quad_segs=256)
    boundary = shapely.Polygon(AIRSPACE["boundary_m"])
    assert path.distance(school) >= 2 and path.distance(mast) >= 2
    assert boundary.buffer(-2).covers(path)


def test_a_vehicle_without_fence_support_says_how_to_fly_without_it(clock: FakeClock) -> None:
    client = MissionClient(settings=FENCE_SETTINGS)
    client.upload(build_fence(AIRSPACE, ORIGIN).items, clock())
    answer = mission_ack(255, 190, 3, 1)  # MAV_MISSION_UNSUPPORTED, mission_type 1
    for msg in wire([answer], Codec(1, 1), Codec(255, 190)):
        client.receive(msg, clock())
    assert isinstance(client.error, errors.MissionUnsupportedError)
    assert "--no-fence" in str(client.error)
