"""Group commit of slot decisions (issue 24 section 5): one writer thread, one transaction
for every decision that is waiting when it is free.

On PostgreSQL a decision's own transaction costs about a millisecond and a half of this
process's CPU (the driver's round trips: begin, insert, status read, commit) and a flush of
the server's log; under many sessions at once the decisions queue anyway, so the writer
takes all that wait (up to :data:`MAX_BATCH`) and commits them together.  Each decision's
outcome is its own (stored, slot taken by another writer, session ended), exactly as if it
had been written alone (:meth:`service.db.repository.Repository.add_decisions`).  On
PostgreSQL the batch is one statement in autocommit on a pool of its own without the
pre-ping: one round trip a batch (a connection found dead retries the batch once).
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

from service.db.records import DecisionRecord

log = logging.getLogger("skycast.db.writer")

#: The most decisions in one transaction.
MAX_BATCH = 64


@dataclass
class PendingDecision:
    """A decision waiting for the writer, and where its outcome goes."""

    session_pk: int
    body: dict[str, Any]
    record: DecisionRecord
    outcome: Future[bool | None] = field(default_factory=Future)


#: Writes a batch in one transaction; per decision True (stored), False (the session was
#: ended) or None (the slot was taken).
WriteBatch = Callable[[Sequence[PendingDecision]], list[bool | None]]


class DecisionWriter:
    """The writer thread (started by the first :meth:`submit`).

    Parameters
    ----------
    write : WriteBatch
    """

    def __init__(self, write: WriteBatch) -> None:
        self._write = write
        self._queue: queue.SimpleQueue[PendingDecision | None] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._closed = False

    def submit(
        self, session_pk: int, body: dict[str, Any], record: DecisionRecord
    ) -> Future[bool | None]:
        """Queue a decision; its future gives the outcome (or the database's error)."""
        pending = PendingDecision(session_pk, body, record)
        with self._lock:
            if self._closed:
                raise RuntimeError("the decision writer is closed")
            if self._thread is None:
                self._thread = threading.Thread(
                    target=self._run, name="skycast-decision-writer", daemon=True
                )
                self._thread.start()
            self._queue.put(pending)
        return pending.outcome

    def close(self, timeout_s: float = 10.0) -> None:
        """Write what is queued, then stop the thread (bounded)."""
        with self._lock:
            self._closed = True
            thread = self._thread
        if thread is not None:
            self._queue.put(None)
            thread.join(timeout_s)

    def _run(self) -> None:
        stop = False
        while not stop:
            first = self._queue.get()
            batch: list[PendingDecision] = []
            if first is None:
                stop = True
            else:
                batch.append(first)
            while len(batch) < MAX_BATCH and not stop:
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    break
                if item is None:
                    stop = True
                else:
                    batch.append(item)
            if batch:
                self._commit(batch)

    def _commit(self, batch: list[PendingDecision]) -> None:
        # A waiter that gave up (its request was cancelled) is still written, as a write
        # in a thread would be; only its answer has nobody to go to.
        waiting = [p.outcome.set_running_or_notify_cancel() for p in batch]
        try:
            outcomes = self._write(batch)
        except BaseException as exc:  # every waiter gets the error (a 503 to retry)
            for pending, live in zip(batch, waiting, strict=True):
                if live:
                    pending.outcome.set_exception(exc)
            if not isinstance(exc, Exception):
                raise
            log.warning("a batch of %d decisions failed: %r", len(batch), exc)
            return
        for pending, live, outcome in zip(batch, waiting, outcomes, strict=True):
            if live:
                pending.outcome.set_result(outcome)
