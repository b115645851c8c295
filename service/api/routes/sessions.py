"""``/v1/sessions``: online sessions, slot by slot over HTTP or a WebSocket stream."""

from __future__ import annotations

import asyncio
import json
from typing import Annotated, Any

from fastapi import APIRouter, Query, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError

from service.api import online
from service.api.deps import Authorized, StateDep, accepted_subprotocol, state_of, websocket_allowed
from service.api.errors import (
    InvalidJsonError,
    NotFoundError,
    PayloadTooLargeError,
    error_response,
)
from service.api.schemas import (
    ErrorOut,
    SessionCreated,
    SessionOut,
    SessionPage,
    SessionRequest,
    SlotDecisionOut,
    SlotUpdate,
)

router = APIRouter(prefix="/v1/sessions", tags=["sessions"], dependencies=[Authorized])
stream_router = APIRouter(prefix="/v1/sessions", tags=["sessions"])
ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorOut},
    404: {"model": ErrorOut},
    413: {"model": ErrorOut},
    422: {"model": ErrorOut},
}
WS_CLOSE_NOT_FOUND = 4404


@router.post(
    "",
    status_code=201,
    response_model=SessionCreated,
    response_model_exclude_unset=True,  # issue 25: a fleet's answer has no breaking_point_m
    summary="Start an online session",
    responses=ERRORS,
)
async def create_session(body: SessionRequest, state: StateDep) -> dict[str, Any]:
    """Store the session's configuration; the UAV is at the start point, slot 0."""
    return await online.create_session(state, body)


@router.get(
    "", response_model=SessionPage, summary="List active sessions, newest first", responses=ERRORS
)
async def list_sessions(
    state: StateDep,
    limit: Annotated[
        int, Query(ge=1, le=1000, description="page size (capped by the server)")
    ] = 20,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
) -> dict[str, Any]:
    """Sessions not ended (``active`` or ``complete``), paged like ``GET /v1/plans``."""
    limit = min(limit, state.settings.page_size_max)
    records, total = await asyncio.to_thread(state.repo.list_sessions, limit, offset)
    items = []
    for record in records:
        history = online.history_json(record, [])
        items.append({k: history[k] for k in ("id", "created_at", "status", "policy", "groups")})
        items[-1].update(slot=record.last_slot, slots=record.slots)
    following = offset + len(records)
    return {
        "items": items,
        "total": total,
        "limit": limit,
        "offset": offset,
        "next_offset": following if following < total else None,
    }


@router.post(
    "/{session_id}/slots",
    response_model=SlotDecisionOut,
    response_model_exclude_unset=True,  # issue 25: a fleet's answer has no breaking_point_m
    summary="Decide the next slot",
    responses={**ERRORS, 409: {"model": ErrorOut}, 504: {"model": ErrorOut}},
)
async def post_slot(session_id: str, body: SlotUpdate, state: StateDep) -> dict[str, Any]:
    """The breaking point and power for slot ``slot`` from the users' current positions.

    Committed before it is answered.  Same body again: the same decision; a
    different body for a decided slot or a skipped slot: 409; infeasible QoS:
    422 with the planner's diagnosis.
    """
    return await online.decide_slot(state, session_id, body)


@router.get(
    "/{session_id}",
    response_model=SessionOut,
    response_model_exclude_unset=True,
    summary="A session's history",
    responses=ERRORS,
)
async def get_session(session_id: str, state: StateDep) -> dict[str, Any]:
    """Every decided slot in the plan result's shape (``breaking_points_m`` starts at the start)."""
    return await online.session_history(state, session_id)


@router.delete(
    "/{session_id}",
    response_model=SessionOut,
    response_model_exclude_unset=True,
    summary="End a session",
    responses=ERRORS,
)
async def delete_session(session_id: str, state: StateDep) -> dict[str, Any]:
    """End the session (its rows stay in the database); afterwards its routes answer 404.

    A live flight of the session is aborted with ``hold`` first.
    """
    return await online.end_session(state, session_id)


def _error_message(exc: BaseException) -> dict[str, Any]:
    status, body, _ = error_response(exc)
    return {**body, "status": status}


def _parse(text: str, limit: int) -> SlotUpdate:
    if len(text.encode()) > limit:
        raise PayloadTooLargeError(
            f"message exceeds the limit of {limit} bytes (SKYCAST_MAX_BODY_BYTES)"
        )
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidJsonError.from_decode_error(exc) from exc
    try:
        return SlotUpdate.model_validate(data)
    except ValidationError as exc:
        raise RequestValidationError(exc.errors()) from exc


@stream_router.websocket("/{session_id}/stream")
async def stream(websocket: WebSocket, session_id: str) -> None:
    """Slot updates as JSON text messages; one decision (or error) message back for each.

    The token may come as ``Authorization: Bearer`` or ``?token=``.  Errors are
    messages with the HTTP error body plus ``status``; the socket stays open,
    except when the session does not exist or ends (close code 4404).
    """
    state = state_of(websocket)
    if not await websocket_allowed(websocket, state.settings):
        return
    await websocket.accept(subprotocol=accepted_subprotocol(websocket))
    record = await asyncio.to_thread(state.repo.get_session, session_id)
    if record is None or record.status != "active":
        await websocket.send_json(
            _error_message(NotFoundError(f"no active session {session_id!r}"))
        )
        await websocket.close(code=WS_CLOSE_NOT_FOUND)
        return
    counter = state.metrics.websocket_messages
    ok, failed = counter.labels("ok"), counter.labels("error")  # looked up once per socket
    while True:
        try:
            text = await websocket.receive_text()
        except (WebSocketDisconnect, RuntimeError):
            return
        except KeyError:  # a binary frame: receive_text() finds no "text"
            failed.inc()
            await websocket.send_json(
                _error_message(
                    RequestValidationError(
                        [{"loc": ("body",), "msg": "send JSON text messages", "type": "binary"}]
                    )
                )
            )
            continue
        try:
            update = _parse(text, state.settings.max_body_bytes)
            answer = await online.decide_slot(state, session_id, update)
        except Exception as exc:
            failed.inc()
            await websocket.send_json(_error_message(exc))
            if isinstance(exc, NotFoundError):
                await websocket.close(code=WS_CLOSE_NOT_FOUND)
                return
            continue
        ok.inc()
        await websocket.send_json(answer)
