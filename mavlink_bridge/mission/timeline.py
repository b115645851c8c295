"""When each breaking point of a flown mission was scheduled, and when it was reached.

A mission built by :func:`~mavlink_bridge.encoding.build_mission` carries its
own schedule: every ``MAV_CMD_DO_CHANGE_SPEED`` before a waypoint is the
segment length divided by the slot duration tau, and a hover waypoint's hold
covers ``round(hold / tau)`` further breaking points.  So the downloaded
items are enough to recover tau, the breaking-point index n of each waypoint
and the planned time n * tau, whatever plan they came from.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from typing import Any

import pymap3d

from mavlink_bridge.encoding import MAV_CMD_DO_CHANGE_SPEED, MAV_CMD_NAV_WAYPOINT, MissionItem

__all__ = ["breaking_point_timeline", "nav_reached"]

MAV_CMD_DO_FIRST = 176  # DO commands: 176 and up


def _distance_m(a: MissionItem, b: MissionItem) -> float:
    e, n, _ = pymap3d.geodetic2enu(b.x / 1e7, b.y / 1e7, 0.0, a.x / 1e7, a.y / 1e7, 0.0)
    return math.hypot(float(e), float(n))


def nav_reached(
    items: Sequence[MissionItem], reached_at_s: Mapping[int, float]
) -> dict[int, float]:
    """Which NAV items were reached, and when, from MISSION_ITEM_REACHED as the vehicle sent it.

    ArduCopter completes the DO commands that follow a NAV command in the same
    loop, and its one pending MISSION_ITEM_REACHED then names the last of
    them: a waypoint at seq 2 followed by DO_CHANGE_SPEED at 3 comes as 3.  A
    reported DO command therefore stands for the NAV item before it; the first
    report of each NAV item (in arrival order) gives its time.  Reports that
    already name the NAV item (PX4, or a waypoint with a hold, which ArduCopter
    reports on arrival) are kept as they are.

    Parameters
    ----------
    items : sequence of MissionItem
        The mission as stored on the vehicle (seq order).
    reached_at_s : mapping
        Vehicle clock (s) of each reported seq, in arrival order.

    Returns
    -------
    dict
        NAV seq -> vehicle clock (s), in arrival order.
    """
    by_seq = {item.seq: item for item in items}
    reached: dict[int, float] = {}
    for seq, at_s in reached_at_s.items():
        nav = seq
        while nav > 0 and nav in by_seq and by_seq[nav].command >= MAV_CMD_DO_FIRST:
            nav -= 1
        reached.setdefault(nav, at_s)
    return reached


def breaking_point_timeline(
    items: Sequence[MissionItem], reached_at_s: Mapping[int, float], *, first_seq: int = 1
) -> list[dict[str, Any]]:
    """One row per breaking point: n, seq, held, scheduled_s, reached_s, late_s.

    Parameters
    ----------
    items : sequence of MissionItem
        The mission as stored on the vehicle (seq order).
    reached_at_s : mapping
        Vehicle clock (s) at which each seq was reported reached, as the
        vehicle numbered it (mapped to NAV items by :func:`nav_reached`).
    first_seq : int
        Seq from which waypoints count (1 skips ArduPilot's home).

    Returns
    -------
    list of dict
        ``scheduled_s`` = n * tau and ``reached_s`` are seconds after q[0]
        was reached (``reached_s`` None when never reached).  A point that a
        hover covers after its first (``held`` True) is reached at its
        scheduled time, or at the waypoint's arrival if that was later.  Empty when the mission
        has no DO_CHANGE_SPEED (tau cannot be recovered) or q[0] was not
        reached.
    """
    reached_at_s = nav_reached(items, reached_at_s)
    waypoints = [i for i in items if i.command == MAV_CMD_NAV_WAYPOINT and i.seq >= first_seq]
    # Each speed item is one leg / tau: the mean over the legs, to the
    # millisecond, averages out the centimetre rounding of the positions.
    taus_s: list[float] = []
    for before, item in itertools.pairwise(items):
        if before.command == MAV_CMD_DO_CHANGE_SPEED and before.param2 > 0:
            prev = [w for w in waypoints if w.seq < item.seq]
            if prev and item.command == MAV_CMD_NAV_WAYPOINT:
                taus_s.append(_distance_m(prev[-1], item) / before.param2)
    tau_s = round(sum(taus_s) / len(taus_s), 3) if taus_s else None
    if tau_s is None or tau_s <= 0 or not waypoints or waypoints[0].seq not in reached_at_s:
        return []
    t0 = reached_at_s[waypoints[0].seq]
    rows: list[dict[str, Any]] = []
    n = 0
    for w in waypoints:
        hold = w.param1 if math.isfinite(w.param1) else 0.0
        covered = 1 + max(round(hold / tau_s), 0)
        reached = reached_at_s.get(w.seq)
        for k in range(covered):
            scheduled = n * tau_s
            reached_s = None if reached is None else reached - t0
            if reached_s is not None and k > 0:
                # A point the hover covers is reached when its time comes,
                # the vehicle holding there since its arrival.
                reached_s = max(reached_s, scheduled)
            rows.append(
                {
                    "n": n,
                    "seq": w.seq,
                    "held": k > 0,
                    "scheduled_s": round(scheduled, 3),
                    "reached_s": None if reached_s is None else round(reached_s, 3),
                    "late_s": None if reached_s is None else round(reached_s - scheduled, 3),
                }
            )
            n += 1
    return rows
