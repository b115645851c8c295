"""A ``wall`` session's clock and what it decides from: pure, the time passed in.

The session's slot ``n`` is due at ``t0 + (n - 1) * slot_s`` (``slot_s`` = tau divided by
``clock_speedup``).  :meth:`WallClock.step` is the whole state machine: given the last
decided slot and the time, it answers what to do now (decide a slot, late by how much) or
when to look again.  :func:`select_users` picks, at a deadline, the fresh fixes of the
session's users (fix age within ``max_age_s`` wall seconds, accuracy within
``max_accuracy_m``) and turns them into local east-north metres.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import pymap3d

#: A fix more than this far in the future (s, by the receiving clock) is refused.
FUTURE_TOLERANCE_S = 5.0


@dataclass(frozen=True)
class Decide:
    """Decide ``slot`` now; its deadline was ``deadline_s`` (UNIX), ``late_s`` ago."""

    slot: int
    deadline_s: float
    late_s: float


@dataclass(frozen=True)
class Wait:
    """Nothing is due; the next deadline is at ``until_s`` (UNIX)."""

    until_s: float


@dataclass(frozen=True)
class Done:
    """Every slot is decided."""


Step = Decide | Wait | Done


@dataclass(frozen=True)
class WallClock:
    """The deadlines of one session (all times UNIX seconds, wall clock)."""

    t0_s: float
    slot_s: float
    slots: int

    def deadline_s(self, slot: int) -> float:
        """When ``slot`` is decided: ``t0 + (slot - 1) * slot_s``."""
        return self.t0_s + (slot - 1) * self.slot_s

    def step(self, last_slot: int, now_s: float) -> Step:
        """What is due at ``now_s`` after ``last_slot`` was decided."""
        upcoming = last_slot + 1
        if upcoming > self.slots:
            return Done()
        deadline = self.deadline_s(upcoming)
        if now_s >= deadline:
            return Decide(upcoming, deadline, now_s - deadline)
        return Wait(deadline)


@dataclass(frozen=True)
class ClockConfig:
    """A wall session's stored ``clock`` settings (``config["clock"]``)."""

    t0_s: float
    slot_s: float
    roster: dict[str, str]
    unknown_users: str | None
    max_age_s: float
    max_accuracy_m: float
    origin: tuple[float, float, float]

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ClockConfig:
        origin = data["origin"]
        return cls(
            t0_s=float(data["t0_s"]),
            slot_s=float(data["slot_s"]),
            roster={str(r["user"]): str(r["group"]) for r in data.get("roster", [])},
            unknown_users=None if data["unknown_users"] == "ignore" else str(data["unknown_users"]),
            max_age_s=float(data["max_age_s"]),
            max_accuracy_m=float(data["max_accuracy_m"]),
            origin=(float(origin["lat_deg"]), float(origin["lon_deg"]), float(origin["alt_m"])),
        )

    def clock(self, slots: int) -> WallClock:
        return WallClock(self.t0_s, self.slot_s, slots)

    def group_of(self, user: str) -> str | None:
        """The group a user reports into, or None when the session does not take it."""
        return self.roster.get(user, self.unknown_users)


class StoredFix(NamedTuple):
    """A user's latest fix as stored (times UNIX seconds); a named tuple, built a thousand
    at a time at a deadline (a third of a frozen dataclass's cost)."""

    user: str
    time_s: float
    lat_deg: float | None
    lon_deg: float | None
    alt_m: float | None
    position_m: tuple[float, float] | None
    accuracy_m: float | None
    source: str


@dataclass
class Selection:
    """The users of one deadline: positions per group, and the record of what was used."""

    users: dict[str, list[tuple[str, tuple[float, float]]]] = field(default_factory=dict)
    used: list[dict[str, Any]] = field(default_factory=list)
    absent: list[dict[str, Any]] = field(default_factory=list)


def local_m(fix: StoredFix, origin: tuple[float, float, float]) -> tuple[float, float]:
    """The fix in the session's east-north frame (m)."""
    if fix.position_m is not None:
        return fix.position_m
    assert fix.lat_deg is not None and fix.lon_deg is not None
    east, north, _ = pymap3d.geodetic2enu(
        fix.lat_deg, fix.lon_deg, origin[2], origin[0], origin[1], origin[2]
    )
    return float(east), float(north)


def freshness(fix: StoredFix, config: ClockConfig, now_s: float) -> str | None:
    """Why ``fix`` does not count at ``now_s`` (``stale``, ``inaccurate``), or None."""
    if now_s - fix.time_s > config.max_age_s:
        return "stale"
    if fix.time_s - now_s > FUTURE_TOLERANCE_S:
        return "future"
    if fix.accuracy_m is not None and fix.accuracy_m > config.max_accuracy_m:
        return "inaccurate"
    return None


def select_users(
    fixes: Iterable[StoredFix], config: ClockConfig, groups: Sequence[str], now_s: float
) -> Selection:
    """The fresh fixes of the session's users at ``now_s``, by group (sorted by user).

    :func:`freshness` and :meth:`ClockConfig.group_of` inlined: this runs at the deadline,
    over every user of the roster (1,000 fixes: a loop of lookups and comparisons).
    """
    out = Selection(users={g: [] for g in groups})
    taken = out.users
    absent = out.absent
    roster_get = config.roster.get
    unknown = config.unknown_users
    max_age_s = config.max_age_s
    max_accuracy_m = config.max_accuracy_m
    seen: set[str] = set()
    fresh: list[tuple[StoredFix, str, float]] = []
    for fix in sorted(fixes, key=_user_of):
        user = fix.user
        seen.add(user)
        group = roster_get(user, unknown)
        if group is None or group not in taken:
            continue
        time_s = fix.time_s
        age_s = round(now_s - time_s, 3)
        if now_s - time_s > max_age_s:
            reason: str | None = "stale"
        elif time_s - now_s > FUTURE_TOLERANCE_S:
            reason = "future"
        elif fix.accuracy_m is not None and fix.accuracy_m > max_accuracy_m:
            reason = "inaccurate"
        else:
            fresh.append((fix, group, age_s))
            continue
        absent.append({"user": user, "group": group, "age_s": age_s, "reason": reason})
    points = local_points([f for f, _, _ in fresh], config.origin)
    used = out.used
    for (fix, group, age_s), point in zip(fresh, points, strict=True):
        taken[group].append((fix.user, point))
        used.append(
            {
                "user": fix.user,
                "group": group,
                "age_s": age_s,
                "accuracy_m": fix.accuracy_m,
                "source": fix.source,
            }
        )
    roster = config.roster
    for user in sorted(set(roster) - seen):
        absent.append({"user": user, "group": roster[user], "age_s": None, "reason": "no_fix"})
    return out


def _user_of(fix: StoredFix) -> str:
    return fix.user


def local_points(
    fixes: Sequence[StoredFix], origin: tuple[float, float, float]
) -> list[tuple[float, float]]:
    """:func:`local_m` of many fixes, the geodetic ones converted in one vectorised call."""
    points: list[tuple[float, float] | None] = [f.position_m for f in fixes]
    geodetic = [i for i, p in enumerate(points) if p is None]
    if geodetic:
        lat = np.array([fixes[i].lat_deg for i in geodetic], dtype=float)
        lon = np.array([fixes[i].lon_deg for i in geodetic], dtype=float)
        east, north, _ = pymap3d.geodetic2enu(
            lat, lon, np.full_like(lat, origin[2]), origin[0], origin[1], origin[2]
        )
        for k, i in enumerate(geodetic):
            points[i] = (float(east[k]), float(north[k]))
    return [p for p in points if p is not None]
