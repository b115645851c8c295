"""A wall session's roster and each user's latest fix, kept between deadlines (issue 23).

The replica that holds a session's lease keeps a :class:`RosterFixes`: the roster in the
order :func:`~service.feeds.clock.select_users` sorts it, and each user's latest fix as
stored.  It is refreshed from the database (the whole roster once, then only the fixes
that changed, :meth:`service.db.positions.PositionStore.latest_since`), so at a deadline
only the last few milliseconds of reports are read.  :meth:`RosterFixes.select` is
:func:`~service.feeds.clock.select_users` over arrays: the same checks in the same
floating-point operations, the same geodetic conversion (one vectorised call over the
same fresh fixes in the same order), so the same selection to the last bit; and the slot
body built without a round through the API's model (only what the model would accept:
anything else is for the general path).

Pure: the fixes and the time passed in.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pymap3d

from service.feeds.clock import FUTURE_TOLERANCE_S, ClockConfig, StoredFix


@dataclass
class RosterSelection:
    """One deadline's users: the slot body (``SlotUpdate``'s JSON), the positions per group
    in the session's group order (what the solver takes), and the clock's ``used`` and
    ``absent`` records."""

    body: dict[str, Any]
    users: list[np.ndarray]
    used: list[dict[str, Any]]
    absent: list[dict[str, Any]]
    #: every position is finite (else the API's model would refuse the body)
    finite: bool


class RosterFixes:
    """The latest fix of each roster user (None: none stored), and the read's cursor.

    Parameters
    ----------
    config : ClockConfig
        A session with a roster and ``unknown_users`` ignore (every user it takes is in
        the roster).
    groups : sequence of str
        The session's groups, in its order.
    """

    def __init__(self, config: ClockConfig, groups: Sequence[str]) -> None:
        if config.unknown_users is not None:
            raise ValueError("RosterFixes needs a session that ignores unknown users")
        self.config = config
        self.groups = list(groups)
        self.users = sorted(config.roster)
        self.index = {user: i for i, user in enumerate(self.users)}
        group_index = {g: k for k, g in enumerate(self.groups)}
        self.group_of = np.array([group_index[config.roster[u]] for u in self.users], dtype=int)
        size = len(self.users)
        self.fixes: list[StoredFix | None] = [None] * size
        self.time_s = np.full(size, np.nan)
        self.accuracy_m = np.full(size, np.nan)  # nan: none reported
        self.local = np.zeros(size, dtype=bool)  # reported in metres, not degrees
        self.east_m = np.zeros(size)
        self.north_m = np.zeros(size)
        self.lat_deg = np.zeros(size)
        self.lon_deg = np.zeros(size)
        #: the store's cursor after the last refresh (None: nothing read yet)
        self.cursor: Any = None

    def update(self, fixes: Iterable[StoredFix], cursor: Any) -> int:
        """Take a read's fixes (each the user's latest as stored; others' ignored) and its
        cursor; how many were roster users'."""
        taken = 0
        index = self.index
        for fix in fixes:
            i = index.get(fix.user)
            if i is None:
                continue
            taken += 1
            self.fixes[i] = fix
            self.time_s[i] = fix.time_s
            self.accuracy_m[i] = np.nan if fix.accuracy_m is None else fix.accuracy_m
            if fix.position_m is not None:
                self.local[i] = True
                self.east_m[i], self.north_m[i] = fix.position_m
            else:
                assert fix.lat_deg is not None and fix.lon_deg is not None
                self.local[i] = False
                self.lat_deg[i], self.lon_deg[i] = fix.lat_deg, fix.lon_deg
        self.cursor = cursor
        return taken

    def select(self, slot: int, now_s: float) -> RosterSelection:
        """:func:`~service.feeds.clock.select_users` at ``now_s`` and the slot's body
        (:func:`service.api.scheduler.slot_update` then the model's JSON)."""
        config = self.config
        time_s = self.time_s
        with np.errstate(invalid="ignore"):
            # nan (no fix, no accuracy) compares False, as "not stale", "not inaccurate".
            stale = now_s - time_s > config.max_age_s
            future = ~stale & (time_s - now_s > FUTURE_TOLERANCE_S)
            inaccurate = ~stale & ~future & (self.accuracy_m > config.max_accuracy_m)
        present = ~np.isnan(time_s)
        fresh = present & ~stale & ~future & ~inaccurate
        chosen = np.flatnonzero(fresh)
        east = self.east_m[chosen]
        north = self.north_m[chosen]
        geodetic = ~self.local[chosen]
        if geodetic.any():
            # The call select_users makes: the fresh geodetic fixes in user order, at once.
            lat = self.lat_deg[chosen][geodetic]
            lon = self.lon_deg[chosen][geodetic]
            origin = config.origin
            e, n, _ = pymap3d.geodetic2enu(
                lat, lon, np.full_like(lat, origin[2]), origin[0], origin[1], origin[2]
            )
            east[geodetic] = e
            north[geodetic] = n
        users, fixes, groups = self.users, self.fixes, self.groups
        group_of = self.group_of[chosen]
        ages = [round(a, 3) for a in (now_s - time_s[chosen]).tolist()]
        per_group: list[list[dict[str, Any]]] = [[] for _ in groups]
        used: list[dict[str, Any]] = []
        for i, g, a, e_m, n_m in zip(
            chosen.tolist(), group_of.tolist(), ages, east.tolist(), north.tolist(), strict=True
        ):
            fix = fixes[i]
            assert fix is not None
            per_group[g].append({"name": users[i], "position_m": [e_m, n_m]})
            used.append(
                {
                    "user": users[i],
                    "group": groups[g],
                    "age_s": a,
                    "accuracy_m": fix.accuracy_m,
                    "source": fix.source,
                }
            )
        absent: list[dict[str, Any]] = []
        refused = np.flatnonzero(present & ~fresh)
        reasons = np.where(stale, 0, np.where(future, 1, 2))[refused].tolist()
        for i, r, a in zip(
            refused.tolist(), reasons, (now_s - time_s[refused]).tolist(), strict=True
        ):
            absent.append(
                {
                    "user": users[i],
                    "group": groups[self.group_of[i]],
                    "age_s": round(a, 3),
                    "reason": ("stale", "future", "inaccurate")[r],
                }
            )
        for i in np.flatnonzero(~present).tolist():
            absent.append(
                {
                    "user": users[i],
                    "group": groups[self.group_of[i]],
                    "age_s": None,
                    "reason": "no_fix",
                }
            )
        body = {
            "slot": slot,
            "groups": [{"name": g, "users": u} for g, u in zip(groups, per_group, strict=True)],
        }
        positions = [np.empty((0, 2)) for _ in groups]
        for k in range(len(groups)):
            mine = group_of == k
            positions[k] = np.column_stack((east[mine], north[mine]))
        finite = bool(np.isfinite(east).all() and np.isfinite(north).all())
        return RosterSelection(body, positions, used, absent, finite)
