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

import hashlib
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pymap3d

from service.feeds.clock import FUTURE_TOLERANCE_S, ClockConfig, StoredFix

REASONS = ("stale", "future", "inaccurate")


@dataclass
class RosterSelection:
    """One deadline's users, as :func:`~service.feeds.clock.select_users` and the slot body
    of :func:`service.api.scheduler.slot_update` would have them, in the forms the fast
    path writes: ``groups_json`` (the body's ``groups`` as compact JSON), ``digest``
    (:func:`service.api.online.body_digest` of the body), ``used_json`` (the clock record's
    ``used`` as compact JSON), and the positions per group in the session's group order
    (what the solver takes).  :meth:`body`, :meth:`used` and :meth:`absent` build the
    dictionaries (for the general path, and the tests)."""

    roster: RosterFixes
    slot: int
    chosen: list[int]
    ages_s: list[float]
    refused: list[tuple[int, str, float]]
    missing: list[int]
    users: list[np.ndarray]
    groups_json: str
    digest: str
    used_json: str
    #: every fix is finite (else the general path decides: the API's model refuses a body
    #: with a non-finite position, and select_users counts a NaN time fresh)
    finite: bool

    def body(self) -> dict[str, Any]:
        """The slot body (``SlotUpdate``'s JSON)."""
        roster = self.roster
        per_group: list[list[dict[str, Any]]] = [[] for _ in roster.groups]
        for i in self.chosen:
            position = [float(roster.east_m[i]), float(roster.north_m[i])]
            per_group[roster.group_of[i]].append({"name": roster.users[i], "position_m": position})
        groups = [{"name": g, "users": u} for g, u in zip(roster.groups, per_group, strict=True)]
        return {"slot": self.slot, "groups": groups}

    def used(self) -> list[dict[str, Any]]:
        """The clock record's ``used``: the fresh users, in user order."""
        roster = self.roster
        out = []
        for i, age_s in zip(self.chosen, self.ages_s, strict=True):
            fix = roster.fixes[i]
            assert fix is not None
            out.append(
                {
                    "user": roster.users[i],
                    "group": roster.groups[roster.group_of[i]],
                    "age_s": age_s,
                    "accuracy_m": fix.accuracy_m,
                    "source": fix.source,
                }
            )
        return out

    def absent(self) -> list[dict[str, Any]]:
        """The clock record's ``absent``: the refused users (user order), then those without
        a fix."""
        roster = self.roster
        out = [
            {
                "user": roster.users[i],
                "group": roster.groups[roster.group_of[i]],
                "age_s": age_s,
                "reason": reason,
            }
            for i, reason, age_s in self.refused
        ]
        out.extend(
            {
                "user": roster.users[i],
                "group": roster.groups[roster.group_of[i]],
                "age_s": None,
                "reason": "no_fix",
            }
            for i in self.missing
        )
        return out


class RosterFixes:
    """The latest fix of each roster user (None: none stored), and the read's cursor.

    Each fix is turned into what a deadline needs when it is taken, before the deadline:
    its east-north position (the geodetic ones of a read in one vectorised call: numpy's
    element-wise functions give an element the same bits in whatever array it is, which
    :func:`~service.feeds.clock.select_users`'s one call over a deadline's fixes relies
    on too), and the JSON text of its body entry and of its ``used`` record but the age.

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
        self.group_of = [group_index[config.roster[u]] for u in self.users]
        self._group_of = np.array(self.group_of, dtype=int)
        size = len(self.users)
        self.fixes: list[StoredFix | None] = [None] * size
        self.time_s = np.full(size, np.nan)
        self.accuracy_m = np.full(size, np.nan)  # nan: none reported
        self.east_m = np.zeros(size)
        self.north_m = np.zeros(size)
        self._name_json = [json.dumps(u) for u in self.users]
        self._used_head = [
            f'{{"user":{json.dumps(u)},"group":{json.dumps(self.groups[g])},"age_s":'
            for u, g in zip(self.users, self.group_of, strict=True)
        ]
        self._entry: list[str] = [""] * size  # {"name":..,"position_m":[e,n]}
        self._used_tail: list[str] = [""] * size  # ,"accuracy_m":..,"source":..}
        #: users whose fix has a non-finite time, position or accuracy: the general path
        #: decides while there is one (its model refuses such a body, or counts it fresh)
        self._odd: set[int] = set()
        #: the store's cursor after the last refresh (None: nothing read yet)
        self.cursor: Any = None

    def update(self, fixes: Iterable[StoredFix], cursor: Any) -> int:
        """Take a read's fixes (each the user's latest as stored; others' ignored) and its
        cursor; how many were roster users'."""
        index = self.index
        mine = [(index[f.user], f) for f in fixes if f.user in index]
        geodetic = [(i, f) for i, f in mine if f.position_m is None]
        points: dict[int, tuple[float, float]] = {}
        if geodetic:
            lat = np.array([f.lat_deg for _, f in geodetic], dtype=float)
            lon = np.array([f.lon_deg for _, f in geodetic], dtype=float)
            origin = self.config.origin
            east, north, _ = pymap3d.geodetic2enu(
                lat, lon, np.full_like(lat, origin[2]), origin[0], origin[1], origin[2]
            )
            points = {
                i: (e, n)
                for (i, _), e, n in zip(geodetic, east.tolist(), north.tolist(), strict=True)
            }
        for i, fix in mine:
            e_m, n_m = fix.position_m if fix.position_m is not None else points[i]
            e_m, n_m = float(e_m), float(n_m)
            self.fixes[i] = fix
            self.time_s[i] = fix.time_s
            self.accuracy_m[i] = np.nan if fix.accuracy_m is None else fix.accuracy_m
            self.east_m[i], self.north_m[i] = e_m, n_m
            self._entry[i] = f'{{"name":{self._name_json[i]},"position_m":[{e_m!r},{n_m!r}]}}'
            tail = f',"accuracy_m":{json.dumps(fix.accuracy_m)},"source":{json.dumps(fix.source)}}}'
            self._used_tail[i] = tail
            odd = not all(math.isfinite(v) for v in (fix.time_s, e_m, n_m, fix.accuracy_m or 0.0))
            if odd:
                self._odd.add(i)
            else:
                self._odd.discard(i)
        self.cursor = cursor
        return len(mine)

    def select(self, slot: int, now_s: float) -> RosterSelection:
        """:func:`~service.feeds.clock.select_users` at ``now_s`` and the slot's body."""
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
        ages_s = [round(a, 3) for a in (now_s - time_s[chosen]).tolist()]
        refused_at = np.flatnonzero(present & ~fresh)
        reasons = np.where(stale, 0, np.where(future, 1, 2))[refused_at].tolist()
        refused = [
            (i, REASONS[r], round(a, 3))
            for i, r, a in zip(
                refused_at.tolist(), reasons, (now_s - time_s[refused_at]).tolist(), strict=True
            )
        ]
        chosen_list = chosen.tolist()
        group_of = self._group_of[chosen]
        east, north = self.east_m[chosen], self.north_m[chosen]
        users = []
        parts = []
        for k, name in enumerate(self.groups):
            mine = group_of == k
            users.append(np.column_stack((east[mine], north[mine])))
            entries = ",".join([self._entry[i] for i in chosen[mine].tolist()])
            parts.append(f'{{"name":{json.dumps(name)},"users":[{entries}]}}')
        groups_json = f"[{','.join(parts)}]"
        # The canonical text of online.body_digest: below the top, the keys are in sorted
        # order already (name before users, name before position_m).
        canonical = f'{{"groups":{groups_json},"slot":{int(slot)}}}'
        head, tail = self._used_head, self._used_tail
        used_json = ",".join(
            [f"{head[i]}{a!r}{tail[i]}" for i, a in zip(chosen_list, ages_s, strict=True)]
        )
        return RosterSelection(
            roster=self,
            slot=slot,
            chosen=chosen_list,
            ages_s=ages_s,
            refused=refused,
            missing=np.flatnonzero(~present).tolist(),
            users=users,
            groups_json=groups_json,
            digest=hashlib.sha256(canonical.encode()).hexdigest(),
            used_json=f"[{used_json}]",
            finite=not self._odd,
        )
