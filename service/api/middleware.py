"""Pure ASGI middleware: request latency metrics, the body size limit and the body media type.

Pure ASGI (not ``BaseHTTPMiddleware``) so that nothing buffers bodies and
WebSocket connections pass straight through.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable

from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.api.metrics import Metrics


class MetricsMiddleware:
    """Observe every HTTP request in ``skycast_http_request_duration_seconds``."""

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics
        # Each label set's child, looked up once (``labels()`` costs tens of microseconds,
        # on every request otherwise; issue 24).
        self._observers: dict[tuple[str, str, str], Callable[[float], None]] = {}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        status = 500

        async def send_wrapper(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            route = scope.get("route")
            template = getattr(route, "path", None) or "unmatched"
            key = (scope["method"], template, str(status))
            observe = self._observers.get(key)
            if observe is None:
                observe = self._observers[key] = self.metrics.request_seconds.labels(*key).observe
            observe(time.perf_counter() - started)


class BodyTooLarge(HTTPException):
    """Raised from ``receive`` past the limit.

    An HTTPException, so that FastAPI's body parser re-raises it unchanged.
    """

    def __init__(self, limit: int) -> None:
        super().__init__(413, detail=_detail(limit))


def _detail(limit: int) -> str:
    return f"request body exceeds the limit of {limit} bytes (SKYCAST_MAX_BODY_BYTES)"


class BodyLimitMiddleware:
    """Answer 413 to HTTP requests whose body exceeds ``limit()`` bytes.

    A ``Content-Length`` over the limit is refused before reading; a chunked
    body is counted as it arrives and cut off at the limit.
    """

    def __init__(self, app: ASGIApp, limit: Callable[[], int]) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.limit()
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = 0
                if declared > limit:
                    await _reject(send, limit)
                    return
        seen = 0
        started = False

        async def limited_receive() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise BodyTooLarge(limit)
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except BodyTooLarge:
            if not started:
                await _reject(send, limit)


def is_json_media_type(value: str) -> bool:
    """``application/json`` or ``application/<something>+json`` (parameters ignored)."""
    media = value.split(";", 1)[0].strip().lower()
    return media == "application/json" or (
        media.startswith("application/") and media.endswith("+json")
    )


class JsonBodyMiddleware:
    """Answer 415 to an HTTP request under ``prefix`` whose body is not declared JSON.

    A body sent without ``Content-Type: application/json`` (curl's ``--data`` alone
    says ``application/x-www-form-urlencoded``) would otherwise be validated as
    bytes and answered with a puzzling "valid dictionary" error.  Requests without
    a body (``Content-Length: 0`` or none) pass.  Paths under ``exempt`` (the position
    feeds, which real phone apps post to as forms) pass too.
    """

    def __init__(
        self, app: ASGIApp, prefix: str = "/v1/", exempt: tuple[str, ...] = ("/v1/feeds/",)
    ) -> None:
        self.app = app
        self.prefix = prefix
        self.exempt = exempt

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        path = str(scope.get("path", ""))
        if (
            scope["type"] != "http"
            or not path.startswith(self.prefix)
            or path.startswith(self.exempt)
        ):
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers", ()))
        length = headers.get(b"content-length", b"").strip()
        has_body = b"transfer-encoding" in headers or (length not in (b"", b"0"))
        declared = headers.get(b"content-type", b"").decode("latin-1")
        if has_body and not is_json_media_type(declared):
            got = f"Content-Type {declared!r}" if declared else "no Content-Type"
            detail = (
                f"the request body must be JSON sent with Content-Type: application/json "
                f"(got {got}); with curl add -H 'Content-Type: application/json'"
            )
            await _send_json(send, 415, {"error": "unsupported_media_type", "detail": detail})
            return
        await self.app(scope, receive, send)


async def _reject(send: Send, limit: int) -> None:
    await _send_json(send, 413, {"error": "payload_too_large", "detail": _detail(limit)})


async def _send_json(send: Send, status: int, document: dict[str, str]) -> None:
    body = json.dumps(document).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})
