"""Taking position reports in (every feed route and the MQTT listener) and showing them.

The adapters (:mod:`service.feeds`) parse; this module checks a fix against the clock
(more than :data:`~service.feeds.clock.FUTURE_TOLERANCE_S` in the future: refused) and,
for a session's own route, against that session (unknown user, stale), then stores it for
every replica (:class:`service.db.positions.PositionStore`).  A fix belongs to every wall
session whose roster names its user or whose ``unknown_users`` takes it.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

from service.api.deps import AppState
from service.api.errors import NotFoundError
from service.api.wallclock import clock_json, iso
from service.feeds import Fix, Rejected, skycast
from service.feeds.clock import FUTURE_TOLERANCE_S, ClockConfig, freshness, local_m

#: How many of a wall session's decided slots the feed view lists (newest last).
VIEW_SLOTS = 50


def check_time(fix: Fix, now_s: float, field: str = "time") -> Fix:
    """The fix with its time (arrival when it had none); a future fix is :class:`Rejected`."""
    if fix.time_s is None:
        return fix.with_time(now_s)
    ahead_s = fix.time_s - now_s
    if ahead_s > FUTURE_TOLERANCE_S:
        raise Rejected(
            field,
            f"in the future by {ahead_s:.1f} s (more than {FUTURE_TOLERANCE_S:g} s: "
            "the device's clock is wrong)",
        )
    return fix


async def store(state: AppState, feed: str, fixes: list[Fix], received_s: float) -> None:
    """Store checked fixes for every replica; counted under ``feed``."""
    if fixes:
        await asyncio.to_thread(
            state.repo.positions.add_fixes, [(fix, received_s) for fix in fixes]
        )
    state.metrics.feed_messages.labels(feed, "stored").inc(len(fixes))


async def take_one(state: AppState, feed: str, fix: Fix | None, field: str = "time") -> None:
    """A feed route's one message: stored, or :class:`Rejected` (counted either way)."""
    if fix is None:
        state.metrics.feed_messages.labels(feed, "ignored").inc()
        return
    now_s = time.time()
    try:
        checked = check_time(fix, now_s, field)
    except Rejected:
        state.metrics.feed_messages.labels(feed, "rejected").inc()
        raise
    await store(state, feed, [checked], now_s)


async def _wall_session(state: AppState, session_id: str) -> tuple[Any, ClockConfig]:
    record = await asyncio.to_thread(state.repo.get_session, session_id)
    if record is None or record.status != "active":
        raise NotFoundError(f"no active session {session_id!r}")
    if "clock" not in record.config:
        raise NotFoundError(
            f"session {session_id!r} is a client session: it takes slots, not positions "
            '(create it with "clock": "wall")'
        )
    return record, ClockConfig.from_json(record.config["clock"])


async def post_positions(state: AppState, session_id: str, body: Any) -> dict[str, Any]:
    """``POST /v1/sessions/{id}/positions``: how many were taken, and why each other was not."""
    _, config = await _wall_session(state, session_id)
    fixes, rejected = skycast.parse_positions(body)
    now_s = time.time()
    taken: list[Fix] = []
    reasons: list[dict[str, Any]] = [
        {"index": i, "field": r.field, "reason": r.reason, "kind": "bad_field"} for i, r in rejected
    ]
    for i, fix in fixes:
        where = f"positions[{i}]"
        if config.group_of(fix.user) is None:
            reasons.append(
                {
                    "index": i,
                    "user": fix.user,
                    "field": f"{where}.user",
                    "kind": "unknown_user",
                    "reason": "not in the session's roster (and unknown_users is ignore)",
                }
            )
            continue
        try:
            checked = check_time(fix, now_s, f"{where}.time")
        except Rejected as exc:
            reasons.append(
                {
                    "index": i,
                    "user": fix.user,
                    "field": exc.field,
                    "kind": "future",
                    "reason": exc.reason,
                }
            )
            continue
        assert checked.time_s is not None
        if now_s - checked.time_s > config.max_age_s:
            reasons.append(
                {
                    "index": i,
                    "user": fix.user,
                    "field": f"{where}.time",
                    "kind": "stale",
                    "reason": f"{now_s - checked.time_s:.1f} s old (max_age_s "
                    f"{config.max_age_s:g})",
                }
            )
            continue
        taken.append(checked)
    await store(state, "positions", taken, now_s)
    state.metrics.feed_messages.labels("positions", "rejected").inc(len(reasons))
    reasons.sort(key=lambda r: int(r["index"]))
    return {"taken": len(taken), "rejected": reasons}


async def feed_view(state: AppState, session_id: str) -> dict[str, Any]:
    """``GET /v1/sessions/{id}/feed``: the clock, each user's latest fix and age, the feed's
    state and the users each decided slot used."""
    record, config = await _wall_session(state, session_id)
    users = None if config.unknown_users is not None else list(config.roster)
    fixes = await asyncio.to_thread(state.repo.positions.latest, users)
    lease = await asyncio.to_thread(state.repo.positions.clock, record.pk)
    decided = await asyncio.to_thread(
        state.repo.decisions_after, record.pk, max(0, record.last_slot - VIEW_SLOTS)
    )
    now_s = time.time()
    rows: list[dict[str, Any]] = []
    seen: set[str] = set()
    for fix in sorted(fixes, key=lambda f: f.user):
        group = config.group_of(fix.user)
        if group is None:
            continue
        seen.add(fix.user)
        reason = freshness(fix, config, now_s)
        rows.append(
            {
                "user": fix.user,
                "group": group,
                "source": fix.source,
                "time": iso(fix.time_s),
                "age_s": round(now_s - fix.time_s, 3),
                "lat_deg": fix.lat_deg,
                "lon_deg": fix.lon_deg,
                "alt_m": fix.alt_m,
                "accuracy_m": fix.accuracy_m,
                "position_m": list(local_m(fix, config.origin)),
                "fresh": reason is None,
                "reason": reason,
            }
        )
    for user in sorted(set(config.roster) - seen):
        rows.append(
            {
                "user": user,
                "group": config.roster[user],
                "source": None,
                "time": None,
                "age_s": None,
                "lat_deg": None,
                "lon_deg": None,
                "alt_m": None,
                "accuracy_m": None,
                "position_m": None,
                "fresh": False,
                "reason": "no_fix",
            }
        )
    return {
        "id": record.id,
        "clock": {
            **clock_json(record.config["clock"], record.slots, record.last_slot),
            "lease": lease,
        },
        "feed": state.feeds.as_json(),
        "now": iso(now_s),
        "users": rows,
        "slots": [
            {"slot": d.slot, **body.get("clock", {})} for d, body in decided if "clock" in body
        ],
    }
