"""Issue 24: ``POST /v1/sessions/{id}/slots`` answered without FastAPI's per-request work.

A slot update is the service's hottest request, and most of its CPU on the event loop
was FastAPI's, not the decision's: routing over every route, dependency injection, the
body's validation through FastAPI's field machinery, the response model's validation
and serialisation, and two more middleware layers (about a millisecond per slot).
:class:`SlotFastPath`, the innermost middleware (the metrics, body limit, media type and
CORS middleware still wrap it), answers the common case itself with the route's own
parts: the same token rule, :class:`~service.api.schemas.SlotUpdate`'s validation,
:func:`~service.api.online.decide_slot`, the response model's serialisation and the
application's exception handlers, so the answer is the route's to the byte.

Anything unusual goes to the FastAPI route untouched (the body it has read replayed):
a query string, an ``Authorization`` header other than ``Bearer <token>``, a body that
is not JSON or not a valid slot update, a service that is starting, a ``root_path``.
The route then answers as it always has (401, 422 naming the field, 503), so no error
body is produced twice.  ``SKYCAST_SLOT_FAST_PATH=0`` sends every request to the route.
"""

from __future__ import annotations

import json
import re
from hmac import compare_digest
from typing import Any

from fastapi.routing import APIRoute
from pydantic import TypeAdapter, ValidationError
from starlette.requests import Request
from starlette.responses import Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.api import online
from service.api.deps import AppState
from service.api.schemas import SlotDecisionOut, SlotUpdate

#: The route's path, as Starlette matches ``{session_id}`` (one segment, any characters).
SLOT_PATH = re.compile(r"/v1/sessions/([^/]+)/slots")
SLOT_TEMPLATE = "/v1/sessions/{session_id}/slots"
_ANSWER = TypeAdapter(SlotDecisionOut)


def slot_route(routes: list[Any]) -> APIRoute:
    """The FastAPI route of ``POST /v1/sessions/{session_id}/slots`` among ``routes``."""
    for route in routes:
        if (
            isinstance(route, APIRoute)
            and route.path == SLOT_TEMPLATE
            and "POST" in (route.methods or ())
        ):
            return route
    raise LookupError(SLOT_TEMPLATE)


def parse_update(body: bytes) -> SlotUpdate | None:
    """The slot update in ``body`` when it is one (JSON and valid), else None (the route
    answers it, with its error)."""
    try:
        return SlotUpdate.model_validate(json.loads(body))
    except (ValueError, ValidationError):  # JSONDecodeError and UnicodeDecodeError too
        return None


def answer_bytes(answer: dict[str, Any]) -> bytes:
    """The route's response body for ``answer``: its response model validated and dumped
    (``exclude_unset``), as FastAPI does for a route with a ``response_model``."""
    return _ANSWER.dump_json(_ANSWER.validate_python(answer), exclude_unset=True, by_alias=True)


def _replay(messages: list[Message], receive: Receive) -> Receive:
    """``receive`` that first gives back the ``messages`` already read."""
    pending = list(messages)

    async def replayed() -> Message:
        if pending:
            return pending.pop(0)
        return await receive()

    return replayed


def _authorized(scope: Scope, token: str | None) -> bool:
    """True when the route's token check would pass with the header as sent exactly so
    (``Authorization: Bearer <token>``, the first such header, as Starlette reads it);
    False sends the request to the route, which answers 401 or accepts a variant."""
    if token is None:
        return True
    for name, value in scope["headers"]:
        if name == b"authorization":
            text = value.decode("latin-1")
            return text.startswith("Bearer ") and compare_digest(text[7:].encode(), token.encode())
    return False


class SlotFastPath:
    """Answer the common ``POST /v1/sessions/{id}/slots`` here, the rest in ``app``.

    Parameters
    ----------
    app : ASGIApp
        The rest of the stack (FastAPI's exception middleware and router).
    route : APIRoute
        The slot route: set as the scope's ``route`` (the metrics' path template).
    """

    def __init__(self, app: ASGIApp, route: APIRoute) -> None:
        self.app = app
        self.route = route

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (
            scope["type"] != "http"
            or scope["method"] != "POST"
            or scope.get("query_string")
            or scope.get("root_path")
        ):
            await self.app(scope, receive, send)
            return
        match = SLOT_PATH.fullmatch(scope["path"])
        state = getattr(scope["app"].state, "skycast", None) if match is not None else None
        if (
            match is None
            or not isinstance(state, AppState)
            or not state.settings.slot_fast_path
            or not _authorized(scope, state.settings.token)
        ):
            await self.app(scope, receive, send)
            return
        messages: list[Message] = []
        chunks: list[bytes] = []
        while True:  # a body over the limit raises here, for BodyLimitMiddleware's 413
            message = await receive()
            messages.append(message)
            if message["type"] != "http.request":
                await self.app(scope, _replay(messages, receive), send)
                return
            chunks.append(message.get("body", b""))
            if not message.get("more_body", False):
                break
        update = parse_update(b"".join(chunks))
        if update is None:
            await self.app(scope, _replay(messages, receive), send)
            return
        session_id = match.group(1)
        scope["route"] = self.route
        scope["path_params"] = {"session_id": session_id}
        try:
            answer = await online.decide_slot(state, session_id, update)
            response = Response(answer_bytes(answer), media_type="application/json")
        except Exception as exc:
            handled = await _handled(scope, receive, exc)
            if handled is None:
                raise  # as the route's: ServerErrorMiddleware answers 500 and logs it
            response = handled
        await response(scope, receive, send)


async def _handled(scope: Scope, receive: Receive, exc: Exception) -> Response | None:
    """The application's own answer to ``exc``, as its ``ExceptionMiddleware`` gives it (the
    handler of the nearest class along the MRO; ``Exception``'s is the server error
    middleware's, which re-raises: None here)."""
    handlers = scope["app"].exception_handlers
    for cls in type(exc).__mro__:
        if cls is Exception:
            return None
        handler = handlers.get(cls)
        if handler is not None:
            response = await handler(Request(scope, receive), exc)
            assert isinstance(response, Response)
            return response
    return None
