"""``/v1/vehicles``: configured vehicles, verified mission upload, mission start, telemetry."""

from __future__ import annotations

import asyncio
import contextlib
import math
from typing import Any

import pymap3d
from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from mavlink_bridge import Origin, VehicleStatus, build_mission
from service.api.deps import (
    Authorized,
    StateDep,
    VehicleControl,
    accepted_subprotocol,
    state_of,
    websocket_allowed,
)
from service.api.errors import ConflictError, NotFoundError, error_response
from service.api.fleet import plan_fence, upload_outcome
from service.api.schemas import (
    ErrorOut,
    MissionUpload,
    StartRequest,
    UploadOut,
    VehicleList,
    VehicleOut,
)
from service.db import UploadRecord

router = APIRouter(prefix="/v1/vehicles", tags=["vehicles"], dependencies=[Authorized])
stream_router = APIRouter(prefix="/v1/vehicles", tags=["vehicles"])
WS_CLOSE_NOT_FOUND = 4404
WS_CLOSE_UNAVAILABLE = 1011
ERRORS: dict[int | str, dict[str, Any]] = {401: {"model": ErrorOut}, 404: {"model": ErrorOut}}
CONTROL_ERRORS: dict[int | str, dict[str, Any]] = {
    **ERRORS,
    403: {"model": ErrorOut},
    409: {
        "model": ErrorOut,
        "description": "upload: the vehicle is flying a mission, or the origin is far from its "
        "home; start: the vehicle refused the command; both: a live flight controls the "
        "vehicle (``session`` names it)",
    },
    413: {"model": ErrorOut},
    422: {"model": ErrorOut},
    502: {"model": ErrorOut, "description": "the vehicle refused or the read-back differed"},
    504: {"model": ErrorOut, "description": "the vehicle did not answer in time"},
}


def upload_json(record: UploadRecord) -> dict[str, Any]:
    """A stored upload as the API shows it."""
    return {
        "id": record.id,
        "created_at": record.created_at,
        "vehicle": record.vehicle,
        "plan_id": record.plan_id,
        "outcome": record.outcome,
        "origin": record.origin,
        **record.report,
    }


def local_position_m(status: dict[str, Any], last: UploadRecord | None) -> list[float] | None:
    """The vehicle's position in the local east-north frame of its last upload's origin.

    That is the frame of the plan it was given, so the dashboard can draw the
    vehicle over the plan; None without a position report or an upload.
    """
    position = status.get("position")
    if last is None or not isinstance(position, dict) or not last.origin:
        return None
    o = last.origin
    east, north, _ = pymap3d.geodetic2enu(
        position["lat_deg"],
        position["lon_deg"],
        position["alt_m"],
        o["lat_deg"],
        o["lon_deg"],
        o.get("alt_m", 0.0),
    )
    return [round(float(east), 3), round(float(north), 3)]


async def _status(state: StateDep, name: str) -> dict[str, Any]:
    status = await asyncio.to_thread(state.fleet.status, name)
    last = await asyncio.to_thread(state.repo.last_upload, name)
    status["last_upload"] = upload_json(last) if last is not None else None
    flight = await asyncio.to_thread(state.flights.controller_of, name)
    status["controlled_by"] = flight["session"] if flight is not None else None
    status["flight"] = flight
    status["position_m"] = local_position_m(status, last)
    return status


@router.get("", response_model=VehicleList, summary="Configured vehicles and their link status")
async def list_vehicles(state: StateDep) -> dict[str, Any]:
    """One entry per vehicle of ``SKYCAST_VEHICLES``."""
    names = state.fleet.names()
    return {"items": list(await asyncio.gather(*(_status(state, n) for n in names)))}


@router.get(
    "/{name}",
    response_model=VehicleOut,
    summary="Link status, heartbeat age, progress",
    responses=ERRORS,
)
async def get_vehicle(name: str, state: StateDep) -> dict[str, Any]:
    """The vehicle's latest telemetry (``connected`` false with ``link_error`` when unreachable).

    ``controlled_by`` names the session whose live flight controls the vehicle.
    """
    state.fleet.connection(name)
    return await _status(state, name)


async def _not_flying(state: StateDep, name: str) -> None:
    """409 when a live flight controls ``name``: a mission must not fight it."""
    claim = await asyncio.to_thread(state.repo.flights.claim, name)
    if claim is not None:
        raise ConflictError(
            f"vehicle {name!r} is controlled by the live flight of session {claim.session_id}; "
            f"abort it first (POST /v1/sessions/{claim.session_id}/flight/abort)",
            vehicle=name,
            session=claim.session_id,
        )


@router.post(
    "/{name}/mission",
    response_model=UploadOut,
    summary="Upload a plan, verified",
    responses=CONTROL_ERRORS,
    dependencies=[VehicleControl],
)
async def upload_mission(name: str, body: MissionUpload, state: StateDep) -> dict[str, Any]:
    """Build the stored plan's mission at ``origin``, upload it, read it back, compare.

    When the plan has airspace (and ``fence`` is not false) its geofence is
    uploaded first, verified by its own read-back (``fence_items_sent``,
    ``fence_verified``).  Every attempt is stored; a failure answers 502/504
    with the bridge's error.
    """
    state.fleet.connection(name)
    await _not_flying(state, name)
    plan = await asyncio.to_thread(state.repo.get_plan, body.plan_id)
    if plan is None:
        raise NotFoundError(f"no plan {body.plan_id!r}")
    origin = body.origin.model_dump(mode="json")
    anchor = Origin(body.origin.lat_deg, body.origin.lon_deg, body.origin.alt_m)
    offset_m = check_upload_safety(
        name,
        await asyncio.to_thread(state.fleet.safety_status, name),
        anchor,
        body,
        state.settings.max_origin_offset_m,
    )
    mission = build_mission(
        plan.result,
        anchor,
        takeoff=body.takeoff,
        finish=body.finish,
        include_home=body.include_home,
    )
    fence = plan_fence(plan.result, plan.request, anchor) if body.fence else None
    try:
        report = await asyncio.to_thread(state.fleet.upload, name, mission, fence)
    except Exception as exc:
        outcome = upload_outcome(exc)
        state.metrics.uploads.labels(name, outcome).inc()
        failure = {
            "items_sent": len(mission.items),
            "verified": False,
            "opaque_id": 0,
            "elapsed_s": 0.0,
            "fence_items_sent": len(fence.items) if fence is not None else 0,
            "fence_verified": False if fence is not None else None,
            "error": type(exc).__name__,
            "detail": " ".join(str(exc).split()),
        }
        await asyncio.to_thread(state.repo.add_upload, name, plan.id, outcome, origin, failure)
        raise
    state.metrics.uploads.labels(name, "verified").inc()
    stored = {**report.to_dict(), "origin_home_offset_m": offset_m}
    record = await asyncio.to_thread(
        state.repo.add_upload, name, plan.id, "verified", origin, stored
    )
    return upload_json(record)


def check_upload_safety(
    name: str,
    status: VehicleStatus | None,
    origin: Origin,
    body: MissionUpload,
    max_offset_m: float,
) -> float | None:
    """409 before an upload that would replace a flown mission or misplace the new one.

    Returns the origin's horizontal distance from the vehicle's home (m), or None
    when the vehicle has not reported a home (nothing to compare; the report says so).

    Raises
    ------
    ConflictError
        The vehicle is armed and flying a mission (unless ``replace_active``), or the
        origin is farther than ``max_offset_m`` from its home (unless
        ``allow_origin_offset``); the message names both positions and the override.
    """
    if status is None:
        return None
    if status.flying_mission and not body.replace_active:
        raise ConflictError(
            f"vehicle {name!r} is armed and flying a mission in {status.mode}: uploading "
            f'would replace the mission it is flying; send "replace_active": true to do so',
            vehicle=name,
            mode=status.mode,
        )
    home = status.home
    if home is None:
        return None
    east, north, _ = pymap3d.geodetic2enu(
        origin.lat_deg, origin.lon_deg, origin.alt_m, home.lat_deg, home.lon_deg, home.alt_m
    )
    offset_m = float(math.hypot(east, north))
    if offset_m > max_offset_m and not body.allow_origin_offset:
        raise ConflictError(
            f"the origin ({origin.lat_deg:.7f}, {origin.lon_deg:.7f}, {origin.alt_m:g} m) is "
            f"{offset_m:.0f} m from vehicle {name!r}'s home ({home.lat_deg:.7f}, "
            f"{home.lon_deg:.7f}, {home.alt_m:g} m), more than SKYCAST_MAX_ORIGIN_OFFSET_M = "
            f'{max_offset_m:g} m; check the origin, or send "allow_origin_offset": true',
            vehicle=name,
            origin_home_offset_m=round(offset_m, 1),
            home={"lat_deg": home.lat_deg, "lon_deg": home.lon_deg, "alt_m": home.alt_m},
        )
    return offset_m


@router.post(
    "/{name}/start",
    response_model=VehicleOut,
    summary="Arm and start the mission",
    responses=CONTROL_ERRORS,
    dependencies=[VehicleControl],
)
async def start_mission(
    name: str, state: StateDep, body: StartRequest | None = None
) -> dict[str, Any]:
    """ArduPilot: GUIDED, arm, MISSION_START (AUTO); PX4: arm, MISSION_START.  The status after.

    409 while a live flight controls the vehicle (as for the upload).
    """
    state.fleet.connection(name)
    await _not_flying(state, name)
    arm = body.arm if body is not None else True
    status = await asyncio.to_thread(state.fleet.start, name, arm=arm)
    last = await asyncio.to_thread(state.repo.last_upload, name)
    status["last_upload"] = upload_json(last) if last is not None else None
    flight = await asyncio.to_thread(state.flights.controller_of, name)
    status["controlled_by"] = flight["session"] if flight is not None else None
    status["flight"] = flight
    status["position_m"] = local_position_m(status, last)
    return status


def _error_message(exc: BaseException) -> dict[str, Any]:
    status, body, _ = error_response(exc)
    return {**body, "status": status}


@stream_router.websocket("/{name}/telemetry")
async def telemetry(websocket: WebSocket, name: str) -> None:
    """Vehicle telemetry as JSON text messages, each with ``type``.

    ``position`` (GLOBAL_POSITION_INT: ``position`` lat/lon/alt, ``position_m``
    during a flight; at most 10 per second), ``flight`` (a live flight's state
    change), ``target`` (a target sent), ``reached`` (a target reached) and
    ``status`` (the vehicle's STATUSTEXT).  When a flight controls the vehicle
    the first message is a ``flight`` message with its state.  Same token rules
    as the session stream; an unknown vehicle gets an error message and close
    code 4404.
    """
    state = state_of(websocket)
    if not await websocket_allowed(websocket, state.settings):
        return
    await websocket.accept(subprotocol=accepted_subprotocol(websocket))
    try:
        state.fleet.connection(name)
    except NotFoundError as exc:
        await websocket.send_json(_error_message(exc))
        await websocket.close(code=WS_CLOSE_NOT_FOUND)
        return
    hub = state.flights.telemetry
    try:
        subscriber = await asyncio.to_thread(
            state.flights.subscribe, name, asyncio.get_running_loop()
        )
    except Exception as exc:
        await websocket.send_json(_error_message(exc))
        await websocket.close(code=WS_CLOSE_UNAVAILABLE)
        return
    receiver = asyncio.create_task(_drain(websocket))
    try:
        current = await asyncio.to_thread(state.flights.controller_of, name)
        if current is not None:
            await websocket.send_json({"type": "flight", "vehicle": name, **current})
        while not receiver.done():
            getter = asyncio.create_task(subscriber.queue.get())
            done, _ = await asyncio.wait({getter, receiver}, return_when=asyncio.FIRST_COMPLETED)
            if getter not in done:
                getter.cancel()
                break
            await websocket.send_json(getter.result())
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        hub.unsubscribe(subscriber)
        receiver.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await receiver


async def _drain(websocket: WebSocket) -> None:
    """Read (and ignore) what the client sends, until it goes away."""
    with contextlib.suppress(WebSocketDisconnect, RuntimeError):
        while True:
            message = await websocket.receive()
            if message.get("type") == "websocket.disconnect":
                return
