"""The scheduler of ``wall`` sessions (issue 23): decides each slot at its deadline.

Several replicas: each runs a :class:`WallScheduler`; the one holding a session's lease
(:meth:`service.db.positions.PositionStore.hold`, on the database's clock) decides its
deadlines, and the decisions' unique ``(session, slot)`` keeps any slot from being
decided twice.  A session's lease runs out after half a slot (at most
``SKYCAST_CLOCK_LEASE_S``), so a dead replica's next deadline is decided by another within
one slot.  A replica that finds a slot overdue (all were down) decides it at once, late,
and records by how much.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
import time
import uuid
from typing import Any

from planner import Infeasible
from service.api import fleet_sessions, online, wallslot
from service.api.deps import AppState
from service.api.errors import (
    ConflictError,
    NotFoundError,
    ServiceUnavailableError,
    SolveTimeoutError,
)
from service.api.schemas import SlotUpdate
from service.api.slotfallback import Fallback, after_failure, after_infeasible
from service.api.tasks import cheap_slot
from service.api.wallclock import iso, planner_config
from service.feeds.clock import ClockConfig, Decide, Done, Selection, Wait, select_users
from service.feeds.roster import RosterFixes

log = logging.getLogger("skycast.wallclock")
#: A pass starts this long before a deadline (lease and session read beforehand; at
#: most a quarter of the session's lease), then sleeps to the deadline itself.
PREPARE_S = 0.25


def instance_name() -> str:
    """This process's name in the leases (host, pid and a random tail)."""
    return f"{socket.gethostname()[:32]}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


def slot_update(selection: Selection, slot: int) -> dict[str, Any]:
    """The decision's slot body (``SlotUpdate``'s shape, users named)."""
    return {
        "slot": slot,
        "groups": [
            {"name": g, "users": [{"name": u, "position_m": [e, n]} for u, (e, n) in users]}
            for g, users in selection.users.items()
        ],
    }


class WallScheduler:
    """Decides the deadlines of the wall sessions whose lease this instance holds.

    Parameters
    ----------
    state : AppState
    lease_s : float
        The longest lease (a session's is at most half its slot).
    poll_s : float
        How often the open sessions are listed and the leases renewed.
    """

    def __init__(self, state: AppState, lease_s: float, poll_s: float) -> None:
        self.state = state
        self.owner = instance_name()
        self.lease_s = lease_s
        self.poll_s = poll_s
        self.decided = 0
        #: commit time minus deadline of every slot decided here (the general path's: when
        #: :func:`online.decide_slot` returned, its answer built after the commit)
        self.late_s: list[float] = []
        #: when the deadline's fixes were in hand (read from the database) minus the
        #: deadline, of every slot decided here (the reading started at ``selected_at``)
        self.read_late_s: list[float] = []
        #: where each slot decided here spent its time after the deadline (s): ``read``
        #: the latest fixes, ``select`` the users and the slot's body, ``hop`` back to the
        #: loop, ``decide`` the solver and the commit (:func:`online.decide_slot`); and the
        #: reading thread's CPU time in the first two (``read_cpu``, ``select_cpu``: less
        #: distorted by a loaded host than the wall times).  A slot of the fast path
        #: (:mod:`service.api.wallslot`): ``read`` only what changed since the last look,
        #: ``select`` includes the body's digest, ``decide`` the solver in the thread,
        #: ``commit`` the insert and commit, ``hop`` after the commit back to the loop; with
        #: the CPU time of each (``*_cpu``)
        self.phases_s: list[dict[str, float]] = []
        #: the fixes of the sessions decided here on the fast path, kept between deadlines
        self._kept: dict[str, RosterFixes] = {}
        self._task: asyncio.Task[None] | None = None
        self._last_prune = 0.0
        self._failing: dict[str, int] = {}

    def start(self) -> WallScheduler:
        self._task = asyncio.get_running_loop().create_task(self._run(), name="wall-scheduler")
        return self

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task

    async def _run(self) -> None:
        while True:
            try:
                wake = await self.tick(time.time())
            except asyncio.CancelledError:
                raise
            except Exception:  # a database hiccup must not stop the clocks
                log.exception("wall scheduler tick failed")
                wake = time.time() + self.poll_s
            await asyncio.sleep(max(0.0, min(wake, time.time() + self.poll_s) - time.time()))

    async def tick(self, now_s: float) -> float:
        """One pass: renew leases, decide what is due; when to pass again (UNIX s)."""
        repo = self.state.repo
        wake = now_s + self.poll_s
        clocks = await asyncio.to_thread(repo.positions.open_clocks)
        for gone in set(self._kept) - {session_id for _, session_id in clocks}:
            del self._kept[gone]  # finished, or ended (by any replica)
        for session_pk, session_id in clocks:
            record = await asyncio.to_thread(repo.get_session, session_id)
            if record is None or record.status != "active" or "clock" not in record.config:
                continue
            config = ClockConfig.from_json(record.config["clock"])
            lease_s = min(self.lease_s, config.slot_s / 2)
            if not await asyncio.to_thread(repo.positions.hold, session_pk, self.owner, lease_s):
                self._kept.pop(session_id, None)
                continue
            clock = config.clock(record.slots)
            step = clock.step(record.last_slot, time.time())
            prepare_s = min(PREPARE_S, lease_s / 4)
            if isinstance(step, Wait) and step.until_s - time.time() <= prepare_s:
                # The lease is held and the session read: the last milliseconds are waited
                # out by the thread that reads the users (:meth:`_read_at`), so that they
                # are read at the deadline, not a loop wake-up and a thread hop after it.
                step = clock.step(record.last_slot, step.until_s)
            if isinstance(step, Done):
                self._kept.pop(session_id, None)
                await asyncio.to_thread(repo.positions.finish, session_pk, self.owner)
                continue
            if isinstance(step, Wait) and session_id not in self._kept:
                await self._keep(session_pk, session_id, record.config, config)
            if isinstance(step, Decide):
                await self._decide(session_id, record.config, config, step)
                step = config.clock(record.slots).step(step.slot, time.time())
            wake = min(wake, step.until_s - prepare_s) if isinstance(step, Wait) else time.time()
        if now_s - self._last_prune > 60.0:
            self._last_prune = now_s
            keep = self.state.settings.feed_history_per_user
            await asyncio.to_thread(repo.positions.prune, keep)
        return wake

    async def _decide(
        self, session_id: str, stored: dict[str, Any], config: ClockConfig, step: Decide
    ) -> None:
        if self._fast(session_id, stored, config):
            await self._decide_fast(session_id, stored, config, step)
            return
        groups = [str(g["name"]) for g in stored["groups"]]
        users = None if config.unknown_users is not None else sorted(config.roster)
        now_s, in_hand_s, built_s, cpu_s, selection, update = await asyncio.to_thread(
            self._read_at, config, groups, step, users
        )
        back_s = time.time()
        read_late_s = in_hand_s - step.deadline_s
        record = {
            "deadline": iso(step.deadline_s),
            "selected_at": iso(now_s),
            "late_s": round(now_s - step.deadline_s, 4),
            "used": selection.used,
            "absent": selection.absent,
        }
        if not await self._decide_with_fallback(session_id, stored, update, record):
            return
        self._decided(
            session_id,
            step,
            read_late_s,
            time.time(),
            {
                "read": in_hand_s - now_s,
                "select": built_s - in_hand_s,
                "hop": back_s - built_s,
                "decide": time.time() - back_s,
                "read_cpu": cpu_s[0],
                "select_cpu": cpu_s[1],
            },
        )

    def _decided(
        self,
        session_id: str,
        step: Decide,
        read_late_s: float,
        committed_s: float,
        phases: dict[str, float],
    ) -> None:
        self._failing.pop(session_id, None)
        self.decided += 1
        self.read_late_s.append(read_late_s)
        late_s = committed_s - step.deadline_s
        self.late_s.append(late_s)
        self.phases_s.append(phases)
        self.state.metrics.wall_decisions.inc()
        self.state.metrics.wall_decision_late_seconds.observe(max(0.0, late_s))

    async def _keep(
        self, session_pk: int, session_id: str, stored: dict[str, Any], config: ClockConfig
    ) -> None:
        """A session this replica now decides, on the fast path: its roster's fixes read,
        the solver's kernels loaded here and the commit's statements compiled, well before
        its deadline."""
        if not self._fast(session_id, stored, config):
            return
        groups = [str(g["name"]) for g in stored["groups"]]
        kept = RosterFixes(config, groups)
        await asyncio.to_thread(wallslot.warm, stored, kept)
        await asyncio.to_thread(wallslot.refresh, self.state, kept)
        await asyncio.to_thread(self.state.repo.positions.warm_wall_decision, session_pk)
        self._kept[session_id] = kept

    def _fast(self, session_id: str, stored: dict[str, Any], config: ClockConfig) -> bool:
        """Whether the session's deadlines take :mod:`service.api.wallslot`."""
        return (
            self.state.settings.wall_fast_path
            and config.unknown_users is None
            and not fleet_sessions.is_fleet(stored)
            and cheap_slot({"config": planner_config(stored), "users": []}, 1)
            and self.state.flights.live_for_session(session_id) is None
        )

    async def _decide_fast(
        self, session_id: str, stored: dict[str, Any], config: ClockConfig, step: Decide
    ) -> None:
        """The deadline in one thread (:func:`wallslot.decide_at`); what it hands back goes
        down the general path's ladder from where it stopped."""
        repo = self.state.repo
        known = repo.next_slot_state(session_id, step.slot)
        if known is None:  # not the next slot as known here: read before the deadline
            found = await asyncio.to_thread(repo.session_state, session_id, step.slot)
            if found is None or found[0].status != "active" or found[2] is not None:
                return  # ended, or decided elsewhere: the next pass sees it
            known = found[0], found[1]
        record, previous = known
        kept = self._kept.get(session_id)
        if kept is None:
            groups = [str(g["name"]) for g in stored["groups"]]
            kept = self._kept[session_id] = RosterFixes(config, groups)
        prepared = wallslot.Prepared(
            session_id, record.pk, stored, step.slot, step.deadline_s, previous
        )
        handed = await asyncio.to_thread(wallslot.decide_at, self.state, kept, prepared)
        back_s = time.time()
        t = handed.times
        if handed.kind == "decided":
            self.state.feed.publish(session_id)
            phases = {
                "read": t["read"] - t["read_at"],
                "select": t["select"] - t["read"],
                "decide": t["decide"] - t["select"],
                "commit": t["commit"] - t["decide"],
                "hop": back_s - t["commit"],
                **{f"{k}_cpu": t[f"{k}_cpu"] for k in ("read", "select", "decide", "commit")},
            }
            self._decided(session_id, step, t["read"] - step.deadline_s, t["commit"], phases)
            return
        if handed.kind in ("taken", "ended"):
            log.info("session %s slot %d not decided here: %s", session_id, step.slot, handed.kind)
            return
        fallback: Fallback | None = None
        if handed.kind in ("infeasible", "error"):
            exc = handed.error
            assert exc is not None
            if isinstance(exc, Infeasible):
                fallback = after_infeasible(stored, None, exc)
            else:
                fallback = after_failure(stored, None, "error", f"{type(exc).__name__}: {exc}")
            if fallback is None:
                self._not_decided(session_id, step.slot)
                return
        update = SlotUpdate.model_validate(handed.body)
        if not await self._decide_with_fallback(
            session_id, stored, update, handed.record, fallback
        ):
            return
        committed_s = time.time()
        phases = {
            "read": t["read"] - t["read_at"],
            "select": 0.0,
            "hop": 0.0,
            "decide": committed_s - back_s,
            "read_cpu": t["read_cpu"],
        }
        self._decided(session_id, step, t["read"] - step.deadline_s, committed_s, phases)

    def _read_at(
        self, config: ClockConfig, groups: list[str], step: Decide, users: list[str] | None
    ) -> tuple[float, float, float, tuple[float, float], Selection, SlotUpdate]:
        """In a worker thread: sleep to the deadline, read the latest fixes of ``users``
        (the roster, sorted before the deadline; None: every user's), select.

        ``(read_at_s, in_hand_s, built_s, (read_cpu_s, select_cpu_s), selection, update)``:
        when the read started (at or just after the deadline) and ended, when the body was
        built, this thread's CPU time in each, the fresh users by group, and the body.
        """
        time.sleep(max(0.0, step.deadline_s - time.time()))
        now_s = time.time()
        cpu0 = time.thread_time()
        fixes = self.state.repo.positions.latest(users)
        in_hand_s = time.time()
        cpu1 = time.thread_time()
        selection = select_users(fixes, config, groups, now_s)
        update = SlotUpdate.model_validate(slot_update(selection, step.slot))
        cpu2 = time.thread_time()
        return now_s, in_hand_s, time.time(), (cpu1 - cpu0, cpu2 - cpu1), selection, update

    async def _decide_with_fallback(
        self,
        session_id: str,
        stored: dict[str, Any],
        update: SlotUpdate,
        record: dict[str, Any],
        fallback: Fallback | None = None,
    ) -> bool:
        """Decide the slot, down the ladder of :mod:`service.api.slotfallback` on failure
        (from ``fallback``'s rung: the fast path's failure).

        False when it is not decided here: another replica decided it, the session ended,
        the solver pool is unavailable, or even the skip failed (then the next pass tries
        again, logged once per slot).
        """
        # Each failure moves one rung down: at most one waiver per group, then a skip.
        for _ in range(len(stored["groups"]) + 3):
            try:
                await online.decide_slot(
                    self.state, session_id, update, clock_record=record, fallback=fallback
                )
            except ConflictError as exc:
                log.info("session %s slot %d: %s (another replica)", session_id, update.slot, exc)
                return False
            except (NotFoundError, ServiceUnavailableError) as exc:
                log.info("session %s slot %d not decided: %s", session_id, update.slot, exc)
                return False
            except Infeasible as exc:
                fallback = after_infeasible(stored, fallback, exc)
            except SolveTimeoutError as exc:
                fallback = after_failure(stored, fallback, "timeout", str(exc))
            except Exception as exc:  # a solver or worker error: skip the slot, say why
                fallback = after_failure(stored, fallback, "error", f"{type(exc).__name__}: {exc}")
            else:
                if fallback is not None:
                    self.state.metrics.wall_fallbacks.labels(fallback.kind, fallback.reason).inc()
                    log.warning(
                        "session %s slot %d %s (%s): %s",
                        session_id,
                        update.slot,
                        fallback.kind,
                        fallback.reason,
                        fallback.detail,
                    )
                return True
            if fallback is None:
                break
        self._not_decided(session_id, update.slot)
        return False

    def _not_decided(self, session_id: str, slot: int) -> None:
        if self._failing.get(session_id) != slot:  # logged once per slot
            self._failing[session_id] = slot
            log.error(
                "session %s slot %d not decided, not even skipped (retried on each pass)",
                session_id,
                slot,
            )
