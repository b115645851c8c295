"""Upload verification: the read-back compared with what was sent, and the verified report.

Tolerances: latitude/longitude 1e-7 degree (one unit of ``x``/``y``),
altitude 1 cm, params to float32 precision with NaN equal to 0.  What a
flight stack legitimately rewrites is not a difference: the ``*_INT`` frame
coming back as its float twin, the frame and position of commands that have
no position (DO_CHANGE_SPEED, RTL), ``current``, and -- when the mission was
built with a home placeholder -- the whole of seq 0, which ArduPilot replaces
with its home.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

from mavlink_bridge.codec import FLOAT_FRAME_OF_INT
from mavlink_bridge.encoding import MissionItem
from mavlink_bridge.mission.protocol import NON_POSITIONAL_COMMANDS

LATLON_TOLERANCE_E7 = 1
ALTITUDE_TOLERANCE_M = 0.01 + 1e-4  # 1 cm, plus float32 slack at a few hundred metres
PARAM_RELATIVE_TOLERANCE = 1e-6


def _param_equal(sent: float, got: float) -> bool:
    a = 0.0 if math.isnan(sent) else sent
    b = 0.0 if math.isnan(got) else got
    return abs(a - b) <= PARAM_RELATIVE_TOLERANCE * max(1.0, abs(a), abs(b))


def compare_items(
    sent: Sequence[MissionItem], got: Sequence[MissionItem], *, ignore_seq0: bool
) -> list[str]:
    """List the differences between two missions (empty when they match).

    Parameters
    ----------
    sent : sequence of MissionItem
        What was uploaded.
    got : sequence of MissionItem
        What the vehicle reported.
    ignore_seq0 : bool
        Skip seq 0 (a home placeholder the vehicle rewrites).

    Returns
    -------
    list of str
        One line per differing field, e.g. ``"seq 3: z 30.0 != 31.5"``.
    """
    if len(sent) != len(got):
        return [f"vehicle holds {len(got)} items, {len(sent)} were sent"]
    diffs: list[str] = []
    for a, b in zip(sent, got, strict=True):
        if ignore_seq0 and a.seq == 0:
            continue
        where = f"seq {a.seq}"
        if a.seq != b.seq:
            diffs.append(f"{where}: seq {b.seq} reported")
        if a.command != b.command:
            diffs.append(f"{where}: command {a.command} != {b.command}")
            continue
        if a.autocontinue != b.autocontinue:
            diffs.append(f"{where}: autocontinue {a.autocontinue} != {b.autocontinue}")
        if a.mission_type != b.mission_type:
            diffs.append(f"{where}: mission_type {a.mission_type} != {b.mission_type}")
        for name in ("param1", "param2", "param3", "param4"):
            if not _param_equal(getattr(a, name), getattr(b, name)):
                diffs.append(f"{where}: {name} {getattr(a, name)!r} != {getattr(b, name)!r}")
        if a.command in NON_POSITIONAL_COMMANDS:
            continue
        frame_a = FLOAT_FRAME_OF_INT.get(a.frame, a.frame)
        frame_b = FLOAT_FRAME_OF_INT.get(b.frame, b.frame)
        if frame_a != frame_b:
            diffs.append(f"{where}: frame {a.frame} != {b.frame}")
        if abs(a.x - b.x) > LATLON_TOLERANCE_E7:
            diffs.append(f"{where}: x (lat*1e7) {a.x} != {b.x}")
        if abs(a.y - b.y) > LATLON_TOLERANCE_E7:
            diffs.append(f"{where}: y (lon*1e7) {a.y} != {b.y}")
        if not abs(a.z - b.z) <= ALTITUDE_TOLERANCE_M:
            diffs.append(f"{where}: z {a.z!r} != {b.z!r}")
    return diffs


@dataclass(frozen=True)
class UploadReport:
    """What a verified upload did.

    Attributes
    ----------
    items_sent : int
        Items in the uploaded mission.
    verified : bool
        Always True: an unverified upload raises instead.
    opaque_id : int
        The vehicle's id of the new mission (0 if it gives none).
    elapsed_s : float
        Wall time from connect-ready to verified read-back.
    ack_received : bool
        False when the final MISSION_ACK was lost and the read-back alone
        proved the upload.
    attempts : int
        Uploads started (more than 1 after NO_SPACE while booting).
    resends : int
        Messages resent after timeouts.
    fence_items_sent : int
        Fence items (``mission_type`` 1) uploaded before the mission (0: none).
    fence_verified : bool or None
        True when the fence was read back and matched; None when no fence was
        uploaded (an unverified fence raises instead).
    fence_opaque_id : int
        The vehicle's id of the new fence (0 if none or not given).
    """

    items_sent: int
    verified: bool
    opaque_id: int
    elapsed_s: float
    ack_received: bool = True
    attempts: int = 1
    resends: int = 0
    fence_items_sent: int = 0
    fence_verified: bool | None = None
    fence_opaque_id: int = 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict (the time is ``elapsed_s`` only: one name, its unit in it)."""
        return asdict(self)
