"""Enable an uploaded geofence and read back what the vehicle says of it, before take-off.

An uploaded fence does nothing until it is enabled.  :func:`enable_fence`
runs over an open :class:`~mavlink_bridge.link.VehicleLink` (blocking,
bounded), after the fence upload and before the flight takes control:

* **ArduPilot**: ``MAV_CMD_DO_FENCE_ENABLE`` param1 = 1 (mode ``"enable"``;
  nothing is sent with ``"upload_only"``), then ``PARAM_REQUEST_READ`` of
  ``FENCE_ENABLE``, ``FENCE_TYPE`` and ``FENCE_ACTION``.  The fence counts as
  enabled when ``FENCE_ENABLE`` reads 1, ``FENCE_TYPE`` has the polygon bit
  (4: the uploaded inclusion / exclusion polygons and circles are that
  fence type) and ``FENCE_ACTION`` is not 0 (report only).
* **PX4**: no enable command (its geofence acts whenever a fence is stored);
  ``PARAM_REQUEST_READ`` of ``GF_ACTION``.  Enabled when ``GF_ACTION`` is 2
  (Hold), 3 (Return), 4 (Terminate) or 5 (Land): 0 (none) and 1 (warning)
  keep nobody out.

With ``"enable"`` a read-back that does not show the fence enabled raises
:class:`~mavlink_bridge.errors.VehicleRefusedError` (the service answers 409
and the vehicle is never armed): the operator must never be told a fence
protects the flight when it does not.  With ``"upload_only"`` the same
read-back is reported, nothing is refused.

ArduPilot 4.6 and later keep DO_FENCE_ENABLE's effect in a mask of their
own and leave the ``FENCE_ENABLE`` parameter as stored: on those the read
back shows 0 unless ``FENCE_ENABLE`` = 1 is set on the vehicle itself, and
the flight is refused (safe side; the reason says what to set).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from mavlink_bridge.codec import Message, mavlink
from mavlink_bridge.errors import BridgeError, TransferTimeoutError, VehicleRefusedError
from mavlink_bridge.link import VehicleLink

__all__ = [
    "ARDUPILOT_FENCE_PARAMS",
    "FENCE_MODES",
    "PX4_FENCE_PARAMS",
    "FenceReport",
    "enable_fence",
    "judge_fence",
    "override_reason",
    "read_params",
]

MAV_CMD_DO_FENCE_ENABLE = 207
AC_FENCE_TYPE_POLYGON = 4
ARDUPILOT_FENCE_PARAMS = ("FENCE_ENABLE", "FENCE_TYPE", "FENCE_ACTION")
PX4_FENCE_PARAMS = ("GF_ACTION",)
PX4_ACTING = frozenset({2, 3, 4, 5})
FENCE_MODES = ("enable", "upload_only")
PARAM_RETRIES = 3
PARAM_TIMEOUT_S = 1.0


@dataclass
class FenceReport:
    """What the vehicle says of its fence (the flight view's ``fence``).

    Attributes
    ----------
    mode : str
        ``"enable"`` or ``"upload_only"``.
    enabled : bool
        The read-back shows a fence that acts on a breach.
    type, action : int or None
        ``FENCE_TYPE`` / ``FENCE_ACTION`` (PX4: type None, action ``GF_ACTION``).
    parameters : dict
        Every parameter read, as read.
    reason : str or None
        Why it is not enabled.
    """

    mode: str
    enabled: bool
    type: int | None
    action: int | None
    parameters: dict[str, float] = field(default_factory=dict)
    reason: str | None = None

    def view(self) -> dict[str, Any]:
        """JSON-able (the flight view's ``fence`` object)."""
        return {
            "mode": self.mode,
            "enabled": self.enabled,
            "type": self.type,
            "action": self.action,
            "parameters": dict(self.parameters),
            "reason": self.reason,
        }


def read_params(
    link: VehicleLink,
    names: Sequence[str],
    *,
    timeout_s: float = PARAM_TIMEOUT_S,
    retries: int = PARAM_RETRIES,
) -> dict[str, float]:
    """``PARAM_REQUEST_READ`` each of ``names`` (by id); their ``PARAM_VALUE``\\ s, as read.

    Each request is sent again after ``timeout_s`` of silence, ``retries``
    times (ArduPilot does not answer a name it does not know).

    Raises
    ------
    TransferTimeoutError
        A parameter never answered; the message names it.
    """
    status = link.wait_heartbeat()
    del status
    target = link.target or (1, 1)
    wanted = set(names)
    values: dict[str, float] = {}
    heard = threading.Condition()

    def listen(msg: Message) -> None:
        if msg.get_type() != "PARAM_VALUE":
            return
        raw = msg.param_id
        name = (raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)).split(
            "\x00", 1
        )[0]
        if name in wanted:
            with heard:
                values[name] = float(msg.param_value)
                heard.notify_all()

    link.add_listener(listen)
    try:
        for name in names:
            for _ in range(retries + 1):
                link.send(
                    mavlink.MAVLink_param_request_read_message(
                        target[0], target[1], name.encode(), -1
                    )
                )
                end = time.monotonic() + timeout_s
                with heard:
                    while name not in values and time.monotonic() < end:
                        heard.wait(min(0.05, max(end - time.monotonic(), 0.0)))
                if name in values:
                    break
            if name not in values:
                raise TransferTimeoutError(
                    f"parameter {name} not answered (PARAM_REQUEST_READ sent {retries + 1} times)"
                )
    finally:
        link.remove_listener(listen)
    return {name: values[name] for name in names}


def judge_fence(autopilot: str, mode: str, params: dict[str, float]) -> FenceReport:
    """Whether the read parameters show an enabled fence (see the module docstring)."""
    if autopilot == "px4":
        action = int(params["GF_ACTION"])
        enabled = action in PX4_ACTING
        reason = None if enabled else f"GF_ACTION is {action} (0 none, 1 warning only)"
        return FenceReport(mode, enabled, None, action, dict(params), reason)
    enable = int(params["FENCE_ENABLE"])
    kind = int(params["FENCE_TYPE"])
    action = int(params["FENCE_ACTION"])
    problems = []
    if enable != 1:
        problems.append(
            f"FENCE_ENABLE reads {enable} (ArduPilot 4.6+ keeps DO_FENCE_ENABLE apart from the "
            "parameter: set FENCE_ENABLE=1 on the vehicle)"
        )
    if not kind & AC_FENCE_TYPE_POLYGON:
        problems.append(f"FENCE_TYPE {kind} lacks the polygon fence (4) the zones are uploaded as")
    if action == 0:
        problems.append("FENCE_ACTION is 0 (report only)")
    reason = "; ".join(problems) or None
    return FenceReport(mode, reason is None, kind, action, dict(params), reason)


def enable_fence(link: VehicleLink, mode: str = "enable") -> FenceReport:
    """Enable the uploaded fence (``mode`` ``"enable"``) and read it back (blocking, bounded).

    Raises
    ------
    VehicleRefusedError
        ``"enable"`` and the vehicle refused DO_FENCE_ENABLE, or the
        read-back does not show the fence enabled (the reason says why).
    TransferTimeoutError
        A parameter was not answered.
    """
    if mode not in FENCE_MODES:
        raise ValueError(f"fence mode must be one of {FENCE_MODES}, got {mode!r}")
    autopilot = link.wait_heartbeat().autopilot
    if autopilot != "px4" and mode == "enable":
        try:
            link.command(MAV_CMD_DO_FENCE_ENABLE, [1.0], "DO_FENCE_ENABLE")
        except BridgeError as exc:
            raise VehicleRefusedError(
                f"the vehicle did not enable its fence: {exc}", list(link.status().status_texts)
            ) from exc
    names = PX4_FENCE_PARAMS if autopilot == "px4" else ARDUPILOT_FENCE_PARAMS
    report = judge_fence(autopilot, mode, read_params(link, names))
    if mode == "enable" and not report.enabled:
        raise VehicleRefusedError(
            f"the fence is not enabled on the vehicle: {report.reason}; not taking off "
            '(fence: "upload_only" flies with the fence as it is)',
            list(link.status().status_texts),
        )
    return report


FENCE_BREACH_TYPES = {0: "none", 1: "minimum altitude", 2: "maximum altitude", 3: "boundary"}


def override_reason(
    mode: str | None, fence_status: dict[str, int] | None, reasons: Sequence[str]
) -> str:
    """Why the mode left the flight's: the vehicle's own fence action, or someone else.

    A mode change that comes with a breach (FENCE_STATUS ``breach_status`` 1,
    or a STATUSTEXT saying the fence was breached) is the vehicle acting on
    its ``FENCE_ACTION``; anything else is a pilot or another GCS.
    """
    texts = [t for t in reasons[-3:] if "fence" in t.lower() and "breach" in t.lower()]
    breached = fence_status is not None and fence_status.get("breach_status") == 1
    if not (breached or texts):
        return f"mode changed to {mode} by someone else"
    parts = []
    if fence_status is not None:
        kind = FENCE_BREACH_TYPES.get(
            fence_status.get("breach_type", 0), str(fence_status.get("breach_type"))
        )
        parts.append(
            f"FENCE_STATUS breach_count {fence_status.get('breach_count')}, breach_type {kind}"
        )
    if texts:
        parts.append(f'"{texts[-1]}"')
    return f"mode changed to {mode} by the vehicle: fence breached ({'; '.join(parts)})"
