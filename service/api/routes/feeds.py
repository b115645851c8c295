"""Position feeds (issue 23): skycast's own positions, OwnTracks, OsmAnd / Traccar Client
and Traccar forwarding.  Thin drivers around :mod:`service.feeds`' adapters.

Unlike the API's strict routes, the feed routes take and ignore the keys real clients add;
a bad value of a key they use is a 422 naming it, and nothing is stored.
"""

from __future__ import annotations

import json
from typing import Annotated, Any
from urllib.parse import parse_qsl

from fastapi import APIRouter, Header, Query, Request

from service.api import positions
from service.api.deps import ANY_QUERY, Authorized, FeedAuthorized, StateDep
from service.api.errors import RequestInvalidError
from service.api.schemas import ErrorOut
from service.feeds import Rejected, osmand, owntracks, traccar

router = APIRouter(tags=["feeds"])
ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorOut},
    404: {"model": ErrorOut},
    413: {"model": ErrorOut},
    422: {"model": ErrorOut},
}


def _invalid(exc: Rejected) -> RequestInvalidError:
    return RequestInvalidError(exc.field, exc.reason)


async def _json(request: Request) -> Any:
    raw = await request.body()
    try:
        return json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise RequestInvalidError("body", f"not JSON: {exc}") from None


@router.post(
    "/v1/sessions/{session_id}/positions",
    summary="Report users' positions to a wall session",
    dependencies=[Authorized],
    responses=ERRORS,
)
async def post_positions(session_id: str, request: Request, state: StateDep) -> dict[str, Any]:
    """``{"positions": [{"user", "lat", "lon", "alt"?, "time"?, "accuracy_m"?} |
    {"user", "position_m": [e, n], "time"?}]}``; answers ``{"taken": n, "rejected": [...]}``
    with each refused entry's ``index``, ``field``, ``kind`` (``bad_field``,
    ``unknown_user``, ``stale``, ``future``) and ``reason``."""
    body = await _json(request)
    try:
        return await positions.post_positions(state, session_id, body)
    except Rejected as exc:
        raise _invalid(exc) from None


@router.post(
    "/v1/feeds/owntracks",
    summary="OwnTracks HTTP mode",
    dependencies=[FeedAuthorized],
    responses=ERRORS,
)
async def owntracks_http(
    request: Request,
    state: StateDep,
    x_limit_u: Annotated[str | None, Header()] = None,
    x_limit_d: Annotated[str | None, Header()] = None,
    u: Annotated[str | None, Query(description="user, when X-Limit-U is not sent")] = None,
    d: Annotated[str | None, Query(description="device, when X-Limit-D is not sent")] = None,
) -> list[Any]:
    """The app's JSON as it posts it; user and device from ``X-Limit-U`` / ``X-Limit-D``
    (or ``?u=&d=``, or the body's ``topic``).  Answers ``[]`` (no friends' locations)."""
    body = await _json(request)
    try:
        fix = owntracks.parse_http(body, x_limit_u or u, x_limit_d or d)
        await positions.take_one(state, "owntracks", fix, "tst")
    except Rejected as exc:
        state.feeds.invalid_from(f"owntracks:{x_limit_u or u}", str(exc))
        raise _invalid(exc) from None
    return []


async def _osmand(request: Request, state: StateDep) -> dict[str, Any]:
    params: dict[str, str] = dict(request.query_params)
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    raw = await request.body()
    try:
        if raw and content_type == "application/json":
            try:
                document = json.loads(raw)
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise Rejected("body", f"not JSON: {exc}") from None
            fix = osmand.parse_json(document)
            field = "location.timestamp"
        else:
            if raw:
                params.update(parse_qsl(raw.decode("utf-8", "replace"), keep_blank_values=True))
            fix = osmand.parse_query(params)
            field = "timestamp"
        await positions.take_one(state, "osmand", fix, field)
    except Rejected as exc:
        state.feeds.invalid_from(f"osmand:{params.get('id') or params.get('deviceid')}", str(exc))
        raise _invalid(exc) from None
    return {"taken": 1, "user": fix.user}


OSMAND = {
    "summary": "OsmAnd / Traccar Client (query, form, or Traccar Client 9+ JSON)",
    "dependencies": [FeedAuthorized],
    "responses": ERRORS,
    "openapi_extra": {ANY_QUERY: True},
}


@router.get("/v1/feeds/osmand", **OSMAND)  # type: ignore[arg-type]
async def osmand_get(request: Request, state: StateDep) -> dict[str, Any]:
    """``?id=&lat=&lon=&timestamp=&altitude=&accuracy=&hdop=&speed=`` (knots) or
    ``location=lat,lon``; other parameters are ignored."""
    return await _osmand(request, state)


@router.post("/v1/feeds/osmand", **OSMAND)  # type: ignore[arg-type]
async def osmand_post(request: Request, state: StateDep) -> dict[str, Any]:
    """The same parameters as a form (or in the query), or Traccar Client 9+'s JSON body
    (``location.coords.latitude``, ..., ``location.timestamp``, ``device_id``)."""
    return await _osmand(request, state)


@router.post(
    "/v1/feeds/traccar",
    summary="Traccar position forwarding (forward.json)",
    dependencies=[FeedAuthorized],
    responses=ERRORS,
)
async def traccar_forward(request: Request, state: StateDep) -> dict[str, Any]:
    """``{"position": {...}, "device": {...}}`` as a Traccar server forwards each position;
    the user is ``device.uniqueId``."""
    body = await _json(request)
    try:
        fix = traccar.parse_forward(body)
        await positions.take_one(state, "traccar", fix, "position.fixTime")
    except Rejected as exc:
        state.feeds.invalid_from("traccar", str(exc))
        raise _invalid(exc) from None
    return {"taken": 1, "user": fix.user}


@router.get(
    "/v1/sessions/{session_id}/feed",
    summary="A wall session's users, their latest fixes and the feed's state",
    dependencies=[Authorized],
    responses=ERRORS,
)
async def session_feed(session_id: str, state: StateDep) -> dict[str, Any]:
    """The clock (next deadline, lease), each roster user's latest fix with its age and
    whether it counts now (``fresh``, else ``reason``: stale, inaccurate, future, no_fix),
    the MQTT feed's state, and for each decided slot the users it used with each fix's age."""
    return await positions.feed_view(state, session_id)
