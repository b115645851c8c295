"""MAVLink bridge: plan results become verified waypoint missions on an autopilot.

Public API (stable; the service and the CLI call these)
--------------------------------------------------------
Mission encoding (:mod:`mavlink_bridge.encoding`, :mod:`mavlink_bridge.mission.exports`)
    ``Origin(lat_deg, lon_deg, alt_m)``
    ``build_mission(result, origin, *, takeoff=True, finish="hover",
    include_home=True, whole_second_holds=True, merge_tolerance_m=0.05) -> Mission``
        ``result`` is a plan-result mapping with ``breaking_points_m`` (N+1
        [east, north] metres), ``slot_duration_s`` and ``altitude_m``; other
        fields are ignored.  ``Mission.items`` are :class:`MissionItem` (seq,
        frame, command, current, autocontinue, param1..4, x = lat*1e7, y =
        lon*1e7, z, mission_type); ``Mission.holds`` is the hold-time rounding
        report.  Bad input raises :class:`BridgeInputError` naming the field.
    ``mission_items_json(mission) -> list[dict]``  (the ``format=items`` preview)
    ``to_qgc_plan(mission) -> dict``  (QGroundControl ``.plan``)
    ``to_wpl(mission) -> str``  (``QGC WPL 110``)

Geofence (:mod:`mavlink_bridge.fence.items`)
    ``build_fence(airspace, origin) -> Fence``: the plan's ``airspace``
    (``boundary_m``, ``no_fly`` polygons / circles, local metres) as
    ``MISSION_ITEM_INT`` fence items (``mission_type`` 1, frame 0): 5001 for
    the boundary's vertices, 5002 for each no-fly polygon's (param1 = vertex
    count), 5004 for each circle (param1 = radius).  The zones as given: no
    approximation, the margin not applied.  ``fence_for_result(result,
    origin) -> Fence | None`` reads the result's ``airspace`` echo.
    ``airspace_target_check(airspace)``: ``(prev_m, next_m) -> reason | None``
    for a live flight's ``target_check`` (a segment may not enter a no-fly
    zone or leave the boundary; :class:`FenceGeometry`, shapely, circles exact).

Vehicle operations (:mod:`mavlink_bridge.api`, :mod:`mavlink_bridge.link`), connection strings
``tcp:HOST:PORT``, ``udpin:HOST:PORT``, ``udpout:HOST:PORT``
    ``upload_mission(connection, mission, *, settings=None, fence=None) -> UploadReport``
        Blocking: connect, wait (bounded) for a heartbeat and for the vehicle
        to leave BOOT, upload, download back, compare item by item.  Returns
        only a verified report (``items_sent``, ``verified=True``,
        ``opaque_id``, ``elapsed_s``); raises a :class:`BridgeError` otherwise.
        With a ``fence`` the fence is uploaded and verified first
        (``fence_items_sent``, ``fence_verified``).
    ``download_mission(connection, *, settings=None, mission_type=0) -> list[MissionItem]``
    ``start_mission(connection, *, settings=None, arm=True) -> VehicleStatus``
        ArduPilot: mode GUIDED, arm, ``MAV_CMD_MISSION_START`` (which switches
        ArduCopter to AUTO).  PX4: arm, ``MAV_CMD_MISSION_START``.
    ``read_status(connection, *, settings=None, wait_s=1.5) -> VehicleStatus``
        Heartbeat age, armed, mode, current item, reached items, position.
    ``VehicleLink(connection, *, settings=None)``
        A long-lived, thread-safe link: ``.status()``, ``.upload(mission,
        fence=None)``, ``.upload_fence(fence)``, ``.upload_rally(items)``,
        ``.download(mission_type=0)``,
        ``.clear(mission_type=0)``, ``.start(arm=True)``,
        ``.wait_reached(seq, timeout_s, on_status=None)``, ``.close()``; also a
        context manager.
    ``TransferSettings(timeout_s=1.5, item_timeout_s=0.25, retries=5, ...)``

Mock autopilot (:mod:`mavlink_bridge.mock`)
    ``MockAutopilot(listen="tcp:127.0.0.1:5760", flavor="ardupilot",
    speedup=1.0, faults=None, boot_time_s=1.0, ...)`` with ``.start()``,
    ``.stop()``, context manager, ``.port`` (the bound port, also for port 0),
    ``.connection`` (what to pass to the functions above), ``.go_silent()``,
    ``.resume()``, ``.fence()``, ``.rally()``, ``.fence_status()``; fence and
    rally points stored apart from the mission, ``FENCE_STATUS`` sent while a
    fence is stored; ``FaultConfig(drop, duplicate, reorder, delay_ms,
    error_ack, silent_after_items, seed)``.

Errors (:mod:`mavlink_bridge.errors`)
    ``BridgeError`` is the base; one ``MissionResultError`` subclass per
    ``MAV_MISSION_RESULT`` code, ``TransferTimeoutError`` (``NoHeartbeatError``,
    ``VehicleNotReadyError``), ``VerificationMismatchError``, ``LinkError``,
    ``ProtocolError``, ``TransferCancelledError``, ``CommandFailedError``,
    ``BridgeInputError``.

The protocol itself is a sans-IO state machine in :mod:`mavlink_bridge.mission.protocol`
(:class:`~mavlink_bridge.mission.protocol.MissionClient` for the ground,
:class:`~mavlink_bridge.mission.protocol.MissionServer` for the vehicle).
"""

from mavlink_bridge.api import download_mission, read_status, start_mission, upload_mission
from mavlink_bridge.encoding import (
    HoldRounding,
    Mission,
    MissionItem,
    Origin,
    build_mission,
    mission_items_json,
    parse_plan_result,
)
from mavlink_bridge.errors import (
    BridgeError,
    BridgeInputError,
    LinkError,
    MissionResultError,
    TransferTimeoutError,
    VerificationMismatchError,
)
from mavlink_bridge.fence.geometry import FenceGeometry, airspace_target_check
from mavlink_bridge.fence.items import (
    Fence,
    FenceCircle,
    FencePolygon,
    build_fence,
    fence_for_result,
)
from mavlink_bridge.link import VehicleLink
from mavlink_bridge.mission.exports import to_qgc_plan, to_wpl
from mavlink_bridge.mission.protocol import TransferSettings
from mavlink_bridge.mission.verify import UploadReport
from mavlink_bridge.mock import FaultConfig, MockAutopilot
from mavlink_bridge.status import Position, VehicleStatus

__all__ = [
    "BridgeError",
    "BridgeInputError",
    "FaultConfig",
    "Fence",
    "FenceCircle",
    "FenceGeometry",
    "FencePolygon",
    "HoldRounding",
    "LinkError",
    "Mission",
    "MissionItem",
    "MissionResultError",
    "MockAutopilot",
    "Origin",
    "Position",
    "TransferSettings",
    "TransferTimeoutError",
    "UploadReport",
    "VehicleLink",
    "VehicleStatus",
    "VerificationMismatchError",
    "airspace_target_check",
    "build_fence",
    "build_mission",
    "download_mission",
    "fence_for_result",
    "mission_items_json",
    "parse_plan_result",
    "read_status",
    "start_mission",
    "to_qgc_plan",
    "to_wpl",
    "upload_mission",
]
