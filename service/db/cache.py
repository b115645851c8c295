"""What never changes once stored: a session's configuration and its decided slots.

A session's ``config``, ``slots`` and ``created_at`` are written once, and a
decision row is never updated (``(session, slot)`` is unique; rows are
append-only), so a copy kept in memory is never stale: a replica that did not
see a decision simply lacks it and reads it from the database.  Everything
that does change -- a session's status, which slot is the last decided -- is
read from the database on every request.  The cache only saves the reads and
the JSON decoding of what the request already knows; it decides nothing, so
a decision is never lost or made twice by it, and any replica can take over
any session.

The least recently used sessions are forgotten beyond ``max_sessions``.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

from service.db.records import DecisionRecord

MAX_SESSIONS = 256


@dataclass
class CachedSession:
    """The fixed part of a session and the decisions known here.

    ``config`` is shared by every reader: treat it as read-only.
    ``through`` is the last slot such that slots 1..through are all known.
    """

    id: str
    config: dict[str, Any]
    slots: int
    created_at: datetime
    decisions: dict[int, DecisionRecord] = field(default_factory=dict)
    through: int = 0
    #: Ended by this process (another replica's end is seen by the write's status check).
    ended: bool = False


class SessionCache:
    """Thread-safe LRU of :class:`CachedSession` by session ``pk``.

    Parameters
    ----------
    max_sessions : int
    """

    def __init__(self, max_sessions: int = MAX_SESSIONS) -> None:
        self.max_sessions = max_sessions
        self._lock = threading.Lock()
        self._sessions: OrderedDict[int, CachedSession] = OrderedDict()
        self._pk_of: dict[str, int] = {}

    def session(self, pk: int, session_id: str) -> CachedSession | None:
        """The cached session ``pk`` (None when not cached, or cached under another id)."""
        with self._lock:
            entry = self._sessions.get(pk)
            if entry is None or entry.id != session_id:
                return None
            self._sessions.move_to_end(pk)
            return entry

    def put(
        self, pk: int, session_id: str, config: dict[str, Any], slots: int, created_at: datetime
    ) -> CachedSession:
        """Remember a session's fixed part (a new entry replaces an entry of another id)."""
        with self._lock:
            entry = self._sessions.get(pk)
            if entry is None or entry.id != session_id:
                if entry is not None:
                    self._pk_of.pop(entry.id, None)
                entry = CachedSession(session_id, config, slots, created_at)
                self._sessions[pk] = entry
                self._pk_of[session_id] = pk
            self._sessions.move_to_end(pk)
            while len(self._sessions) > self.max_sessions:
                _, gone = self._sessions.popitem(last=False)
                self._pk_of.pop(gone.id, None)
            return entry

    def next_slot(
        self, session_id: str, slot: int
    ) -> tuple[int, CachedSession, DecisionRecord | None] | None:
        """``(pk, session, decision of slot - 1)`` when ``slot`` is the next slot as known here.

        That is: the session is cached and not ended here, ``slot`` exists, slot ``slot - 1``
        is known decided (or ``slot`` is 1) and ``slot`` is not known decided.  Whether
        another replica decided ``slot`` meanwhile is for the write to find out (the unique
        ``(session, slot)``), whether the session was ended elsewhere too (its status check).
        """
        with self._lock:
            pk = self._pk_of.get(session_id)
            entry = self._sessions.get(pk) if pk is not None else None
            if pk is None or entry is None or entry.id != session_id or entry.ended:
                return None
            if not 1 <= slot <= entry.slots or slot in entry.decisions:
                return None
            previous = entry.decisions.get(slot - 1)
            if slot > 1 and previous is None:
                return None
            self._sessions.move_to_end(pk)
            return pk, entry, previous

    def ended(self, session_id: str) -> None:
        """Session ``session_id`` was ended here: its slots take the reading path again."""
        with self._lock:
            pk = self._pk_of.get(session_id)
            entry = self._sessions.get(pk) if pk is not None else None
            if entry is not None and entry.id == session_id:
                entry.ended = True

    def add(self, pk: int, records: Iterable[DecisionRecord]) -> None:
        """Remember stored decisions of session ``pk`` (ignored when it is not cached)."""
        with self._lock:
            entry = self._sessions.get(pk)
            if entry is None:
                return
            for record in records:
                entry.decisions[record.slot] = record
            while entry.through + 1 in entry.decisions:
                entry.through += 1

    def decision(self, pk: int, slot: int) -> DecisionRecord | None:
        """The decision of ``slot``, if known here."""
        with self._lock:
            entry = self._sessions.get(pk)
            return entry.decisions.get(slot) if entry is not None else None

    def through(self, pk: int) -> int:
        """The last slot up to which every decision is known here (0: none)."""
        with self._lock:
            entry = self._sessions.get(pk)
            return entry.through if entry is not None else 0

    def decisions(self, pk: int, after_slot: int, through_slot: int) -> list[DecisionRecord]:
        """The known decisions of slots ``after_slot + 1 .. through_slot``, in slot order.

        Complete when ``through_slot <= through(pk)``; shorter when the session
        was forgotten meanwhile (callers check the length).
        """
        with self._lock:
            entry = self._sessions.get(pk)
            if entry is None or entry.through < through_slot:
                return []
            return [entry.decisions[n] for n in range(after_slot + 1, through_slot + 1)]

    def forget(self, pk: int) -> None:
        """Drop session ``pk`` (it has ended here)."""
        with self._lock:
            gone = self._sessions.pop(pk, None)
            if gone is not None:
                self._pk_of.pop(gone.id, None)
