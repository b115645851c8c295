"""Application factory and lifespan: database, solver pools and vehicle links.

``create_app(settings)`` builds the FastAPI app; the resources are created in
the lifespan from the settings that :func:`~service.settings.get_settings`
resolves to (a test's ``dependency_overrides`` included) and kept in
:class:`AppState` on ``app.state.skycast``.
"""

from __future__ import annotations

import asyncio
import gc
import logging
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi_offline import FastAPIOffline

from planner.warmup import example_request
from service.api.deps import AppState, StrictQuery
from service.api.errors import install_error_handlers
from service.api.fleet import Fleet
from service.api.fleet_flights import FleetFlights
from service.api.flights import FlightManager
from service.api.metrics import Metrics
from service.api.middleware import BodyLimitMiddleware, JsonBodyMiddleware, MetricsMiddleware
from service.api.mqtt import MqttFeed
from service.api.plan_flights import PlanFlights
from service.api.routes import events, feeds, flights, health, plans, sessions, ui, vehicles
from service.api.scheduler import WallScheduler
from service.api.slotpath import SlotFastPath, slot_route
from service.api.tasks import cheap_slot
from service.api.workers import WorkerPool
from service.db import Repository, make_engine
from service.settings import Settings, get_settings

log = logging.getLogger("skycast.service")

DESCRIPTION = """\
Plans a multicasting UAV's trajectory and NOMA power (offline plans and
online sessions, slot by slot over HTTP or WebSocket) and flies plans as
verified MAVLink missions on configured vehicles.  Units: metres in a local
east-north frame, seconds, watts, bit/s/Hz.  With `SKYCAST_API_TOKEN` set,
every `/v1` route needs `Authorization: Bearer <token>`.

Not listed below (OpenAPI has no WebSockets): `WS /v1/sessions/{session_id}/stream`
takes the same JSON messages as `POST /v1/sessions/{session_id}/slots` and answers
each with the same decision JSON, or an error message (the HTTP error body plus
`status`); the token may also be given as `?token=`.
`WS /v1/vehicles/{name}/telemetry` (same token rules) sends one JSON message per
vehicle position (at most 10 per second), per live-flight state change, per target
sent and per target reached, each with `type`: `position`, `flight`, `target`,
`reached` or `status` (the vehicle's STATUSTEXT).

`GET /v1/sessions/{session_id}/events` is a server-sent event stream (`text/event-stream`)
for watching a session: a `session` event (the history plus `start_m`, `end_m`,
`max_power_w`, `min_rates_bps_hz`, `airspace`, `slot_groups`), a `decision` event per
stored slot (the slot answer plus the slot's `groups` as posted, from any replica), then
`flight` (`{"id", "vehicle", "state"}`, once, when the session is flown live), then `end`
(`{"status": "complete" | "ended"}`).  The token is the usual header (read it with
`fetch`, not `EventSource`), so it is never in a URL.  A browser's WebSocket, which
cannot set headers, may send the token as the subprotocol
`skycast.bearer.<base64url(token)>` next to `skycast` (answered with `skycast`).

The dashboard is at `/ui/` (`/` redirects there); it uses only these routes.

Errors are JSON `{"error", "detail", ...}`; 422 adds `field`, the dotted path of the
first bad field (also at the start of `detail`), or `infeasible`, the planner's diagnosis.
"""


def resolve_settings(app: FastAPI) -> Settings:
    """The instance's settings: an override of the ``get_settings`` dependency, else the
    settings given to :func:`create_app`, else the environment's."""
    provider = app.dependency_overrides.get(get_settings)
    given: Settings | None = getattr(app.state, "given_settings", None)
    settings = provider() if provider is not None else given or get_settings()
    assert isinstance(settings, Settings)
    return settings


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    """Open the database and start the pools; close everything on shutdown."""
    settings = resolve_settings(app)
    metrics: Metrics = app.state.metrics
    engine = make_engine(settings.database_url, sqlite_synchronous=settings.sqlite_synchronous)
    repo = Repository(engine)
    await asyncio.to_thread(repo.prepare_schema, settings.db_auto_upgrade)
    plan_pool = WorkerPool("plan", settings.plan_workers, nice=settings.plan_worker_nice)
    slot_pool = WorkerPool("slot", settings.slot_workers, inline=_inline_rule(settings))
    await asyncio.gather(plan_pool.start(wait=False), slot_pool.start(wait=False))
    try:
        await asyncio.gather(
            plan_pool.wait_ready(), slot_pool.wait_ready(), slot_pool.try_inline(*_inline_trial())
        )
    except TimeoutError:
        log.error("solver workers did not start in time; /readyz reports it")
    fleet = Fleet(settings.vehicles, settings.vehicle_status_wait_s)
    live = FlightManager(settings, repo, fleet, metrics)
    # Issue 21: POST /v1/plans/{id}/flight; set before the supervisor starts, which may
    # take a plan's flight over at once (and must then feed it).
    # Issue 25: a fleet plan's flight (FleetFlights), a one-UAV plan's through PlanFlights.
    live.plans = FleetFlights(repo, live, PlanFlights(repo, live))
    live.start()
    app.state.skycast = state = AppState(settings, repo, plan_pool, slot_pool, fleet, metrics, live)
    wall = WallScheduler(state, settings.clock_lease_s, settings.clock_poll_s).start()
    app.state.wall_scheduler = wall  # issue 23: its lease name and figures (tests, benches)
    mqtt = (
        MqttFeed(state, settings.mqtt_url, settings.mqtt_topics).start()
        if settings.mqtt_url
        else None
    )
    app.state.mqtt_feed = mqtt  # issue 23: None without SKYCAST_MQTT_URL
    # Everything imported and built so far lives as long as the process: out of the
    # collector's sight, a full collection walks only what requests create.  With the
    # planner, FastAPI and pymavlink loaded, each full collection otherwise held the
    # GIL for 50-120 ms, about once a second under a slot stream -- the p99 of a
    # slot's round trip (bench/bench_flight_latency.py).
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        if mqtt is not None:
            await mqtt.close()
        await wall.close()
        await asyncio.to_thread(live.close)
        await asyncio.gather(plan_pool.close(), slot_pool.close())
        await asyncio.to_thread(fleet.close)
        await asyncio.to_thread(repo.dispose)


def _inline_rule(settings: Settings) -> Callable[[str, Any], bool] | None:
    """Issue 24: which slot tasks run in the service process (None: none)."""
    limit = settings.slot_inline_max_users
    if limit <= 0:
        return None
    return lambda task, payload: task == "slot" and cheap_slot(payload, limit)


def _inline_trial() -> tuple[str, dict[str, Any]]:
    """Issue 24: a cheap slot task for the in-process trial at start (the bundled paper
    example's first greedy slot)."""
    example = example_request()
    config = {k: example[k] for k in ("uav", "horizon", "channel", "groups")}
    config["policy"] = "greedy"
    users = [[list(user["position_m"]) for user in g["users"]] for g in example["groups"]]
    return "slot", {
        "config": config,
        "slot": 1,
        "previous_m": config["uav"]["start_m"],
        "users": users,
    }


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the application.

    Parameters
    ----------
    settings : Settings, optional
        Use these instead of the environment.  They are kept on ``app.state``,
        not installed in ``app.dependency_overrides``: with any override there,
        FastAPI re-analyses every dependency's signature on every request
        (about a millisecond per slot update); an override set there by a test
        still wins.

    Returns
    -------
    FastAPI
    """
    # /docs and /redoc load Swagger UI and ReDoc from the installed fastapi-offline
    # package (served under /static-offline-docs), never from a CDN: a field laptop
    # without internet still has its API documentation.  No validator badge either
    # (Swagger UI would fetch it from validator.swagger.io).
    app = FastAPIOffline(
        title="skycast",
        version="0.1.0",
        description=DESCRIPTION,
        lifespan=lifespan,
        dependencies=[StrictQuery],
        swagger_ui_parameters={"validatorUrl": None},
    )
    app.state.given_settings = settings
    app.state.metrics = metrics = Metrics()
    install_error_handlers(app)
    for module in (health, plans, sessions, feeds, flights, vehicles):
        app.include_router(module.router)
    app.include_router(flights.plan_router)
    app.include_router(flights.plan_stream_router)
    app.include_router(sessions.stream_router)
    app.include_router(vehicles.stream_router)
    app.include_router(events.router)
    app.include_router(ui.router)
    app.mount("/ui/static", ui.assets, name="ui-static")
    # Innermost: the slot route's common case without FastAPI's per-request work (issue 24),
    # inside every middleware below.
    app.add_middleware(SlotFastPath, route=slot_route(sessions.router.routes))
    effective = settings or get_settings()
    if effective.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=effective.cors_origins,
            allow_methods=["*"],
            allow_headers=["*"],
        )

    def body_limit() -> int:
        state: AppState | None = getattr(app.state, "skycast", None)
        return state.settings.max_body_bytes if state is not None else effective.max_body_bytes

    app.add_middleware(JsonBodyMiddleware)
    app.add_middleware(BodyLimitMiddleware, limit=body_limit)
    app.add_middleware(MetricsMiddleware, metrics=metrics)
    return app
