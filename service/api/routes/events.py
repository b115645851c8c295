"""``GET /v1/sessions/{id}/events``: a session's decisions pushed as server-sent events.

A watcher (the dashboard, or ``curl -N``) gets the whole session first, then
each decision as it is stored, then an ``end`` event when the session is
complete or ended, and the stream closes.  The token is the usual
``Authorization: Bearer`` header (browsers read the stream with ``fetch``), so
it never appears in a URL.  Decisions are read from the database: this
process's own decisions wake the stream at once (:class:`~service.api.feed.SessionFeed`),
those stored by another replica on the same database within ``POLL_S``.

Events (``event:`` name, ``data:`` one JSON object)::

    session   the history of GET /v1/sessions/{id}, plus start_m, end_m, max_power_w,
              min_rates_bps_hz, airspace (or null) and slot_groups (each decided
              slot's groups and users, as posted)
    decision  the slot answer (as POST .../slots gives it), plus the slot's groups as
              posted (the event id is the slot)
    flight    {"id", "vehicle", "state"} of the session's live flight (issue 8), once, as
              soon as the feed finds it (at the start, or when it starts later); follow
              it with GET /v1/sessions/{id}/flight and WS /v1/vehicles/{name}/telemetry
    end       {"status": "complete" | "ended"}

A comment line (``: keep-alive``) is sent every ``KEEPALIVE_S`` seconds of silence.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections.abc import AsyncIterator
from typing import Any

from fastapi import APIRouter
from fastapi.responses import StreamingResponse

from service.api.deps import Authorized, StateDep
from service.api.errors import NotFoundError
from service.api.online import answer_json, history_json
from service.api.schemas import ErrorOut
from service.db import DecisionRecord, SessionRecord

router = APIRouter(prefix="/v1/sessions", tags=["sessions"], dependencies=[Authorized])
POLL_S = 1.0
KEEPALIVE_S = 15.0


def sse(event: str, data: dict[str, Any], event_id: int | None = None) -> str:
    """One server-sent event (``data`` as one line of JSON)."""
    head = f"id: {event_id}\n" if event_id is not None else ""
    return f"{head}event: {event}\ndata: {json.dumps(data, default=str)}\n\n"


def snapshot(
    record: SessionRecord, decided: list[tuple[DecisionRecord, dict[str, Any]]]
) -> dict[str, Any]:
    """The ``session`` event: the history plus what a drawing needs from the configuration."""
    config = record.config
    history = history_json(record, [d for d, _ in decided])
    uav = config["uav"] if config.get("uav") is not None else config["uavs"][0]  # issue 25
    return {
        **history,
        "start_m": list(uav["start_m"]),
        "end_m": list(uav["end_m"]),
        "max_power_w": float(uav["max_power_w"]),
        "min_rates_bps_hz": [float(g["min_rate_bps_hz"]) for g in config["groups"]],
        "airspace": history.get("airspace", config.get("airspace")),
        "slot_groups": [body.get("groups", []) for _, body in decided],
    }


def _flight_summary(state: StateDep, session_id: str) -> dict[str, Any] | None:
    """The session's live flight (id, vehicle, state), or None (blocking)."""
    try:
        view = state.flights.view(session_id)
    except NotFoundError:
        return None
    return {"id": view.get("id"), "vehicle": view.get("vehicle"), "state": view.get("state")}


async def _stream(state: StateDep, record: SessionRecord) -> AsyncIterator[str]:
    repo = state.repo
    with state.feed.subscribe(record.id) as wake:
        decided = await asyncio.to_thread(repo.decisions_after, record.pk, 0)
        yield sse("session", snapshot(record, decided))
        decisions = [d for d, _ in decided]
        last = decisions[-1].slot if decisions else 0
        quiet_since = time.monotonic()
        flight_seen, looked = False, False
        while True:
            # A flight starts at slot 0 only: look at the start, then until slot 1 is in.
            if not flight_seen and (not looked or last <= 1):
                looked = True
                flight = await asyncio.to_thread(_flight_summary, state, record.id)
                if flight is not None:
                    flight_seen = True
                    yield sse("flight", flight)
            if last >= record.slots:
                yield sse("end", {"status": "complete"})
                return
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(wake.wait(), POLL_S)
            wake.clear()
            current = await asyncio.to_thread(repo.get_session, record.id)
            fresh = await asyncio.to_thread(repo.decisions_after, record.pk, last)
            for decision, body in fresh:
                decisions.append(decision)
                message = {
                    **answer_json(record.config, decisions),
                    "groups": body.get("groups", []),
                }
                yield sse("decision", message, decision.slot)
                last = decision.slot
                quiet_since = time.monotonic()
            if current is None or current.status != "active":
                yield sse("end", {"status": "ended"})
                return
            if time.monotonic() - quiet_since > KEEPALIVE_S:
                yield ": keep-alive\n\n"
                quiet_since = time.monotonic()


@router.get(
    "/{session_id}/events",
    summary="Watch a session: its decisions as server-sent events",
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {"text/event-stream": {}},
            "description": "events `session`, then `decision` per stored slot, then `end`",
        },
        401: {"model": ErrorOut},
        404: {"model": ErrorOut},
    },
)
async def session_events(session_id: str, state: StateDep) -> StreamingResponse:
    """The session, then every decision as it is stored (from any replica), then ``end``.

    For watching only (the dashboard): slots are still posted with
    ``POST /v1/sessions/{id}/slots`` or the WebSocket stream.  Read it with
    ``curl -N -H "Authorization: Bearer $TOKEN" $SKYCAST/v1/sessions/$ID/events``.
    """
    record = await asyncio.to_thread(state.repo.get_session, session_id)
    if record is None or record.status != "active":
        raise NotFoundError(f"no active session {session_id!r}")
    return StreamingResponse(
        _stream(state, record),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )
