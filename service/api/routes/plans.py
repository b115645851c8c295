"""``/v1/plans``: offline plans (solved in the plan process pool) and their mission export."""

from __future__ import annotations

import asyncio
import time
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query
from fastapi.responses import JSONResponse, PlainTextResponse, Response

from mavlink_bridge import Origin, build_mission, mission_items_json, to_qgc_plan, to_wpl
from planner import Infeasible, InvalidProblem, check_finite
from service.api.deps import Authorized, RepoDep, StateDep
from service.api.errors import NotFoundError, RequestInvalidError, SolveTimeoutError
from service.api.fleet import plan_fence
from service.api.online import check_plan_limits
from service.api.schemas import ErrorOut, PlanOut, PlanPage, PlanRequest, PlanSummary
from service.db import PlanRecord

router = APIRouter(prefix="/v1/plans", tags=["plans"], dependencies=[Authorized])
ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorOut},
    413: {"model": ErrorOut},
    422: {"model": ErrorOut},
}


def plan_json(record: PlanRecord) -> dict[str, Any]:
    """A stored plan as the API shows it: id and creation time, then the result fields."""
    return {"id": record.id, "created_at": record.created_at, **record.result}


@router.post(
    "",
    status_code=201,
    response_model=PlanOut,
    summary="Solve and store a plan",
    responses={**ERRORS, 504: {"model": ErrorOut}},
)
async def create_plan(body: PlanRequest, state: StateDep) -> dict[str, Any]:
    """Solve the request in a solver process; 422 (field, infeasible QoS), 504 past the limit."""
    # JSON mode would turn a NaN in an unknown key into null: check the Python values first.
    check_finite(body.model_dump(exclude_unset=True))
    request = body.model_dump(mode="json", exclude_unset=True)
    check_plan_limits(state, request)
    # The planner's own validation runs in the worker (it is linear in the number of
    # points, which can reach the body limit): InvalidProblem comes back from there.
    solver = request.get("solver") or {}
    method = str(solver.get("method", "global")) if isinstance(solver, dict) else "global"
    metrics = state.metrics
    started = time.perf_counter()
    try:
        result = await state.plan_pool.run("plan", request, state.settings.plan_timeout_s)
    except (Infeasible, InvalidProblem, SolveTimeoutError) as exc:
        outcome = {Infeasible: "infeasible", InvalidProblem: "invalid"}.get(type(exc), "timeout")
        metrics.solves.labels("plan", outcome).inc()
        raise
    except Exception:
        metrics.solves.labels("plan", "error").inc()
        raise
    metrics.solve_seconds.labels("plan", method).observe(time.perf_counter() - started)
    metrics.solves.labels("plan", "ok").inc()
    record = await asyncio.to_thread(
        state.repo.create_plan, str(result.get("method", method)), request, result
    )
    return plan_json(record)


@router.get("", response_model=PlanPage, summary="List plans, newest first", responses=ERRORS)
async def list_plans(
    repo: RepoDep,
    state: StateDep,
    limit: Annotated[
        int, Query(ge=1, le=1000, description="page size (capped by the server)")
    ] = 20,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
) -> dict[str, Any]:
    """A page of plan summaries; ``next_offset`` is null on the last page."""
    limit = min(limit, state.settings.page_size_max)
    records, total = await asyncio.to_thread(repo.list_plans, limit, offset)
    items = [
        PlanSummary(
            id=r.id,
            created_at=r.created_at,
            method=r.method,
            status=str(r.result.get("status")),
            slots=len(r.result.get("rates_bps_hz", [])),
            groups=list(r.result.get("groups", [])),
            total_rate_bps_hz=float(r.result.get("total_rate_bps_hz", 0.0)),
            solve_time_s=float(r.result.get("solve_time_s", 0.0)),
            uavs=[u["name"] for u in r.result["uavs"]] if "uavs" in r.result else None,
        )
        for r in records
    ]
    following = offset + len(records)
    return {
        "items": items,
        "total": total,
        "limit": limit,
        "offset": offset,
        "next_offset": following if following < total else None,
    }


async def _plan(repo: RepoDep, plan_id: str) -> PlanRecord:
    record = await asyncio.to_thread(repo.get_plan, plan_id)
    if record is None:
        raise NotFoundError(f"no plan {plan_id!r}")
    return record


@router.get(
    "/{plan_id}",
    response_model=PlanOut,
    summary="One stored plan",
    responses={**ERRORS, 404: {"model": ErrorOut}},
)
async def get_plan(plan_id: str, repo: RepoDep) -> dict[str, Any]:
    """The plan's id and its full result."""
    return plan_json(await _plan(repo, plan_id))


@router.get(
    "/{plan_id}/request",
    summary="The request a stored plan was solved from",
    responses={**ERRORS, 404: {"model": ErrorOut}},
)
async def get_plan_request(plan_id: str, repo: RepoDep) -> dict[str, Any]:
    """The stored request body (users, minimum rates, ``max_power_w``), as validated."""
    return (await _plan(repo, plan_id)).request


def _one_uav(result: dict[str, Any], uav: str | None) -> dict[str, Any]:
    """Issue 25: a fleet plan seen as the plan of its UAV ``uav`` (its path, powers and
    altitude over the shared fields); a single UAV's plan as it is."""
    if "uavs" not in result:
        if uav is not None:
            raise RequestInvalidError("uav", "is for fleet plans only (this plan has one UAV)")
        return result
    names = [u["name"] for u in result["uavs"]]
    if uav not in names:
        raise RequestInvalidError(
            "uav", f"a fleet plan's mission is per UAV: give uav, one of {', '.join(names)}"
        )
    entry = result["uavs"][names.index(uav)]
    return {**{k: v for k, v in result.items() if k != "uavs"}, **entry}


@router.get(
    "/{plan_id}/mission",
    summary="The plan as a MAVLink mission: items, QGroundControl .plan or QGC WPL 110",
    responses={
        **ERRORS,
        404: {"model": ErrorOut},
        200: {"content": {"application/json": {}, "text/plain": {}}},
    },
    response_class=Response,
)
async def plan_mission(
    plan_id: str,
    repo: RepoDep,
    *,
    lat: Annotated[float, Query(ge=-90, le=90, description="origin latitude, degrees")],
    lon: Annotated[float, Query(ge=-180, le=180, description="origin longitude, degrees")],
    alt: Annotated[
        float, Query(ge=-1e5, le=1e5, description="origin altitude AMSL, m (required)")
    ],
    format: Annotated[Literal["items", "qgc-plan", "wpl"], Query()] = "items",
    takeoff: bool = True,
    finish: Literal["hover", "land", "rtl"] = "hover",
    include_home: bool = True,
    fence: Annotated[
        bool, Query(description="qgc-plan: write the plan's airspace as the geoFence")
    ] = True,
    uav: Annotated[
        str | None, Query(max_length=64, description="a fleet plan: the UAV (by name) to encode")
    ] = None,
) -> Response:
    """Encode the stored plan anchored at (lat, lon, alt); ``wpl`` is text, the others JSON.

    ``qgc-plan`` carries the plan's airspace (if any) as its ``geoFence``; ``wpl``
    has no place for it and says so in an ``X-Skycast-Warning`` header.
    """
    record = await _plan(repo, plan_id)
    origin = Origin(lat, lon, alt)
    mission = build_mission(
        _one_uav(record.result, uav),
        origin,
        takeoff=takeoff,
        finish=finish,
        include_home=include_home,
    )
    geofence = plan_fence(record.result, record.request, origin) if fence else None
    if format == "wpl":
        headers = {}
        if geofence is not None:
            headers["X-Skycast-Warning"] = (
                f"the WPL format has no geofence: {geofence.summary()} not included "
                "(use format=qgc-plan)"
            )
        return PlainTextResponse(to_wpl(mission), headers=headers)
    document: Any = (
        to_qgc_plan(mission, geofence) if format == "qgc-plan" else mission_items_json(mission)
    )
    return JSONResponse(document)
