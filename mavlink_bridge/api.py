"""One-shot vehicle operations: open a link, do one thing, close it.

Each function wraps a :class:`~mavlink_bridge.link.VehicleLink`; keep a
``VehicleLink`` open instead when talking to the same vehicle repeatedly.
"""

from __future__ import annotations

from mavlink_bridge.encoding import Mission, MissionItem
from mavlink_bridge.fence.items import Fence
from mavlink_bridge.link import VehicleLink
from mavlink_bridge.mission.protocol import TransferSettings
from mavlink_bridge.mission.verify import UploadReport
from mavlink_bridge.status import VehicleStatus


def upload_mission(
    connection: str,
    mission: Mission,
    *,
    settings: TransferSettings | None = None,
    fence: Fence | None = None,
) -> UploadReport:
    """Connect, wait for the vehicle to be ready, upload, read back and verify.

    With a ``fence``, the fence is uploaded and verified first (see
    :meth:`VehicleLink.upload`).  Returns only a verified
    :class:`UploadReport`; raises a :class:`~mavlink_bridge.errors.BridgeError`
    otherwise.
    """
    with VehicleLink(connection, settings=settings) as link:
        return link.upload(mission, fence)


def download_mission(
    connection: str, *, settings: TransferSettings | None = None, mission_type: int = 0
) -> list[MissionItem]:
    """Connect and download the vehicle's mission (0), fence (1) or rally points (2)."""
    with VehicleLink(connection, settings=settings) as link:
        return link.download(mission_type)


def start_mission(
    connection: str, *, settings: TransferSettings | None = None, arm: bool = True
) -> VehicleStatus:
    """Connect, arm and start the mission (see :meth:`VehicleLink.start`)."""
    with VehicleLink(connection, settings=settings) as link:
        return link.start(arm=arm)


def read_status(
    connection: str, *, settings: TransferSettings | None = None, wait_s: float = 1.5
) -> VehicleStatus:
    """Connect, wait for a heartbeat and up to ``wait_s`` for a position; return the status."""
    with VehicleLink(connection, settings=settings) as link:
        link.wait_heartbeat()
        link._wait_for(lambda: link.status().position is not None, wait_s)
        return link.status()
