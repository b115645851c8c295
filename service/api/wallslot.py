"""A wall deadline decided in the scheduler's own thread (issue 23): the fast path.

:class:`service.api.scheduler.WallScheduler` hands a deadline here when the session is
one whose decision is known to be cheap (a single UAV, ``greedy``, no kinematics, no
airspace, a roster without ``unknown_users``, not flown live here).  Everything the
decision needs but the fixes is in hand before the deadline: the session's stored
config, the previous slot's decision and the roster's fixes (a :class:`RosterFixes`
refreshed from the database, only what changed, up to the deadline).  At the deadline
one thread reads the fixes that changed since its last look, selects the users
(:meth:`RosterFixes.select`), decides (:func:`service.api.tasks.decide_slot`, the solver
process's own function, here) and commits (:meth:`Repository.add_decision`): no thread
hop, no process round trip, no re-read of the session.  The decision is the general
path's (:func:`service.api.online.decide_slot`) for the same stored fixes: the same
body, digest, solver input and record.

Anything this path does not take is handed back as :class:`Handed` (``general``), with
the body, to the general path: a body the API's model would refuse, a group over
``SKYCAST_MAX_USERS_PER_GROUP``, a decision not known to be cheap, a database error on the
commit; a solver error or an infeasible slot are handed back with the error, so the
scheduler's fallback ladder goes on from there.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner import Infeasible
from service.api import online
from service.api.deps import AppState
from service.api.slotfallback import outcome_json
from service.api.tasks import cheap_slot, decide_slot
from service.api.wallclock import iso
from service.db import DecisionRecord
from service.feeds.roster import RosterFixes, RosterSelection

log = logging.getLogger("skycast.wallclock")

#: Before a deadline the kept fixes are refreshed this often (s), the last time this long
#: before it, so that the read at the deadline holds a few milliseconds of reports.
REFRESH_EVERY_S = 0.05
REFRESH_LEAD_S = 0.02
#: A greedy decision with more users than this goes to a solver process, where its
#: time limit holds (2.5 us a user here: 20,000 users, 50 ms).
INLINE_MAX_USERS = 20_000


@dataclass
class Prepared:
    """What a deadline of session ``session_id`` needs besides the fixes, read before it."""

    session_id: str
    session_pk: int
    config: dict[str, Any]
    slot: int
    deadline_s: float
    previous: DecisionRecord | None


@dataclass
class Handed:
    """The outcome of :func:`decide_at`.

    ``kind``: ``decided`` (committed here), ``taken`` (another replica decided the slot),
    ``ended`` (the session was ended), ``general`` (the general path decides ``body``),
    ``infeasible`` or ``error`` (the solver's ``error``; the ladder goes on).
    """

    kind: str
    body: dict[str, Any]
    record: dict[str, Any]
    error: Exception | None = None
    #: seconds: ``read_at`` (the read at the deadline starts), then the ends of ``read``,
    #: ``select``, ``decide`` and ``commit``; and this thread's CPU time in each
    times: dict[str, float] = field(default_factory=dict)


def refresh(state: AppState, kept: RosterFixes) -> None:
    """Bring the kept fixes up to date (the whole roster the first time)."""
    fixes, cursor = state.repo.positions.latest_since(kept.users, kept.cursor)
    kept.update(fixes, cursor)


def warm(config: dict[str, Any], kept: RosterFixes) -> None:
    """Load the solver's kernels in this process (once; the first decision here would pay
    it at its deadline): a decision with as many users as the roster, at the origin, its
    answer dropped."""
    if _WARMED.is_set():
        return
    _WARMED.set()
    users = [np.zeros((kept.group_of.count(k), 2)) for k in range(len(kept.groups))]
    payload = online.single_payload(config, 1, None, users)
    try:
        decide_slot(payload)
    except Exception as exc:  # an infeasible toy slot loads the kernels too
        log.debug("warm-up decision: %r", exc)


_WARMED = threading.Event()


def decide_at(state: AppState, kept: RosterFixes, prepared: Prepared) -> Handed:
    """Blocking, in the scheduler's thread: keep the fixes fresh up to the deadline, then
    read what changed, select, decide and commit (see the module's docstring)."""
    deadline_s = prepared.deadline_s
    warm(prepared.config, kept)  # done already unless kept just now
    refresh(state, kept)
    state.repo.positions.checkpoint()  # not on the deadline's commit
    while (left := deadline_s - time.time()) > REFRESH_LEAD_S:
        time.sleep(min(left - REFRESH_LEAD_S, REFRESH_EVERY_S))
        refresh(state, kept)
    time.sleep(max(0.0, deadline_s - time.time()))
    with state.feeds.gate.deciding():  # the fix writer holds off until the commit
        now_s = time.time()
        times = {"read_at": now_s}
        cpu = time.thread_time()
        refresh(state, kept)
        _mark(times, "read", cpu)
        cpu = time.thread_time()
        selection = kept.select(prepared.slot, now_s)
        handed = _decide(state, prepared, selection, now_s, times, cpu)
    handed.times = times
    return handed


def _record(selection: RosterSelection, deadline_s: float, now_s: float) -> dict[str, Any]:
    """The clock's record of the slot (the scheduler's, as the general path stores it)."""
    return {
        "deadline": iso(deadline_s),
        "selected_at": iso(now_s),
        "late_s": round(now_s - deadline_s, 4),
        "used": selection.used(),
        "absent": selection.absent(),
    }


def _decide(
    state: AppState,
    prepared: Prepared,
    selection: RosterSelection,
    now_s: float,
    times: dict[str, float],
    cpu: float,
) -> Handed:
    deadline_s = prepared.deadline_s

    def handed(kind: str, error: Exception | None = None) -> Handed:
        return Handed(kind, selection.body(), _record(selection, deadline_s, now_s), error)

    limit = state.settings.max_users_per_group
    if not selection.finite or any(len(u) > limit for u in selection.users):
        return handed("general")  # the general path answers it (422, skip)
    config = prepared.config
    payload = online.single_payload(config, prepared.slot, prepared.previous, selection.users)
    if not cheap_slot(payload, INLINE_MAX_USERS):
        return handed("general")
    _mark(times, "select", cpu)
    cpu = time.thread_time()
    policy = str(config.get("policy", "greedy"))
    started = time.perf_counter()
    try:
        result = decide_slot(payload)
    except Infeasible as exc:
        state.metrics.solves.labels("slot", "infeasible").inc()
        return handed("infeasible", exc)
    except Exception as exc:  # as the solver process would answer it
        state.metrics.solves.labels("slot", "error").inc()
        return handed("error", exc)
    state.metrics.solve_seconds.labels("slot", policy).observe(time.perf_counter() - started)
    state.metrics.solves.labels("slot", "ok").inc()
    decision = online.single_decision(prepared.slot, selection.digest, prepared.previous, result)
    present = [range(len(u)) for u in selection.users]  # only whether a group has users
    outcome = outcome_json(config, present, decision.rates_bps_hz, None)
    stored = stored_json(selection, deadline_s, now_s, outcome)
    _mark(times, "decide", cpu)
    cpu = time.thread_time()
    try:
        written = state.repo.positions.add_wall_decision(prepared.session_pk, stored, decision)
    except Exception as exc:  # a database hiccup: the general path tries again
        log.warning(
            "session %s slot %d: commit failed (%r)", prepared.session_id, prepared.slot, exc
        )
        return handed("general")
    if written:
        state.repo.cache.add(prepared.session_pk, [decision])
    _mark(times, "commit", cpu)
    kind = {True: "decided", False: "ended", None: "taken"}[written]
    return Handed(kind, {}, {})


def stored_json(
    selection: RosterSelection, deadline_s: float, now_s: float, outcome: dict[str, Any]
) -> str:
    """The stored slot body as JSON text: the body and the clock's record with its outcome,
    as the general path stores them (``{**body, "clock": {**record, "outcome": ...}}``)."""
    head = json.dumps(
        {
            "deadline": iso(deadline_s),
            "selected_at": iso(now_s),
            "late_s": round(now_s - deadline_s, 4),
        },
        separators=(",", ":"),
    )
    rest = json.dumps({"absent": selection.absent(), "outcome": outcome}, separators=(",", ":"))
    clock = f'{head[:-1]},"used":{selection.used_json},{rest[1:]}'
    return f'{{"slot":{selection.slot},"groups":{selection.groups_json},"clock":{clock}}}'


def _mark(times: dict[str, float], name: str, cpu_since: float) -> None:
    times[name] = time.time()
    times[f"{name}_cpu"] = time.thread_time() - cpu_since
