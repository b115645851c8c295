"""``/v1/vehicles``: configured vehicles, verified mission upload, mission start."""

from __future__ import annotations

import asyncio
from typing import Any

from fastapi import APIRouter

from mavlink_bridge import Origin, build_mission
from service.api.deps import Authorized, StateDep, VehicleControl
from service.api.errors import NotFoundError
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
ERRORS: dict[int | str, dict[str, Any]] = {401: {"model": ErrorOut}, 404: {"model": ErrorOut}}
CONTROL_ERRORS: dict[int | str, dict[str, Any]] = {
    **ERRORS,
    403: {"model": ErrorOut},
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


async def _status(state: StateDep, name: str) -> dict[str, Any]:
    status = await asyncio.to_thread(state.fleet.status, name)
    last = await asyncio.to_thread(state.repo.last_upload, name)
    status["last_upload"] = upload_json(last) if last is not None else None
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
    """The vehicle's latest telemetry (``connected`` false with ``link_error`` when unreachable)."""
    state.fleet.connection(name)
    return await _status(state, name)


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
    plan = await asyncio.to_thread(state.repo.get_plan, body.plan_id)
    if plan is None:
        raise NotFoundError(f"no plan {body.plan_id!r}")
    origin = body.origin.model_dump(mode="json")
    anchor = Origin(body.origin.lat_deg, body.origin.lon_deg, body.origin.alt_m)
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
    record = await asyncio.to_thread(
        state.repo.add_upload, name, plan.id, "verified", origin, report.to_dict()
    )
    return upload_json(record)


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
    """ArduPilot: GUIDED, arm, MISSION_START (AUTO); PX4: arm, MISSION_START.  The status after."""
    state.fleet.connection(name)
    arm = body.arm if body is not None else True
    status = await asyncio.to_thread(state.fleet.start, name, arm=arm)
    last = await asyncio.to_thread(state.repo.last_upload, name)
    status["last_upload"] = upload_json(last) if last is not None else None
    return status
