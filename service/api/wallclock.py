"""``wall`` sessions (issue 23): their settings at creation and the hooks of the slot path.

The scheduler is :mod:`service.api.scheduler`.  Small hooks in :mod:`service.api.online`
call :func:`take_clock` (creation), :func:`planner_config` (what the solver sees: the
stored config without ``clock``) and :func:`refuse_hand_posted` (a slot posted by hand
is 409).  The decisions themselves go
through :func:`service.api.online.decide_slot` like a client's, with the clock's record
(users used, each fix's age, the deadline and how late it was decided) in the stored body.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from service.api.errors import ConflictError, RequestInvalidError
from service.feeds.clock import ClockConfig
from service.feeds.record import Rejected, unix_time

#: The request keys that belong to the clock (stored under ``config["clock"]``).
CLOCK_KEYS = (
    "clock",
    "start_at",
    "lead_s",
    "clock_speedup",
    "roster",
    "unknown_users",
    "max_age_s",
    "max_accuracy_m",
    "origin",
)
DEFAULT_MAX_ACCURACY_M = 50.0
#: The farthest start a wall session may have (s).
MAX_LEAD_S = 366 * 86400.0


def iso(seconds: float) -> str:
    return datetime.fromtimestamp(seconds, UTC).isoformat().replace("+00:00", "Z")


def take_clock(config: dict[str, Any], now_s: float) -> dict[str, Any] | None:
    """Pop the clock keys off a session request; the normalised ``clock`` of a wall session.

    A client session's config is left exactly as before (none of these keys stay); a clock
    key without ``clock: "wall"`` is a 422 naming it.
    """
    given = {k: config.pop(k) for k in CLOCK_KEYS if k in config}
    if given.get("clock", "client") == "client":
        extra = sorted(k for k in given if k != "clock")
        if extra:
            raise RequestInvalidError(extra[0], 'only with "clock": "wall"')
        return None
    if given.get("origin") is None:
        raise RequestInvalidError(
            "origin", 'is required with "clock": "wall" (positions become east-north metres)'
        )
    horizon = config["horizon"]
    tau_s = float(horizon["duration_s"]) / int(horizon["slots"])
    slot_s = tau_s / float(given.get("clock_speedup") or 1.0)
    if given.get("start_at") is not None:
        try:
            t0_s = unix_time(given["start_at"], "start_at")
        except Rejected as exc:
            raise RequestInvalidError("start_at", exc.reason) from None
        if t0_s < now_s - slot_s:
            raise RequestInvalidError("start_at", f"is in the past ({given['start_at']})")
        if given.get("lead_s") is not None:
            raise RequestInvalidError("lead_s", "start_at and lead_s exclude each other")
    else:
        lead = given.get("lead_s")
        t0_s = now_s + (float(lead) if lead is not None else slot_s)
    if t0_s - now_s > MAX_LEAD_S:
        where = "start_at" if given.get("start_at") is not None else "lead_s"
        raise RequestInvalidError(where, "the session would start more than a year from now")
    groups = [str(g["name"]) for g in config["groups"]]
    roster = list(given.get("roster") or [])
    seen: set[str] = set()
    for i, entry in enumerate(roster):
        if entry["group"] not in groups:
            raise RequestInvalidError(
                f"roster[{i}].group",
                f"unknown group {entry['group']!r}; the session's groups are {', '.join(groups)}",
            )
        if entry["user"] in seen:
            raise RequestInvalidError(f"roster[{i}].user", f"{entry['user']!r} appears twice")
        seen.add(entry["user"])
    unknown = str(given.get("unknown_users") or "ignore")
    if unknown != "ignore" and unknown not in groups:
        raise RequestInvalidError(
            "unknown_users", f'must be "ignore" or one of the groups ({", ".join(groups)})'
        )
    if not roster and unknown == "ignore":
        raise RequestInvalidError(
            "roster", "a wall session needs a roster, or unknown_users naming a group"
        )
    return {
        "t0_s": t0_s,
        "t0": iso(t0_s),
        "slot_s": slot_s,
        "speedup": float(given.get("clock_speedup") or 1.0),
        "roster": roster,
        "unknown_users": unknown,
        "max_age_s": float(given.get("max_age_s") or 2.0 * tau_s),
        "max_accuracy_m": float(given.get("max_accuracy_m") or DEFAULT_MAX_ACCURACY_M),
        "origin": dict(given["origin"]),
    }


def planner_config(config: dict[str, Any]) -> dict[str, Any]:
    """The stored config as the planner reads it (a client session's is the same object)."""
    if "clock" not in config:
        return config
    return {k: v for k, v in config.items() if k != "clock"}


def refuse_hand_posted(config: dict[str, Any], slot: int, last_slot: int) -> None:
    """A slot posted by hand to a wall session: 409."""
    if "clock" in config:
        raise ConflictError(
            "this session keeps its own clock (clock: wall): each slot is decided at its "
            "deadline from the users' reported positions; post those to "
            "/v1/sessions/{id}/positions or a feed route instead",
            slot=slot,
            last_slot=last_slot,
        )


def clock_json(clock: dict[str, Any], slots: int, last_slot: int) -> dict[str, Any]:
    """A wall session's clock as the API shows it (creation answer, feed view)."""
    config = ClockConfig.from_json(clock)
    upcoming = last_slot + 1
    return {
        "mode": "wall",
        "t0": clock["t0"],
        "slot_s": config.slot_s,
        "speedup": clock["speedup"],
        "max_age_s": config.max_age_s,
        "max_accuracy_m": config.max_accuracy_m,
        "unknown_users": clock["unknown_users"],
        "roster": clock["roster"],
        "origin": clock["origin"],
        "next_slot": upcoming if upcoming <= slots else None,
        "next_deadline": iso(config.clock(slots).deadline_s(upcoming))
        if upcoming <= slots
        else None,
    }


def wall_history(config: dict[str, Any], slots: int, last_slot: int) -> dict[str, Any]:
    """What a wall session's history adds (``clock``); nothing for a client session."""
    if "clock" not in config:
        return {}
    return {"clock": clock_json(config["clock"], slots, last_slot)}


def slot_outcomes(
    config: dict[str, Any], outcomes: list[tuple[int, dict[str, Any] | None]]
) -> dict[str, Any]:
    """What a wall session's ``GET /v1/sessions/{id}`` adds: ``slot_outcomes``, each decided
    slot's ``outcome`` (``kind`` decided, degraded or skipped, ``reason``, ``unmet_groups``,
    ``waived_groups``, ``detail``) as its stored ``clock`` record has it; nothing for a
    client session.  A slot stored without an outcome (decided before outcomes were
    recorded) is listed with ``kind`` null."""
    if "clock" not in config:
        return {}
    rows = []
    for slot, outcome in outcomes:
        given = outcome or {}
        rows.append(
            {
                "slot": slot,
                "kind": given.get("kind"),
                "reason": given.get("reason"),
                "unmet_groups": list(given.get("unmet_groups") or []),
                "waived_groups": list(given.get("waived_groups") or []),
                "detail": given.get("detail"),
            }
        )
    return {"slot_outcomes": rows}
