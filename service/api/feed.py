"""In-process wake-ups for the watchers of a session's event feed.

The feed itself reads the database (the decisions are committed there before
they are answered), so a watcher sees every decision whichever replica made
it.  This only makes it prompt: a decision stored by this process wakes its
watchers at once; decisions stored by other replicas are found by the
watcher's periodic read (``GET /v1/sessions/{id}/events``, ``POLL_S``).
Everything here runs on the event loop, so no lock is needed.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from contextlib import contextmanager


class SessionFeed:
    """Named sets of :class:`asyncio.Event`, one per open watcher of a session."""

    def __init__(self) -> None:
        self._waiters: dict[str, set[asyncio.Event]] = {}

    @contextmanager
    def subscribe(self, session_id: str) -> Iterator[asyncio.Event]:
        """An event that :meth:`publish` sets, for as long as the block runs."""
        event = asyncio.Event()
        self._waiters.setdefault(session_id, set()).add(event)
        try:
            yield event
        finally:
            waiters = self._waiters.get(session_id)
            if waiters is not None:
                waiters.discard(event)
                if not waiters:
                    del self._waiters[session_id]

    def publish(self, session_id: str) -> None:
        """Wake every watcher of ``session_id`` (a decision was stored or it ended)."""
        for event in self._waiters.get(session_id, ()):
            event.set()

    def watchers(self, session_id: str) -> int:
        """How many watchers of ``session_id`` are open."""
        return len(self._waiters.get(session_id, ()))
