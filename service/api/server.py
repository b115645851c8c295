"""Running the app under uvicorn: in the foreground (``skycast serve``) or in a thread.

The thread form serves the demo, the benchmark and the tests.

Both bind the listening socket first, so port 0 works and the real port is
known before the first request; both print or expose the base URL only once
the lifespan (database, solver processes) has started.
"""

from __future__ import annotations

import asyncio
import logging
import re
import signal
import socket
import threading
import time
from collections.abc import Callable
from types import TracebackType

import uvicorn
from fastapi import FastAPI

SERVER_START_TIMEOUT_S = 120.0
_TOKEN_IN_QUERY = re.compile(r"(?i)(\btoken=)[^&\s\"]+")


class RedactTokens(logging.Filter):
    """Hide ``?token=...`` (the WebSocket's query-string token) in uvicorn's log lines."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(
                _TOKEN_IN_QUERY.sub(r"\1***", a) if isinstance(a, str) else a for a in record.args
            )
        if isinstance(record.msg, str):
            record.msg = _TOKEN_IN_QUERY.sub(r"\1***", record.msg)
        return True


def install_log_redaction() -> None:
    """Attach :class:`RedactTokens` to uvicorn's loggers (idempotent)."""
    for name in ("uvicorn.access", "uvicorn.error"):
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactTokens) for f in logger.filters):
            logger.addFilter(RedactTokens())


def bind(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host:port`` (``port`` 0: any free port)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # proto must be IPPROTO_TCP, not 0: asyncio sets TCP_NODELAY only on such sockets, and
    # without it a response written in two parts waits ~40 ms for the peer's delayed ACK.
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(2048)
    sock.set_inheritable(True)
    return sock


def base_url(sock: socket.socket) -> str:
    """``http://HOST:PORT`` of a bound socket."""
    host, port = sock.getsockname()[:2]
    return f"http://[{host}]:{port}" if ":" in host else f"http://{host}:{port}"


#: Seconds in-flight requests get to finish after SIGINT/SIGTERM before they are cancelled.
GRACEFUL_SHUTDOWN_S = 5


class QuietServer(uvicorn.Server):
    """uvicorn's server, stopping on SIGINT or SIGTERM and then returning normally.

    uvicorn re-raises the signal after its graceful shutdown, which turns an
    orderly stop into exit 130 (Ctrl-C) or death by SIGTERM; here the stop is the
    expected way out and ``skycast serve`` exits 0.  A second Ctrl-C still forces it.
    """

    def handle_exit(self, sig: int, frame: object) -> None:
        if self.should_exit and sig == signal.SIGINT:
            self.force_exit = True
        else:
            self.should_exit = True

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        """uvicorn's shutdown; just before its grace ends, solves still running get 503.

        uvicorn cancels requests still running when the grace is over (logging a
        traceback each); a solve that would not finish is answered first instead:
        503 ``unavailable``, "the service is stopping; retry".
        """
        loop = asyncio.get_running_loop()
        handle = loop.call_later(max(0.0, GRACEFUL_SHUTDOWN_S - 1.0), self._abort_solves)
        try:
            await super().shutdown(sockets)
        finally:
            handle.cancel()

    def _abort_solves(self) -> None:
        state = getattr(getattr(self.config.app, "state", None), "skycast", None)
        for pool in (getattr(state, "plan_pool", None), getattr(state, "slot_pool", None)):
            abort = getattr(pool, "abort", None)
            if callable(abort):
                abort("the service is stopping; retry")


def make_server(
    app: FastAPI,
    log_level: str = "warning",
    ws_max_size: int = 16 * 2**20,
    root_path: str = "",
    loop: str = "auto",
) -> uvicorn.Server:
    """A uvicorn server for ``app`` (no signal handlers when run off the main thread).

    ``root_path`` is the path prefix a reverse proxy serves the app under (and strips);
    ``loop`` the event loop :func:`serve_forever` runs (uvicorn's ``auto``: uvloop when
    installed).
    """
    install_log_redaction()
    config = uvicorn.Config(
        app,
        loop=loop,
        root_path=root_path,
        log_level=log_level,
        ws_max_size=ws_max_size,
        lifespan="on",
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
    )
    return QuietServer(config)


def serve_forever(
    app: FastAPI,
    sock: socket.socket,
    on_started: Callable[[str], None],
    log_level: str = "info",
    root_path: str = "",
    loop: str = "auto",
) -> None:
    """Serve on ``sock`` until SIGINT/SIGTERM; call ``on_started(url)`` once up.

    Issue 24: on the event loop uvicorn itself would run (``loop``, ``SKYCAST_EVENT_LOOP``:
    uvloop when installed, about half the loop's own cost per request).
    """
    server = make_server(app, log_level, root_path=root_path, loop=loop)

    async def main() -> None:
        task = asyncio.create_task(server.serve(sockets=[sock]))
        while not server.started and not task.done():
            await asyncio.sleep(0.05)
        if server.started:
            on_started(base_url(sock))
        await task

    with asyncio.Runner(loop_factory=server.config.get_loop_factory()) as runner:
        runner.run(main())


class ServerThread:
    """Serve ``app`` on a loopback port in a background thread.

    Parameters
    ----------
    app : FastAPI
    host : str
    port : int
        0 (the default) picks a free port; read :attr:`url`.
    """

    def __init__(
        self, app: FastAPI, host: str = "127.0.0.1", port: int = 0, log_level: str = "warning"
    ) -> None:
        self.app = app
        self.sock = bind(host, port)
        self.url = base_url(self.sock)
        self.server = make_server(app, log_level)
        self._thread = threading.Thread(target=self._run, name="uvicorn", daemon=True)
        self._error: BaseException | None = None

    def _run(self) -> None:
        try:
            asyncio.run(self.server.serve(sockets=[self.sock]))
        except BaseException as exc:  # reported by start()
            self._error = exc

    def start(self, timeout_s: float = SERVER_START_TIMEOUT_S) -> ServerThread:
        """Start and wait until the lifespan has run (bounded)."""
        self._thread.start()
        end = time.monotonic() + timeout_s
        while not self.server.started:
            if self._error is not None or not self._thread.is_alive():
                raise RuntimeError(f"server failed to start: {self._error!r}")
            if time.monotonic() > end:
                self.stop()
                raise RuntimeError(f"server did not start within {timeout_s:g} s")
            time.sleep(0.02)
        return self

    def stop(self, timeout_s: float = 15.0) -> None:
        """Ask uvicorn to exit and join the thread (bounded)."""
        self.server.should_exit = True
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        if self._thread.is_alive():
            self.server.force_exit = True
            self._thread.join(5.0)
        self.sock.close()

    def __enter__(self) -> ServerThread:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
