"""``/v1/sessions/{id}/flight``: an online session flown live on a configured vehicle.

``/v1/plans/{id}/flight`` (issue 21): an offline plan flown live on its schedule, through
the same machinery (:mod:`service.api.plan_flights`).
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from service.api.deps import (
    AppState,
    Authorized,
    StateDep,
    VehicleControl,
    accepted_subprotocol,
    state_of,
    websocket_allowed,
)
from service.api.errors import NotFoundError, error_response
from service.api.fleet_flights import FleetFlights
from service.api.routes.vehicles import WS_CLOSE_NOT_FOUND, WS_CLOSE_UNAVAILABLE, _drain
from service.api.schemas import AbortRequest, ErrorOut, FleetFlightOut, FlightOut, FlightRequest

router = APIRouter(prefix="/v1/sessions", tags=["flights"], dependencies=[Authorized])
ERRORS: dict[int | str, dict[str, Any]] = {401: {"model": ErrorOut}, 404: {"model": ErrorOut}}


@router.post(
    "/{session_id}/flight",
    status_code=202,
    response_model=FlightOut | FleetFlightOut,
    summary="Fly the session live on a vehicle",
    responses={
        **ERRORS,
        403: {"model": ErrorOut},
        409: {
            "model": ErrorOut,
            "description": "another flight holds the vehicle (``session`` names it), the session "
            "is not at slot 0, or the vehicle refused (``detail`` has its own words)",
        },
        422: {"model": ErrorOut},
        502: {"model": ErrorOut, "description": "the vehicle answered unexpectedly"},
        504: {"model": ErrorOut, "description": "the vehicle did not answer in time"},
    },
    dependencies=[VehicleControl],
)
async def start_flight(session_id: str, body: FlightRequest, state: StateDep) -> dict[str, Any]:
    """Claim the vehicle and take control: GUIDED, arm, take off, fly to q[0].

    A fleet session (issue 25) takes ``vehicles: {UAV_NAME: VEHICLE_NAME}``: every vehicle
    claimed (all or none), each UAV's part of every slot answer flown on its vehicle once
    every pair of next segments keeps ``min_separation_m``; the answer has ``fleet: true``.

    Answered once the vehicle accepted control (state ``preparing``; ``ready``
    at q[0]).  From then on every decided slot is the vehicle's next target.
    """
    return await asyncio.to_thread(state.flights.start_flight, session_id, body)


@router.get(
    "/{session_id}/flight",
    response_model=FlightOut | FleetFlightOut,
    summary="The session's live flight",
    responses=ERRORS,
)
async def get_flight(session_id: str, state: StateDep) -> dict[str, Any]:
    """State, slot, position, every target (sent, scheduled, reached, late, miss) and events."""
    return await asyncio.to_thread(state.flights.view, session_id)


@router.post(
    "/{session_id}/flight/abort",
    response_model=FlightOut | FleetFlightOut,
    summary="Take the vehicle back",
    responses={**ERRORS, 409: {"model": ErrorOut}, 422: {"model": ErrorOut}},
    dependencies=[VehicleControl],
)
async def abort_flight(
    session_id: str, state: StateDep, body: AbortRequest | None = None
) -> dict[str, Any]:
    """Hold (LOITER), RTL or land now; the flight ends ``aborted`` and frees the vehicle."""
    action = body.action if body is not None else "hold"
    return await asyncio.to_thread(state.flights.abort, session_id, action)


plan_router = APIRouter(prefix="/v1/plans", tags=["flights"], dependencies=[Authorized])


def _plans(state: AppState) -> FleetFlights:
    plans = state.flights.plans
    assert isinstance(plans, FleetFlights)
    return plans


@plan_router.post(
    "/{plan_id}/flight",
    status_code=202,
    response_model=FlightOut | FleetFlightOut,
    summary="Fly an offline plan live on its schedule (a fleet plan: one vehicle per UAV)",
    responses={
        **ERRORS,
        403: {"model": ErrorOut},
        409: {
            "model": ErrorOut,
            "description": "another flight holds the vehicle, the plan already flies, or the "
            "vehicle refused (``detail`` has its own words)",
        },
        422: {"model": ErrorOut, "description": "a bad field, or a plan no session can fly"},
        502: {"model": ErrorOut},
        504: {"model": ErrorOut},
    },
    dependencies=[VehicleControl],
)
async def start_plan_flight(plan_id: str, body: FlightRequest, state: StateDep) -> dict[str, Any]:
    """The session flight's body and answers; slot n's breaking point is due at n tau.

    The plan becomes a session of its own (``session`` in the answer); once the vehicle is
    at q[0], slot n's decision (the plan's q[n], powers, trajectory) is flown at
    ``(n-1) tau / speedup`` after that.

    A fleet plan (issue 25) takes ``vehicles: {UAV_NAME: VEHICLE_NAME}`` instead of
    ``vehicle``: every vehicle is claimed (all or none: 409 and nothing armed), each UAV
    flown as a plan's flight of its own, every pair of next segments checked against
    ``min_separation_m`` before any is sent; the answer has ``fleet: true`` and
    ``flights`` (UAV name -> flight).
    """
    return await asyncio.to_thread(_plans(state).start, plan_id, body)


@plan_router.get(
    "/{plan_id}/flight",
    response_model=FlightOut | FleetFlightOut,
    summary="The plan's live flight",
    responses=ERRORS,
)
async def get_plan_flight(plan_id: str, state: StateDep) -> dict[str, Any]:
    """As ``GET /v1/sessions/{id}/flight`` of the plan's session, with ``plan``."""
    return await asyncio.to_thread(_plans(state).view, plan_id)


@plan_router.post(
    "/{plan_id}/flight/abort",
    response_model=FlightOut | FleetFlightOut,
    summary="Take the vehicle back from a plan's flight",
    responses={**ERRORS, 409: {"model": ErrorOut}, 422: {"model": ErrorOut}},
    dependencies=[VehicleControl],
)
async def abort_plan_flight(
    plan_id: str, state: StateDep, body: AbortRequest | None = None
) -> dict[str, Any]:
    """Hold (LOITER), RTL or land now, as the session flight's abort."""
    action = body.action if body is not None else "hold"
    return await asyncio.to_thread(_plans(state).abort, plan_id, action)


plan_stream_router = APIRouter(prefix="/v1/plans", tags=["flights"])


@plan_stream_router.websocket("/{plan_id}/flight/telemetry")
async def plan_flight_telemetry(websocket: WebSocket, plan_id: str) -> None:
    """Every vehicle of the plan's flight in one stream (issue 25), as JSON text messages.

    First a ``fleet`` message (``id``, ``state``, ``flights``: UAV name -> ``vehicle``,
    ``state``); then each vehicle's telemetry as ``WS /v1/vehicles/{name}/telemetry``
    sends it (``position``, ``flight``, ``target``, ``reached``, ``status``), each with
    ``uav`` (the UAV's name) and ``vehicle``.  A one-UAV plan's flight streams its one
    vehicle, ``uav`` null.  Same token rules as the vehicle stream; a plan without a
    flight gets an error message and close code 4404.
    """
    state = state_of(websocket)
    if not await websocket_allowed(websocket, state.settings):
        return
    await websocket.accept(subprotocol=accepted_subprotocol(websocket))
    try:
        view = await asyncio.to_thread(_plans(state).view, plan_id)
    except NotFoundError as exc:
        status, body, _ = error_response(exc)
        await websocket.send_json({**body, "status": status})
        await websocket.close(code=WS_CLOSE_NOT_FOUND)
        return
    flights = view["flights"] if view.get("fleet") else {None: view}
    members = {uav: str(f["vehicle"]) for uav, f in flights.items()}
    loop = asyncio.get_running_loop()
    subscribers: dict[Any, Any] = {}
    try:
        for uav, vehicle in members.items():
            subscribers[uav] = await asyncio.to_thread(state.flights.subscribe, vehicle, loop)
    except Exception as exc:
        for subscriber in subscribers.values():
            state.flights.telemetry.unsubscribe(subscriber)
        status, body, _ = error_response(exc)
        await websocket.send_json({**body, "status": status})
        await websocket.close(code=WS_CLOSE_UNAVAILABLE)
        return
    receiver = asyncio.create_task(_drain(websocket))
    getters: dict[asyncio.Task[Any], Any] = {}
    try:
        summary = {
            uav: {"vehicle": members[uav], "state": f["state"]} for uav, f in flights.items()
        }
        first = {"type": "fleet", "id": view["id"], "plan": plan_id, "state": view["state"]}
        await websocket.send_json({**first, "flights": summary})
        getters = {asyncio.create_task(s.queue.get()): uav for uav, s in subscribers.items()}
        while not receiver.done():
            done, _ = await asyncio.wait({*getters, receiver}, return_when=asyncio.FIRST_COMPLETED)
            for task in done:
                if task is receiver:
                    continue
                uav = getters.pop(task)
                await websocket.send_json({**task.result(), "uav": uav, "vehicle": members[uav]})
                getters[asyncio.create_task(subscribers[uav].queue.get())] = uav
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        for task in [*getters, receiver]:
            task.cancel()
        for subscriber in subscribers.values():
            state.flights.telemetry.unsubscribe(subscriber)
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await receiver
