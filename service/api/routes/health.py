"""``/healthz`` (the process answers), ``/readyz`` (database and solvers ready), ``/metrics``."""

from __future__ import annotations

import asyncio
from typing import Any

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST

from service.api.deps import StateDep
from service.api.metrics import Metrics

router = APIRouter(tags=["health"])


@router.get("/healthz", summary="Liveness: the event loop answers")
async def healthz(request: Request) -> dict[str, Any]:
    """Always 200 while the process serves requests (it does no I/O).

    Issue 23: ``feeds`` is the position feeds' state (``mqtt``: ``disabled``,
    ``connecting``, ``connected`` or ``reconnecting``, with counts and the last error).
    """
    state = getattr(request.app.state, "skycast", None)
    body: dict[str, Any] = {"status": "ok"}
    if state is not None:
        body["feeds"] = state.feeds.as_json()
    return body


@router.get(
    "/readyz",
    summary="Readiness: database reachable and solver processes started",
    responses={503: {"description": "not ready; the body says what is missing"}},
)
async def readyz(state: StateDep) -> JSONResponse:
    """200 when the database answers and each solver pool has a ready process; else 503."""
    checks: dict[str, Any] = {}
    try:
        await asyncio.wait_for(asyncio.to_thread(state.repo.ping), 5.0)
        checks["database"] = "ok"
    except Exception as exc:
        checks["database"] = f"error: {type(exc).__name__}"
    for pool in (state.plan_pool, state.slot_pool):
        ready = pool.ready_count
        state.metrics.workers_ready.labels(pool.name).set(ready)
        checks[f"{pool.name}_workers"] = f"{ready}/{pool.size}"
    ok = checks["database"] == "ok" and state.plan_pool.ready_count and state.slot_pool.ready_count
    body = {"status": "ready" if ok else "not_ready", "checks": checks}
    return JSONResponse(body, status_code=200 if ok else 503)


@router.get("/metrics", summary="Prometheus metrics", response_class=Response)
async def metrics(request: Request) -> Response:
    """The text exposition format of this instance's registry."""
    registry: Metrics = request.app.state.metrics
    return Response(registry.render(), media_type=CONTENT_TYPE_LATEST)
