"""The configured vehicles: one long-lived MAVLink link each, opened on first use.

Connection strings come from ``SKYCAST_VEHICLES`` only, never from a request.
Every method here blocks (sockets, the mission protocol) and is called from a
worker thread; the links themselves are thread-safe
(:class:`mavlink_bridge.VehicleLink`).  A link that fails with a
:class:`~mavlink_bridge.errors.LinkError` is dropped and reopened next time.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Mapping
from typing import Any

from mavlink_bridge import (
    Fence,
    Mission,
    Origin,
    UploadReport,
    VehicleLink,
    VehicleStatus,
    fence_for_result,
)
from mavlink_bridge.errors import BridgeError, LinkError
from service.api.errors import MisconfiguredError, NotFoundError, is_bridge_kind

#: How long an upload waits for the HOME_POSITION it asked for.
HOME_WAIT_S = 1.0


def upload_outcome(exc: BaseException | None) -> str:
    """The ``outcome`` label of an upload (metrics and stored reports)."""
    if exc is None:
        return "verified"
    for stem, outcome in (
        ("TransferTimeout", "timeout"),
        ("MissionResult", "rejected"),
        ("VerificationMismatch", "mismatch"),
        ("LinkError", "link_error"),
        ("CommandFailed", "refused"),
    ):
        if is_bridge_kind(exc, stem):
            return outcome
    return "error"


def plan_fence(
    result: Mapping[str, Any], request: Mapping[str, Any], origin: Origin
) -> Fence | None:
    """The geofence of a stored plan: its result's ``airspace`` echo, else its request's.

    None when the plan has no airspace (nothing is uploaded or exported then).
    """
    airspace = result.get("airspace")
    if airspace is None:
        airspace = request.get("airspace")
    return None if airspace is None else fence_for_result({"airspace": airspace}, origin)


class Fleet:
    """Named vehicles and their links.

    Parameters
    ----------
    vehicles : dict of str to str
        Name to connection string.
    status_wait_s : float
        How long :meth:`status` waits for a first heartbeat on a new link.
    """

    def __init__(self, vehicles: dict[str, str], status_wait_s: float = 1.0) -> None:
        self.vehicles = dict(vehicles)
        self.status_wait_s = status_wait_s
        self._links: dict[str, VehicleLink] = {}
        self._errors: dict[str, str] = {}
        self._lock = threading.Lock()

    def names(self) -> list[str]:
        """Configured vehicle names, sorted."""
        return sorted(self.vehicles)

    def connection(self, name: str) -> str:
        """The connection string of ``name``; :class:`NotFoundError` when not configured."""
        try:
            return self.vehicles[name]
        except KeyError:
            known = ", ".join(self.names()) or "none"
            raise NotFoundError(
                f"no vehicle named {name!r} is configured (configured: {known})"
            ) from None

    def _link(self, name: str) -> tuple[VehicleLink, bool]:
        connection = self.connection(name)
        with self._lock:
            link = self._links.get(name)
            if link is not None:
                return link, False
            try:
                link = VehicleLink(connection)
            except BridgeError as exc:
                self._errors[name] = " ".join(str(exc).split())
                if isinstance(exc, ValueError):
                    # A malformed connection string is the operator's, not the client's.
                    raise MisconfiguredError(
                        f"SKYCAST_VEHICLES: vehicle {name!r}: "
                        f"{getattr(exc, 'message', exc)}; fix the setting and restart",
                        vehicle=name,
                    ) from exc
                raise
            self._links[name] = link
            self._errors.pop(name, None)
            return link, True

    def _drop(self, name: str, exc: BaseException) -> None:
        with self._lock:
            link = self._links.pop(name, None)
            self._errors[name] = " ".join(str(exc).split())
        if link is not None:
            link.close()

    def link(self, name: str) -> VehicleLink:
        """The open link to ``name`` (opened now if needed; live flights drive it)."""
        return self._link(name)[0]

    def status(self, name: str) -> dict[str, Any]:
        """Link status, heartbeat age and mission progress (never raises for link trouble)."""
        connection = self.connection(name)
        base: dict[str, Any] = {"name": name, "connection": connection}
        try:
            link, fresh = self._link(name)
        except BridgeError:
            return {
                **base,
                "connected": False,
                "heartbeat_age_s": None,
                "link_error": self._errors.get(name),
            }
        status = link.status()
        end = time.monotonic() + (self.status_wait_s if fresh else 0.0)
        while status.heartbeat_age_s is None and time.monotonic() < end:
            time.sleep(0.05)
            status = link.status()
        return {**base, **_status_dict(status), "link_error": self._errors.get(name)}

    def safety_status(self, name: str) -> VehicleStatus | None:
        """The status the upload checks need (mode, armed, home); None when unreachable.

        Waits (bounded) for a first heartbeat on a fresh link, and asks for
        HOME_POSITION (``MAV_CMD_REQUEST_MESSAGE``) when none has been heard yet.
        """
        try:
            link, fresh = self._link(name)
        except BridgeError:
            return None
        status = link.status()
        end = time.monotonic() + (self.status_wait_s if fresh else 0.0)
        while status.heartbeat_age_s is None and time.monotonic() < end:
            time.sleep(0.05)
            status = link.status()
        if not status.connected or status.home is not None:
            return status
        with contextlib.suppress(BridgeError):
            link.home(HOME_WAIT_S)
        return link.status()

    def upload(self, name: str, mission: Mission, fence: Fence | None = None) -> UploadReport:
        """Upload and verify ``fence`` (if any), then ``mission`` (blocking, bounded)."""
        link, _ = self._link(name)
        try:
            return link.upload(mission, fence)
        except LinkError as exc:
            self._drop(name, exc)
            raise

    def start(self, name: str, *, arm: bool = True) -> dict[str, Any]:
        """Arm and start the uploaded mission; the status afterwards."""
        link, _ = self._link(name)
        try:
            status = link.start(arm=arm)
        except LinkError as exc:
            self._drop(name, exc)
            raise
        return {"name": name, "connection": self.connection(name), **_status_dict(status)}

    def close(self) -> None:
        """Close every link."""
        with self._lock:
            links, self._links = list(self._links.values()), {}
        for link in links:
            link.close()


def _status_dict(status: VehicleStatus) -> dict[str, Any]:
    out = status.to_dict()
    out["reached_items"] = list(status.reached_items)
    out["status_texts"] = list(status.status_texts)
    return out
