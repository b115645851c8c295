"""What a ``wall`` session does with a slot it cannot decide as asked (issue 23).

A client session answers an infeasible slot with 422 and its client decides what next;
a ``wall`` session has nobody to ask, and its clock must move on.  Its scheduler climbs
this ladder, one rung per failure, and records on the slot which rung decided it:

``decided``
    the slot as asked: every group's minimum rate holds.
``degraded`` (reason ``infeasible``)
    no reachable point serves every group's minimum rate: the minimum rates of the
    groups the planner names as short are waived (kept for every other group) and the
    slot decided again, the groups named again until it is feasible.  Every user still
    counts in the sum rate; the waived groups get what the best reachable point gives.
``skipped`` (reason ``timeout``, ``infeasible`` or ``error``)
    the solve timed out, or even with every minimum rate waived nothing is feasible: the
    UAV holds position with zero power (:func:`planner.online.hold.hold`, no solver),
    moving towards the end only as far as reachability needs.  With kinematics or an
    airspace (no straight hold) the solver decides the slot with nobody to serve.

The record (``outcome`` in the slot's ``clock`` record, the event feed's decision and
the feed view) names the groups whose minimum rate was not met in the rates decided, so
it never claims a rate that was not reached.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from planner import Infeasible
from planner.errors import AirspaceInfeasible, KinematicsInfeasible

#: Relative slack when comparing a decided rate with its minimum (solver rounding).
RATE_RTOL = 1e-6


@dataclass(frozen=True)
class Fallback:
    """How a slot is decided after a failure (one rung of the ladder)."""

    kind: str  # "degraded" | "skipped"
    reason: str  # "infeasible" | "timeout" | "error"
    detail: str
    #: Groups whose minimum rate is set to zero in what the planner sees.
    waived_groups: tuple[str, ...] = ()
    #: Decided without the solver: hold position, zero power.
    hold: bool = False
    #: The solver with nobody to serve (kinematics or an airspace: no straight hold).
    no_users: bool = False


def skip(config: dict[str, Any], reason: str, detail: str) -> Fallback:
    """The last rung: hold position (or, with kinematics or an airspace, serve nobody)."""
    # A fleet (issue 25) has no straight hold either: its skip serves nobody.
    uav = config.get("uav")
    planned_hold = (
        uav is not None and "max_accel_mps2" not in uav and config.get("airspace") is None
    )
    groups = tuple(str(g["name"]) for g in config["groups"])
    return Fallback("skipped", reason, detail, groups, hold=planned_hold, no_users=not planned_hold)


def after_infeasible(
    config: dict[str, Any], previous: Fallback | None, exc: Infeasible
) -> Fallback | None:
    """The next rung after ``exc``; None when even a skip failed (the slot waits a pass)."""
    if previous is not None and previous.kind == "skipped":
        return None
    detail = str(exc)
    if isinstance(exc, KinematicsInfeasible | AirspaceInfeasible) or not exc.slots:
        # Not a question of rates: waiving them cannot help.
        return skip(config, "infeasible", detail)
    names = [str(g["name"]) for g in config["groups"]]
    waived = set(previous.waived_groups if previous is not None else ())
    short = {g for s in exc.slots for g in s.groups} - waived
    if not short:  # named before (rounding at the budget's edge): waive every group
        short = set(names) - waived
    if not short:
        return skip(config, "infeasible", detail)
    waived |= short
    return Fallback("degraded", "infeasible", detail, tuple(g for g in names if g in waived))


def after_failure(
    config: dict[str, Any], previous: Fallback | None, reason: str, detail: str
) -> Fallback | None:
    """The next rung after a timeout or a solver error: skip (None if that failed too)."""
    if previous is not None and previous.kind == "skipped":
        return None
    return skip(config, reason, detail)


def waive_min_rates(config: dict[str, Any], fallback: Fallback | None) -> dict[str, Any]:
    """The planner's config with the fallback's waived groups at a zero minimum rate."""
    if fallback is None or not fallback.waived_groups:
        return config
    groups = [
        {**g, "min_rate_bps_hz": 0.0} if g["name"] in fallback.waived_groups else g
        for g in config["groups"]
    ]
    return {**config, "groups": groups}


def outcome_json(
    config: dict[str, Any],
    users: Sequence[Sequence[Any]],
    rates_bps_hz: Sequence[float],
    fallback: Fallback | None,
) -> dict[str, Any]:
    """The slot's ``outcome``: how it was decided and whose minimum rate it did not meet.

    A group without users in the slot has no rate to meet (the paper's users who left).
    """
    unmet = [
        str(g["name"])
        for g, present, rate in zip(config["groups"], users, rates_bps_hz, strict=True)
        if present
        and float(g["min_rate_bps_hz"]) > 0
        and rate < float(g["min_rate_bps_hz"]) * (1 - RATE_RTOL)
    ]
    if fallback is None:
        return {"kind": "decided", "reason": None, "unmet_groups": unmet, "waived_groups": []}
    return {
        "kind": fallback.kind,
        "reason": fallback.reason,
        "unmet_groups": unmet,
        "waived_groups": list(fallback.waived_groups),
        "detail": fallback.detail,
    }
