"""A pool of solver processes driven from the event loop, with killable time limits.

``concurrent.futures.ProcessPoolExecutor`` cannot stop a running task, so a
plan that exceeds its time limit would keep a core busy after its 504.  Here
each worker is one process (``python -m service.api.tasks FD``, a fresh
interpreter that does not re-import the parent's ``__main__`` as
multiprocessing's ``spawn`` would) with its own socket: the event loop sends a
task, watches the socket with ``add_reader`` (no thread is parked per
request), and on timeout kills exactly that process and starts a fresh one.
A worker that dies before it is ready is replaced at most
``MAX_START_FAILURES`` times in a row, so a broken install cannot fork-loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any

from service.api.errors import ServiceUnavailableError, SolveTimeoutError
from service.api.tasks import TASKS, decode_error, encode_error

log = logging.getLogger("skycast.workers")
READY_TIMEOUT_S = 120.0
MAX_START_FAILURES = 3
#: How long a killed worker is waited for (in a thread) before it is left to the OS.
REAP_TIMEOUT_S = 1.0
#: A task the pool's ``inline`` rule names cheap runs in this process only once a trial run
#: here (which also loads the planner's kernels, off the event loop) took at most this long.
INLINE_BUDGET_S = 0.005


def _reap(process: subprocess.Popen[bytes]) -> None:
    """Wait for a killed worker (off the event loop), so that it leaves no zombie."""
    with contextlib.suppress(subprocess.TimeoutExpired):
        process.wait(timeout=REAP_TIMEOUT_S)


@dataclass(eq=False)
class _Worker:
    process: subprocess.Popen[bytes]
    conn: Connection
    ready: asyncio.Future[None]
    reply: asyncio.Future[tuple[str, Any]] | None = None
    started: float = field(default_factory=time.monotonic)


class WorkerPool:
    """``size`` worker processes running :mod:`service.api.tasks`.

    Parameters
    ----------
    name : str
        Used in process names and messages (``"plan"``, ``"slot"``).
    size : int
        Number of processes.
    nice : int
        Added to the workers' scheduling niceness: long plans at a lower
        priority leave the CPU to the event loop (and to slot decisions)
        whenever those wake up, on a machine with as many cores as solvers.
    inline : callable, optional
        ``inline(task, payload)``: whether the task is known to be cheap (issue 24: a greedy
        slot takes well under a millisecond, less than the hop to a worker and back).  Such
        a task runs in this process, on the caller's thread, with its errors passed through
        the same encoding as a worker's; the first one goes to a worker while a thread here
        tries it once (loading the planner's kernels), and tasks stay in workers if that
        trial took more than :data:`INLINE_BUDGET_S`.
    """

    def __init__(
        self,
        name: str,
        size: int,
        nice: int = 0,
        inline: Callable[[str, Any], bool] | None = None,
    ) -> None:
        self.name = name
        self.size = size
        self.nice = nice
        self.inline = inline
        self._inline_state = "cold"  # then "trying", and "on" or "off"
        self._idle: asyncio.Queue[_Worker] = asyncio.Queue()
        self._workers: set[_Worker] = set()
        self._closed = False
        self._aborted: str | None = None
        self._waiting: set[asyncio.Future[_Worker]] = set()
        self._start_failures = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._reapers: set[asyncio.Future[None]] = set()

    # -- lifecycle ---------------------------------------------------------------
    async def start(self, wait: bool = True) -> None:
        """Spawn the processes; with ``wait``, until each has imported the planner."""
        self._loop = asyncio.get_running_loop()
        workers = [await asyncio.to_thread(self._spawn) for _ in range(self.size)]
        for worker in workers:
            self._watch(worker)
        if wait:
            await self.wait_ready()

    async def wait_ready(self, timeout_s: float = READY_TIMEOUT_S) -> None:
        """Wait until every current worker reported ready (bounded)."""
        pending = [w.ready for w in self._workers if not w.ready.done()]
        if pending:
            await asyncio.wait_for(asyncio.gather(*pending, return_exceptions=True), timeout_s)

    @property
    def ready_count(self) -> int:
        """Workers that finished starting and are alive."""
        return sum(
            1
            for w in self._workers
            if w.ready.done() and not w.ready.cancelled() and w.ready.exception() is None
        )

    def _spawn(self) -> _Worker:
        ours, theirs = socket.socketpair()
        try:
            process = subprocess.Popen(
                [sys.executable, "-m", "service.api.tasks", str(theirs.fileno()), str(self.nice)],
                pass_fds=(theirs.fileno(),),
                stdin=subprocess.DEVNULL,
                close_fds=True,
                # Its own process group: a Ctrl-C in the terminal reaches the service,
                # which stops its workers itself (they are told, not found dead).
                process_group=0,
            )
        finally:
            theirs.close()
        assert self._loop is not None
        conn = Connection(ours.detach())
        return _Worker(process=process, conn=conn, ready=self._loop.create_future())

    def _watch(self, worker: _Worker) -> None:
        assert self._loop is not None
        self._workers.add(worker)
        self._loop.add_reader(worker.conn.fileno(), self._on_readable, worker)

    def _on_readable(self, worker: _Worker) -> None:
        try:
            kind, payload = worker.conn.recv()
        except (EOFError, OSError) as exc:
            if self._closed:
                self._retire(worker)
                return
            was_ready = worker.ready.done()
            self._retire(worker, ServiceUnavailableError(f"{self.name} worker exited unexpectedly"))
            log.warning("%s worker %s died: %r", self.name, worker.process.pid, exc)
            self._start_failures = 0 if was_ready else self._start_failures + 1
            if self._start_failures < MAX_START_FAILURES:
                self._replace()
            else:
                log.error("%s workers keep dying while starting; not restarting", self.name)
            return
        if kind == "ready":
            if not worker.ready.done():
                self._start_failures = 0
                worker.ready.set_result(None)
                self._idle.put_nowait(worker)
            return
        if worker.reply is not None and not worker.reply.done():
            worker.reply.set_result((kind, payload))

    def _retire(self, worker: _Worker, error: Exception | None = None) -> None:
        if worker not in self._workers:
            return
        self._workers.discard(worker)
        assert self._loop is not None
        with contextlib.suppress(ValueError, OSError):
            self._loop.remove_reader(worker.conn.fileno())
        for future in (worker.ready, worker.reply):
            if future is not None and not future.done():
                future.set_exception(
                    error or ServiceUnavailableError(f"{self.name} worker stopped")
                )
                future.exception()  # mark retrieved
        with contextlib.suppress(OSError):
            worker.conn.close()
        if worker.process.poll() is None:
            worker.process.kill()
        if worker.process.poll() is None:
            # Reaped in a thread: this runs on the event loop (a timeout's finally, a
            # reader callback), and a killed process under load can take a while to go.
            reaper = self._loop.run_in_executor(None, _reap, worker.process)
            self._reapers.add(reaper)
            reaper.add_done_callback(self._reapers.discard)

    def _replace(self) -> None:
        if self._closed:
            return
        worker = self._spawn()
        self._watch(worker)

    def abort(self, reason: str) -> None:
        """Fail every queued and running task with 503 ``reason`` (shutdown past its grace).

        Their requests are answered (503, retry) instead of being cancelled mid-flight;
        the processes are stopped by :meth:`close`, and no new task is accepted.
        """
        self._aborted = reason
        for getter in list(self._waiting):
            getter.cancel()
        for worker in self._workers:
            if worker.reply is not None and not worker.reply.done():
                worker.reply.set_exception(ServiceUnavailableError(reason))

    async def close(self) -> None:
        """Stop every process (running tasks are abandoned)."""
        self._closed = True
        for worker in list(self._workers):
            with contextlib.suppress(OSError, ValueError):
                worker.conn.send(None)
        deadline = time.monotonic() + 2.0
        for worker in list(self._workers):
            with contextlib.suppress(subprocess.TimeoutExpired):
                await asyncio.to_thread(worker.process.wait, max(0.01, deadline - time.monotonic()))
            self._retire(worker)
        if self._reapers:  # killed workers still being reaped (bounded by REAP_TIMEOUT_S)
            await asyncio.wait(list(self._reapers), timeout=REAP_TIMEOUT_S + 1.0)

    @property
    def inline_state(self) -> str:
        """``cold`` (no cheap task seen), ``trying``, ``on`` or ``off`` (see ``inline``)."""
        return self._inline_state

    # -- running tasks -----------------------------------------------------------
    async def try_inline(self, task: str, payload: Any) -> str:
        """Issue 24: the in-process trial of ``inline`` now, on ``payload`` (a sample cheap
        task, in a thread), instead of at the first cheap task; the state it leaves.

        The trial loads the planner's kernels into this process: done before the service
        answers (from the lifespan), that load does not compete with the first slots.
        """
        if self.inline is None or self._inline_state != "cold" or not self.inline(task, payload):
            return self._inline_state
        self._inline_state = "trying"
        await asyncio.to_thread(self._try_inline, task, payload)
        return self._inline_state

    def _runs_inline(self, task: str, payload: Any) -> bool:
        if self.inline is None or self._inline_state == "off" or not self.inline(task, payload):
            return False
        if self._inline_state == "cold":
            self._inline_state = "trying"
            threading.Thread(
                target=self._try_inline, args=(task, payload), name=f"{self.name}-inline",
                daemon=True,
            ).start()  # fmt: skip
        return self._inline_state == "on"

    def _try_inline(self, task: str, payload: Any) -> None:
        """Run ``task`` here twice (the first loads kernels); inline from now on if the
        second took at most :data:`INLINE_BUDGET_S` of CPU."""
        took = 0.0
        for _ in range(2):
            started = time.thread_time()
            with contextlib.suppress(Exception):  # a planner error is an answer too
                TASKS[task](payload)
            took = time.thread_time() - started
        self._inline_state = "on" if took <= INLINE_BUDGET_S else "off"
        log.info("%s tasks in process: %s (%.2f ms)", self.name, self._inline_state, 1e3 * took)

    async def run(self, task: str, payload: Any, timeout_s: float) -> Any:
        """Run ``task`` on an idle worker within ``timeout_s`` (waiting for a worker included).

        Raises
        ------
        SolveTimeoutError
            Past the limit; a running task's process is killed and replaced.
        ServiceUnavailableError
            The pool is closed or its worker died.
        Exception
            The task's own error, rebuilt by :func:`~service.api.tasks.decode_error`.
        """
        if self._closed or self._aborted is not None:
            raise ServiceUnavailableError(self._aborted or f"the {self.name} pool is shut down")
        if self._runs_inline(task, payload):
            try:
                return TASKS[task](payload)
            except Exception as exc:  # as a worker would answer it
                raise decode_error(*encode_error(exc)) from None
        started = time.monotonic()
        getter = asyncio.ensure_future(self._idle.get())
        self._waiting.add(getter)
        try:
            worker = await asyncio.wait_for(getter, timeout_s)
        except TimeoutError:
            raise SolveTimeoutError(self.name, timeout_s, queued=True) from None
        except asyncio.CancelledError:
            if self._aborted is not None and getter.cancelled():
                raise ServiceUnavailableError(self._aborted) from None
            raise
        finally:
            self._waiting.discard(getter)
        if worker not in self._workers:  # retired while idle: take the next one
            return await self.run(
                task, payload, max(0.001, timeout_s - (time.monotonic() - started))
            )
        assert self._loop is not None
        worker.reply = self._loop.create_future()
        healthy = False
        try:
            worker.conn.send((task, payload))
            left = max(0.001, timeout_s - (time.monotonic() - started))
            kind, result = await asyncio.wait_for(asyncio.shield(worker.reply), left)
            healthy = True
        except TimeoutError:
            raise SolveTimeoutError(self.name, timeout_s, queued=False) from None
        except (BrokenPipeError, OSError) as exc:
            raise ServiceUnavailableError(f"{self.name} worker unavailable") from exc
        finally:
            worker.reply = None
            if healthy:
                self._idle.put_nowait(worker)
            elif worker in self._workers:
                # Timed out, cancelled or broken: the process may still be computing.
                self._retire(worker)
                if self._aborted is None:
                    self._replace()
        if kind == "ok":
            return result
        raise decode_error(*result)
