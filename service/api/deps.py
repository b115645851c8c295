"""The instance state and the FastAPI dependencies (``Annotated`` aliases) that hand it out.

One :class:`AppState` per running instance holds the resources; nothing
session-specific lives in it (sessions are in the database).  The
dependencies are ``async def``: FastAPI runs a plain ``def`` dependency in its thread
pool, and a thread hop per dependency per request costs milliseconds under
load.  Auth reads the settings the instance was started with (the lifespan
resolved them through :func:`~service.settings.get_settings`, overrides
included), so the check needs no hop either.
"""

from __future__ import annotations

import base64
import binascii
from dataclasses import dataclass, field
from hmac import compare_digest
from typing import Annotated, Any

from fastapi import Depends, WebSocket
from fastapi.dependencies.models import Dependant
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel
from starlette.requests import HTTPConnection

from planner.strict import unknown_key_message
from service.api.errors import (
    ForbiddenError,
    RequestInvalidError,
    ServiceUnavailableError,
    UnauthorizedError,
)
from service.api.feed import SessionFeed
from service.api.feedstate import FeedStatus
from service.api.fleet import Fleet
from service.api.flights import FlightManager
from service.api.metrics import Metrics
from service.api.workers import WorkerPool
from service.db import Repository
from service.settings import Settings


@dataclass
class AppState:
    """The resources the lifespan opens: database, solver pools, vehicle links, metrics.

    Attributes
    ----------
    settings : Settings
    repo : Repository
    plan_pool : WorkerPool
        Processes solving offline plans.
    slot_pool : WorkerPool
        Processes deciding online slots (separate, so a long plan never delays a slot).
    fleet : Fleet
    metrics : Metrics
    flights : FlightManager
        The live flights this instance drives (and the vehicle telemetry hub).
    feed : SessionFeed
        Wakes this process's watchers of a session's event feed.
    feeds : FeedStatus
        Issue 23: the position feeds' state (MQTT), for ``/healthz`` and the dashboard.
    """

    settings: Settings
    repo: Repository
    plan_pool: WorkerPool
    slot_pool: WorkerPool
    fleet: Fleet
    metrics: Metrics
    flights: FlightManager
    feed: SessionFeed = field(default_factory=SessionFeed)
    feeds: FeedStatus = field(default_factory=FeedStatus)


_bearer = HTTPBearer(auto_error=False, description="the value of SKYCAST_API_TOKEN")


def state_of(conn: HTTPConnection) -> AppState:
    """The running instance's :class:`AppState` (503 while starting)."""
    state = getattr(conn.app.state, "skycast", None)
    if state is None:
        raise ServiceUnavailableError("the service is starting or stopping")
    assert isinstance(state, AppState)
    return state


async def get_state(conn: HTTPConnection) -> AppState:
    """Dependency form of :func:`state_of`."""
    return state_of(conn)


async def get_instance_settings(conn: HTTPConnection) -> Settings:
    """The settings the instance was started with (what the lifespan resolved)."""
    return state_of(conn).settings


StateDep = Annotated[AppState, Depends(get_state)]
SettingsDep = Annotated[Settings, Depends(get_instance_settings)]


WS_SUBPROTOCOL = "skycast"
WS_TOKEN_PREFIX = "skycast.bearer."


def _offered_subprotocols(conn: HTTPConnection) -> list[str]:
    header = conn.headers.get("sec-websocket-protocol", "")
    return [p.strip() for p in header.split(",") if p.strip()]


def _subprotocol_token(conn: HTTPConnection) -> str | None:
    for offered in _offered_subprotocols(conn):
        if offered.startswith(WS_TOKEN_PREFIX):
            encoded = offered[len(WS_TOKEN_PREFIX) :]
            try:
                return base64.urlsafe_b64decode(encoded + "=" * (-len(encoded) % 4)).decode()
            except (binascii.Error, UnicodeDecodeError):
                return None
    return None


def presented_token(conn: HTTPConnection) -> str | None:
    """A WebSocket's token: ``Authorization: Bearer``, else a ``skycast.bearer.<base64url>``
    subprotocol (what a browser can send: it cannot set headers on a WebSocket, and a
    header keeps the token out of URLs and logs), else ``?token=``."""
    header = conn.headers.get("authorization", "")
    scheme, _, value = header.partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip()
    from_protocol = _subprotocol_token(conn)
    if from_protocol is not None:
        return from_protocol
    return conn.query_params.get("token")


def accepted_subprotocol(conn: HTTPConnection) -> str | None:
    """``skycast`` when the client offered it (a browser that sent its token as a
    subprotocol must get one back), else None; the token protocol is never echoed."""
    return WS_SUBPROTOCOL if WS_SUBPROTOCOL in _offered_subprotocols(conn) else None


def token_matches(settings: Settings, presented: str | None) -> bool:
    """True when no token is configured or ``presented`` equals it (constant time)."""
    expected = settings.token
    if expected is None:
        return True
    return presented is not None and compare_digest(presented.encode(), expected.encode())


WS_CLOSE_POLICY = 1008


#: The only query parameter a WebSocket route takes.
WEBSOCKET_QUERY_KEYS = frozenset({"token"})


async def websocket_allowed(websocket: WebSocket, settings: Settings) -> bool:
    """Check a WebSocket's query string and token before accepting it.

    An unknown query parameter is refused with HTTP 422 naming it (the strictness
    rule of every route), a wrong token with HTTP 401.
    """
    unknown = [k for k in websocket.query_params if k not in WEBSOCKET_QUERY_KEYS]
    if unknown:
        error = RequestInvalidError(
            unknown[0], unknown_key_message(unknown[0], WEBSOCKET_QUERY_KEYS)
        )
        denial = JSONResponse(error.body(), status_code=error.status)
    elif token_matches(settings, presented_token(websocket)):
        return True
    else:
        denial = JSONResponse(
            {"error": "unauthorized", "detail": "a valid token is required"}, status_code=401
        )
    try:
        await websocket.send_denial_response(denial)
    except RuntimeError:  # the server lacks the denial extension
        await websocket.close(code=WS_CLOSE_POLICY)
    return False


async def require_token(
    state: StateDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """Every ``/v1`` HTTP route: 401 unless the bearer token matches (when one is set)."""
    if not token_matches(state.settings, credentials.credentials if credentials else None):
        raise UnauthorizedError("a valid bearer token is required (Authorization: Bearer <token>)")


async def require_vehicle_control(state: StateDep) -> None:
    """Mission upload and start: refused without a token unless bound to loopback."""
    if state.settings.token is None and not state.settings.loopback_only:
        raise ForbiddenError(
            "mission upload and start are disabled: set SKYCAST_API_TOKEN, or bind the "
            "server to a loopback address"
        )


async def require_feed_token(state: StateDep, conn: HTTPConnection) -> None:
    """The position feeds: the bearer token, or the same token as HTTP Basic's password
    (all that OwnTracks and OsmAnd clients can send); 401 otherwise."""
    header = conn.headers.get("authorization", "")
    scheme, _, value = header.partition(" ")
    presented: str | None = None
    if scheme.lower() == "bearer":
        presented = value.strip()
    elif scheme.lower() == "basic":
        try:
            presented = base64.b64decode(value.strip(), validate=True).decode().partition(":")[2]
        except (binascii.Error, UnicodeDecodeError):
            presented = None
    if not token_matches(state.settings, presented):
        raise UnauthorizedError(
            "a valid token is required (Authorization: Bearer <token>, or HTTP Basic with "
            "the token as the password)"
        )


Authorized = Depends(require_token)
FeedAuthorized = Depends(require_feed_token)
VehicleControl = Depends(require_vehicle_control)


async def get_repo(state: StateDep) -> Repository:
    """The repository of the running instance."""
    return state.repo


RepoDep = Annotated[Repository, Depends(get_repo)]


_QUERY_KEYS: dict[int, frozenset[str]] = {}
#: ``openapi_extra`` key of a route that takes any query parameter (issue 23's OsmAnd feed).
ANY_QUERY = "x-skycast-any-query"


def query_keys(route: APIRoute) -> frozenset[str]:
    """The query parameter names ``route`` declares (cached per route)."""
    keys = _QUERY_KEYS.get(id(route))
    if keys is None:
        names: set[str] = set()
        pending: list[Dependant] = [route.dependant]
        while pending:
            dependant = pending.pop()
            pending.extend(dependant.dependencies)
            for param in dependant.query_params:
                names.add(param.alias)
                annotation: Any = getattr(param.field_info, "annotation", None)
                if isinstance(annotation, type) and issubclass(annotation, BaseModel):
                    # A query parameter model (FastAPI >= 0.115): its fields are the names.
                    names.update(f.alias or n for n, f in annotation.model_fields.items())
        keys = _QUERY_KEYS[id(route)] = frozenset(names)
    return keys


async def reject_unknown_query(conn: HTTPConnection) -> None:
    """Every HTTP route: a query parameter the route does not declare is a 422 naming it.

    Installed on the application, so a new route gets the rule with no extra code:
    its declared ``Query`` parameters are the allowed set.
    """
    route = conn.scope.get("route")
    if conn.scope.get("type") != "http" or not isinstance(route, APIRoute):
        return
    if not route.include_in_schema:
        return  # pages for browsers (/docs, /redoc, /ui/): not part of the API contract
    if (route.openapi_extra or {}).get(ANY_QUERY):
        return  # a position feed: real clients send parameters of their own
    allowed = query_keys(route)
    for key in conn.query_params:
        if key not in allowed:
            raise RequestInvalidError(key, unknown_key_message(key, allowed))


StrictQuery = Depends(reject_unknown_query)
