"""A fleet plan flown live (issue 25): ``POST /v1/plans/{id}/flight`` with ``vehicles``.

Each UAV of the plan is flown by today's machinery, unchanged: the UAV's own part of the
plan (its breaking points, powers, rates, trajectory) becomes a one-UAV session of its own
(linked to the plan, as a plan's flight is), flown by a :class:`~service.api.flights.LiveFlight`
on its vehicle (its claim, states, failsafes, telemetry and flown rate as today).  What is
new sits above them:

* the claims are taken together (:meth:`~service.api.flights.FlightManager.claim`, one
  transaction): a vehicle held by another flight is a 409 and nothing is claimed or armed;
* one driver thread per fleet flight feeds slot n of every UAV at ``t_ready + (n-1) tau``
  (``t_ready``: every vehicle at its q[0]) through a
  :class:`~mavlink_bridge.flight.fleet.FleetCoordinator`, which releases a slot only when
  every pair of next segments keeps ``min_separation_m`` and holds every vehicle otherwise,
  and holds the others where they are when one member enters a failsafe;
* before anything is claimed or armed, the hops from each vehicle to its q[0] and the
  finish legs are checked pairwise (:meth:`FleetFlights._check_transits`, 409 naming
  the pair); no slot goes out before every vehicle is at its q[0]; at every look the
  members' reported positions are checked (too close, or predicted too close on the way
  to their targets, holds every vehicle);
* the member flights are stored as today's rows, each view carrying ``uav``,
  ``fleet_flight`` (the fleet flight's id) and ``fleet_coordinator`` (the coordinator's
  part of the fleet view), and the member sessions are linked to the plan or the fleet
  session (``plan_flights``), so any replica answers ``GET`` and carries out an abort
  through the database;
* with a shared band, each member's path and flown rates take the other vehicles'
  planned and flown positions as interference (:func:`shared_figures`).

The coordinator lives with the instance that started the flight: a member taken over by
another instance (its lease ran out) is held there, with the reason stored for the fleet
view, not flown on alone.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mavlink_bridge.errors import BridgeError
from mavlink_bridge.flight.encoding import GLOBAL_POSITION_INT_ID, MAV_CMD_SET_MESSAGE_INTERVAL
from mavlink_bridge.flight.fleet import (
    FleetCoordinator,
    FleetState,
    HoldVehicle,
    MemberMotion,
    SendTarget,
    aggregate_state,
    transit_conflict,
)
from mavlink_bridge.flight.transit import Transit
from planner import InvalidProblem, OnlineConfig
from planner.model import normalised_gains
from service.api.errors import ConflictError, NotFoundError, RequestInvalidError
from service.api.flights import (
    FLOWN_TOTALS,
    TERMINAL,
    FlightManager,
    LiveFlight,
    PreparedFlight,
    _vehicle_and_home_m,
)
from service.api.flown import FlownRates, SlotPlan, _trapezoid_mean
from service.api.plan_flights import PlanFlights, _PlanSlot, session_config, slot_answer
from service.api.schemas import FlightRequest
from service.api.transit import transit_planner_for
from service.db import DecisionRecord, Repository, SlotTakenError

__all__ = ["FleetFlights", "is_fleet_result", "member_plan"]

log = logging.getLogger("skycast.flights")
DRIVER_PERIOD_S = 0.02  # how often the driver looks at its members and the schedule
DEFAULT_SEPARATION_M = 10.0
FIGURES_PERIOD_S = 0.5  # how often the fleet's flown figures (shared bands) are refreshed


def is_fleet_result(result: dict[str, Any]) -> bool:
    """A stored plan result of K >= 2 UAVs (CONTRACTS: ``uavs`` in the result)."""
    return isinstance(result.get("uavs"), list)


def member_plan(
    request: dict[str, Any], result: dict[str, Any], index: int
) -> tuple[str, dict[str, Any], dict[str, Any]]:
    """UAV ``index``'s own plan: its name, a one-UAV request and a one-UAV result."""
    entry = dict(request["uavs"][index])
    name = str(entry.pop("name"))
    single = {k: v for k, v in request.items() if k not in ("uavs", "fleet", "solver")}
    single["uav"] = entry
    part = result["uavs"][index]
    if part.get("name") != name:
        raise InvalidProblem("uavs", f"result UAV {index} is {part.get('name')!r}, not {name!r}")
    keys = ("breaking_points_m", "power_w", "rates_bps_hz", "velocities_mps", "trajectory")
    return name, single, {k: part[k] for k in keys if k in part}


def separation_of(request: dict[str, Any], result: dict[str, Any]) -> float:
    """The plan's d: the result's echo, else the request's, else the default 10 m."""
    for source in (result.get("fleet"), request.get("fleet")):
        if isinstance(source, dict) and source.get("min_separation_m") is not None:
            return float(source["min_separation_m"])
    return DEFAULT_SEPARATION_M


def bands_of(request: dict[str, Any], result: dict[str, Any]) -> str:
    """The plan's band mode: the result's echo, else the request's, else orthogonal."""
    for source in (result.get("fleet"), request.get("fleet")):
        if isinstance(source, dict) and source.get("bands"):
            return str(source["bands"])
    return "orthogonal"


@dataclass(eq=False)
class LiveFleet:
    """A fleet flight this instance drives."""

    id: str
    plan_id: str | None
    members: dict[str, LiveFlight]  # UAV name -> its flight, in the plan's order
    slots: dict[str, list[_PlanSlot]]
    coordinator: FleetCoordinator
    slot_wall_s: float
    seen: dict[str, str] = field(default_factory=dict)  # member states the driver saw
    t_ready: float | None = None
    # A fleet session's flight (plan_id is then None): its decisions, as they come.
    session_id: str | None = None
    session_pk: int | None = None
    inbox: list[tuple[int, list[dict[str, Any]], list[list[list[float]]] | None]] = field(
        default_factory=list
    )
    fed: int = 0  # the last session slot handed to the coordinator
    polled_at: float = 0.0
    totals: dict[str, float] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)
    wake: threading.Event = field(default_factory=threading.Event)  # a member changed state
    bands: str = "orthogonal"
    figures_at: float = 0.0
    part: dict[str, Any] | None = None  # the coordinator's part last handed to the members
    shared_cache: dict[tuple[str, int], dict[str, Any]] = field(default_factory=dict)


class FleetFlights:
    """Plan flights of one instance, fleets and single UAVs (the latter: :class:`PlanFlights`)."""

    def __init__(self, repo: Repository, flights: FlightManager, plans: PlanFlights) -> None:
        self.repo = repo
        self.flights = flights
        self.plans = plans
        self._fleets: dict[str, LiveFleet] = {}  # fleet flight id -> it
        self._lock = threading.Lock()

    # -- the plan routes --------------------------------------------------------
    def start(self, plan_id: str, body: FlightRequest) -> dict[str, Any]:
        """``POST /v1/plans/{id}/flight``: a fleet plan here, a one-UAV plan as today."""
        record = self.repo.get_plan(plan_id)
        if record is None:
            raise NotFoundError(f"no plan {plan_id!r}")
        if not is_fleet_result(record.result):
            return self.plans.start(plan_id, body)
        return self._start_fleet(plan_id, record.request, record.result, body)

    def view(self, plan_id: str) -> dict[str, Any]:
        """``GET /v1/plans/{id}/flight``: the fleet's flights (live here, else stored)."""
        if not self._is_fleet(plan_id):
            return self.plans.view(plan_id)
        fleet = self._live_fleet(plan_id)
        if fleet is not None:
            return self._view(fleet)
        return self._stored_view(plan_id)

    def abort(self, plan_id: str, action: str) -> dict[str, Any]:
        """``POST /v1/plans/{id}/flight/abort``: every vehicle of the fleet."""
        if not self._is_fleet(plan_id):
            return self.plans.abort(plan_id, action)
        fleet = self._live_fleet(plan_id)
        if fleet is not None:
            with fleet.lock:
                fleet.coordinator.abort(f"aborted by the operator: {action}", time.time())
        members = self._stored_members(plan_id)
        if not members:
            raise NotFoundError(f"plan {plan_id} has no flight")
        open_ = [v for v in members.values() if v["state"] not in TERMINAL]
        if not open_ and fleet is None:
            raise ConflictError(f"the fleet flight of plan {plan_id} has ended", plan=plan_id)
        for view in open_:
            with contextlib.suppress(ConflictError):  # it ended meanwhile
                self.flights.abort(view["session"], action, require_active=False)
        return self.view(plan_id)

    def _is_fleet(self, plan_id: str) -> bool:
        record = self.repo.get_plan(plan_id)
        if record is None:
            raise NotFoundError(f"no plan {plan_id!r}")
        return is_fleet_result(record.result)

    def resumed(self, live: LiveFlight) -> None:
        """A flight taken over here: a fleet member is held (its coordinator is gone)."""
        if live.fleet_id is None:
            self.plans.resumed(live)
            return
        log.warning("fleet flight %s: member %s taken over: held", live.fleet_id, live.uav)
        reason = (
            f"fleet flight {live.fleet_id}: {live.uav} taken over by another instance "
            "(its coordinator is gone); every member is held where it is, never flown on "
            "without its fleet"
        )
        record = self.repo.flights.get(live.id)
        previous = (record.view.get("fleet_coordinator") if record is not None else None) or {}
        # Stored with the member (before it ends): any replica's fleet view says why.
        live.fleet_part = {
            **previous,
            "coordinator": "holding",
            "reason": reason,
            "seq": int(previous.get("seq", 0)) + 1,
        }
        self._touch(live)
        if live.guided is not None and live.guided.state not in TERMINAL:
            live.guided.abort("hold", reason)  # (already held when the hold came first)
        self._hold_the_rest(live)

    def _hold_the_rest(self, live: LiveFlight) -> None:
        """The fleet's other open members: hold asked through the database, so that the
        instance driving (or next taking over) each holds it at once, even one whose
        vehicle this instance cannot reach."""
        key = self.repo.plan_of_session(live.session_pk)
        if key is None:
            return
        try:
            members = self._stored_members(key)
        except Exception:  # a hold of the rest must never break the take-over
            log.exception("fleet flight %s: its other members not held", live.fleet_id)
            return
        for uav, view in members.items():
            if (
                view.get("fleet_flight") == live.fleet_id
                and view.get("id") != live.id
                and view["state"] not in TERMINAL
            ):
                log.warning("fleet flight %s: hold asked for %s", live.fleet_id, uav)
                self.repo.flights.request_abort(str(view["id"]), "hold")

    # -- starting --------------------------------------------------------------------
    def _vehicles(self, names: list[str], body: FlightRequest) -> dict[str, str]:
        if body.vehicle is not None:
            raise RequestInvalidError(
                "vehicle", "this plan is a fleet's: give vehicles {UAV_NAME: VEHICLE_NAME}"
            )
        vehicles = body.vehicles
        if vehicles is None:
            raise RequestInvalidError(
                "vehicles", f"required for a fleet: a vehicle for each of {', '.join(names)}"
            )
        missing = [n for n in names if n not in vehicles]
        unknown = [n for n in vehicles if n not in names]
        if missing or unknown:
            raise RequestInvalidError(
                "vehicles",
                "every UAV exactly once ("
                + ", ".join(names)
                + ")"
                + (f"; missing {', '.join(missing)}" if missing else "")
                + (f"; not in the plan: {', '.join(unknown)}" if unknown else ""),
            )
        seen: dict[str, str] = {}
        for uav in names:
            vehicle = vehicles[uav]
            if vehicle in seen:
                raise RequestInvalidError(
                    f"vehicles.{uav}", f"vehicle {vehicle!r} is also {seen[vehicle]}'s"
                )
            seen[vehicle] = uav
        return {uav: vehicles[uav] for uav in names}

    def _start_fleet(
        self,
        plan_id: str,
        request: dict[str, Any],
        result: dict[str, Any],
        body: FlightRequest,
    ) -> dict[str, Any]:
        names = [str(u.get("name")) for u in request.get("uavs", [])]
        vehicles = self._vehicles(names, body)
        if self._live_fleet(plan_id) is not None or any(
            v["state"] not in TERMINAL for v in self._stored_members(plan_id).values()
        ):
            raise ConflictError(f"plan {plan_id} already flies", plan=plan_id)
        for vehicle in vehicles.values():
            self.flights.fleet.connection(vehicle)  # 404 for an unknown vehicle
        parts: dict[str, tuple[dict[str, Any], OnlineConfig, list[_PlanSlot]]] = {}
        try:
            for index in range(len(names)):
                name, single, part = member_plan(request, result, index)
                config = session_config(single)
                parts[name] = (
                    config,
                    OnlineConfig.from_request(config),
                    self.plans._slots(plan_id, single, part),
                )
        except (InvalidProblem, KeyError, IndexError, TypeError) as exc:
            field_, message = (
                (exc.field, exc.message) if isinstance(exc, InvalidProblem) else ("uavs", str(exc))
            )
            raise RequestInvalidError(
                field_, f"this fleet plan cannot be flown live: {message}"
            ) from None
        configs = {name: (parts[name][0], parts[name][1].slots) for name in names}
        fleet = self._launch(
            names, vehicles, configs, body, separation_of(request, result), plan_id=plan_id,
            bands=bands_of(request, result),
        )  # fmt: skip
        fleet.slots = {name: parts[name][2] for name in names}
        self._run(fleet)
        return self._view(fleet)

    def _launch(
        self,
        names: list[str],
        vehicles: dict[str, str],
        configs: dict[str, tuple[dict[str, Any], int]],
        body: FlightRequest,
        min_separation_m: float,
        *,
        plan_id: str | None = None,
        session_id: str | None = None,
        bands: str = "orthogonal",
    ) -> LiveFleet:
        """A member session per UAV, the transits checked, every claim (all or none), every
        vehicle in control.

        The member sessions are linked (``plan_flights``) to the plan, or to the fleet
        session, so that any replica finds them (and nobody posts their slots by hand).
        """
        fleet_id = uuid.uuid4().hex
        prepared: list[PreparedFlight] = []
        for name in names:
            config, slots = configs[name]
            session = self.repo.create_session(config, slots, plan_id=plan_id or session_id)
            member_body = body.model_copy(update={"vehicle": vehicles[name], "vehicles": None})
            prepared.append(self.flights.prepare(session.id, member_body, uav=name))
        self._check_transits(prepared, body.finish, min_separation_m)  # 409: nothing armed
        lives = self.flights.claim(prepared, fleet_id)  # all or none (409)
        starts = {p.uav or "": p.start_m for p in prepared}
        fleet = LiveFleet(
            fleet_id,
            plan_id,
            {name: live for name, live in zip(names, lives, strict=True)},
            {},
            FleetCoordinator(starts, min_separation_m, prepared[0].settings.slots),
            prepared[0].settings.slot_wall_s,
            bands=bands,
        )
        for live in lives:
            live.on_state = fleet.wake.set
        self._take_control(lives, prepared)
        return fleet

    def _check_transits(
        self, prepared: list[PreparedFlight], finish: str, min_separation_m: float
    ) -> None:
        """The hops to q[0] and the finish legs, pairwise, before anything is claimed or armed.

        Each hop runs from where the vehicle is (it climbs straight up there) to its q[0]:
        straight, or the planned transit around the airspace; ``finish: rtl`` runs from the
        UAV's end to its vehicle's home (straight, as ArduPilot's RTL, or planned).  Their
        start times are unknown (every climb and every last slot ends at its own moment),
        so the check is timing-free (:func:`~mavlink_bridge.flight.fleet.transit_conflict`):
        any two paths keep ``min_separation_m`` as sets of points, so no two vehicles can
        meet whatever their speeds, lags or holds along them.  Two that do not are a 409
        naming the pair; the hops are not sequenced (the operator moves the vehicles apart
        or flies them one by one).  A vehicle that reports no position is a 409: its hop
        could not be checked.
        """
        hops: dict[str, list[tuple[float, float]]] = {}
        homes: dict[str, list[tuple[float, float]]] = {}
        for p in prepared:
            uav = p.uav or p.vehicle
            link = self.flights.fleet.link(p.vehicle)
            vehicle_m, home_m = _vehicle_and_home_m(link, p.origin)
            if vehicle_m is None:  # not streamed unasked (ArduPilot's SRx rates): ask once
                with contextlib.suppress(BridgeError):
                    link.command(MAV_CMD_SET_MESSAGE_INTERVAL, [GLOBAL_POSITION_INT_ID, 1e5])
                vehicle_m, home_m = _vehicle_and_home_m(link, p.origin)
            if vehicle_m is None:
                raise ConflictError(
                    f"{uav}: vehicle {p.vehicle!r} reports no position, so its hop to q[0] "
                    "cannot be checked for separation; nothing was armed",
                    vehicle=p.vehicle,
                )
            planner = transit_planner_for(p.config)
            end = p.config["uav"]["end_m"]
            end_m = (float(end[0]), float(end[1]))
            hops[uav] = self._transit_path("hop", planner, vehicle_m, p.start_m)
            if finish != "rtl":
                homes[uav] = [end_m]  # hover or land: the vehicle stays over its end
            elif home_m is None:
                raise ConflictError(
                    f"{uav}: vehicle {p.vehicle!r} reports no home, so its way home "
                    "(finish rtl) cannot be checked for separation; nothing was armed",
                    vehicle=p.vehicle,
                )
            else:
                homes[uav] = self._transit_path("home", planner, end_m, home_m)
        for paths, what in ((hops, "hops to q[0]"), (homes, f"finish ({finish}) legs")):
            conflict = transit_conflict(paths, min_separation_m)
            if conflict is not None:
                d, a, b = conflict
                raise ConflictError(
                    f"separation: the {what} of {a} and {b} come within {d:.2f} m of each "
                    f"other (min_separation_m {min_separation_m:g}); nothing was armed",
                    uavs=[a, b],
                )

    @staticmethod
    def _transit_path(
        kind: str, planner: Any, from_m: tuple[float, float], to_m: tuple[float, float]
    ) -> list[tuple[float, float]]:
        """The path a transit flies: planned around the airspace, else straight."""
        if planner is not None:
            transit = Transit.plan(kind, planner, from_m, to_m)
            if transit is not None:
                return [from_m, *transit.waypoints_m]
            # No allowed path: the member's own check refuses it (409 naming the leg).
        return [from_m, to_m]

    def _run(self, fleet: LiveFleet) -> None:
        with self._lock:
            self._fleets[fleet.id] = fleet
        threading.Thread(
            target=self._drive, args=(fleet,), name=f"fleet-flight-{fleet.id[:8]}", daemon=True
        ).start()

    # -- fleet sessions ------------------------------------------------------------------
    def start_session(self, session_id: str, body: FlightRequest) -> dict[str, Any]:
        """``POST /v1/sessions/{id}/flight`` of a fleet session: one vehicle per UAV.

        Each slot answer's UAV parts go to the coordinator as they are decided (and from
        the database, for slots decided on another replica).
        """
        session = self.repo.get_session(session_id)
        if session is None or session.status != "active":
            raise NotFoundError(f"no active session {session_id!r}")
        config = session.config
        names = [str(u.get("name")) for u in config["uavs"]]
        vehicles = self._vehicles(names, body)
        if self._fleet_of_session(session_id) is not None:
            raise ConflictError(f"session {session_id} already flies", session=session_id)
        if session.last_slot != 0:
            raise ConflictError(
                f"a live flight starts at slot 0; session {session_id} is at slot "
                f"{session.last_slot}",
                slot=session.last_slot,
            )
        for vehicle in vehicles.values():
            self.flights.fleet.connection(vehicle)  # 404 for an unknown vehicle
        configs: dict[str, tuple[dict[str, Any], int]] = {}
        try:
            for entry in config["uavs"]:
                single = {k: v for k, v in config.items() if k not in ("uavs", "fleet")}
                single["uav"] = {k: v for k, v in entry.items() if k != "name"}
                configs[str(entry["name"])] = (single, OnlineConfig.from_request(single).slots)
        except InvalidProblem as exc:
            raise RequestInvalidError(
                exc.field, f"this fleet session cannot be flown live: {exc.message}"
            ) from None
        fleet_config = config.get("fleet") or {}
        separation = float(fleet_config.get("min_separation_m", DEFAULT_SEPARATION_M))
        bands = str(fleet_config.get("bands") or "orthogonal")
        fleet = self._launch(
            names, vehicles, configs, body, separation, session_id=session_id, bands=bands
        )
        fleet.session_id, fleet.session_pk = session_id, session.pk
        self._run(fleet)
        return self._view(fleet)

    def session_decided(
        self,
        session_id: str,
        slot: int,
        answer: dict[str, Any],
        users: list[list[list[float]]] | None = None,
    ) -> None:
        """A fleet session's slot answer (non-blocking): queued for its flight's driver.

        ``users`` (per group, the slot's) are kept for the members' flown rates.
        """
        fleet = self._fleet_of_session(session_id)
        if fleet is None or not isinstance(answer.get("uavs"), list):
            return
        with self._lock:
            fleet.inbox.append((slot, list(answer["uavs"]), users))
        fleet.wake.set()

    def session_view(self, session_id: str) -> dict[str, Any]:
        """``GET /v1/sessions/{id}/flight`` of a fleet session: live here, else stored.

        The member sessions are linked to the fleet session as a plan's are
        (``plan_flights``), so any replica finds the members' stored rows.
        """
        fleet = self._fleet_of_session(session_id, ended=True)
        if fleet is not None:
            return self._view(fleet)
        return self._stored_view(session_id, session=True)

    def session_abort(self, session_id: str, action: str) -> dict[str, Any]:
        """``POST /v1/sessions/{id}/flight/abort`` of a fleet session: every vehicle.

        On another replica than the driving one the abort goes through the database to
        each member (the driving instance applies it within a poll; its driver then
        gives every other member the same action: :meth:`_watch`).
        """
        fleet = self._fleet_of_session(session_id, ended=True)
        if fleet is not None:
            self._abort_fleet(fleet, action)
            return self._view(fleet)
        self._abort_stored(session_id, action)
        return self._stored_view(session_id, session=True)

    def _abort_stored(self, key: str, action: str) -> None:
        """Every open member of the newest fleet flight of ``key`` (plan or session id)."""
        members = self._stored_members(key)
        if not members:
            raise NotFoundError(f"{key} has no fleet flight")
        open_ = [v for v in members.values() if v["state"] not in TERMINAL]
        if not open_:
            raise ConflictError(f"the fleet flight of {key} has ended", state="ended")
        for view in open_:
            with contextlib.suppress(ConflictError, NotFoundError):  # it ended meanwhile
                self.flights.abort(view["session"], action, require_active=False)

    def session_ended(self, session_id: str) -> bool:
        """``DELETE /v1/sessions/{id}``: a fleet session's flight is held; True if it had one."""
        fleet = self._fleet_of_session(session_id)
        if fleet is not None:
            self._abort_fleet(fleet, "hold")
            return True
        # Driven by another replica (or nobody): every open member held through the database.
        members = self._stored_members(session_id)
        if all(v["state"] in TERMINAL for v in members.values()):
            return bool(members)
        with contextlib.suppress(ConflictError, NotFoundError):  # it ended meanwhile
            self._abort_stored(session_id, "hold")
        return True

    def _abort_fleet(self, fleet: LiveFleet, action: str) -> None:
        with fleet.lock:
            fleet.coordinator.abort(f"aborted by the operator: {action}", time.time())
        for live in fleet.members.values():
            if live.guided is not None and live.guided.state not in TERMINAL:
                with contextlib.suppress(ConflictError, NotFoundError):
                    self.flights.abort(live.session_id, action, require_active=False)

    def _fleet_of_session(self, session_id: str, ended: bool = False) -> LiveFleet | None:
        """This instance's fleet flight of ``session_id`` (not ended, unless ``ended``)."""
        with self._lock:
            fleets = [f for f in self._fleets.values() if f.session_id == session_id]
        for fleet in reversed(fleets):
            running = any(
                live.guided is not None and live.guided.state not in TERMINAL
                for live in fleet.members.values()
            )
            if running or ended:
                return fleet
        return None

    def _take_control(self, lives: list[LiveFlight], prepared: list[PreparedFlight]) -> None:
        """Every vehicle at once; one that fails holds (aborts) the others, and is raised."""
        errors: dict[int, BaseException] = {}

        def run(i: int) -> None:
            try:
                self.flights.take_control(lives[i], prepared[i])
            except BaseException as exc:  # raised below, in the request's thread
                errors[i] = exc

        threads = [threading.Thread(target=run, args=(i,)) for i in range(len(lives))]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        if not errors:
            return
        first = min(errors)
        why = " ".join(str(errors[first]).split()) or type(errors[first]).__name__
        for i, live in enumerate(lives):
            if i not in errors and live.guided is not None:
                live.guided.abort(
                    "hold", f"fleet start failed on {prepared[first].uav}: {why}; held"
                )
        raise errors[first]

    # -- driving -----------------------------------------------------------------------
    def _drive(self, fleet: LiveFleet) -> None:
        """Watch the members and feed the slots through the coordinator until all ended."""
        try:
            while not self.flights._stop.is_set():
                if self._step(fleet, time.time()):
                    self._publish(fleet, time.time(), final=True)
                    return
                self._publish(fleet, time.time())
                fleet.wake.wait(DRIVER_PERIOD_S)  # a member's state change wakes it at once
                fleet.wake.clear()
        except Exception:
            log.exception("fleet flight %s: driver failed; holding every vehicle", fleet.id)
            for live in fleet.members.values():
                if live.guided is not None and live.guided.state not in TERMINAL:
                    live.guided.abort("hold", f"fleet flight {fleet.id}: its driver failed")

    def _step(self, fleet: LiveFleet, now: float) -> bool:
        """One look: member states, then the next slot if due; True once every member ended."""
        with fleet.lock:
            coordinator = fleet.coordinator
            states = self._watch(fleet, now)
            if all(s in TERMINAL for s in states.values()):
                return True
            self._observe(fleet, now)
            if fleet.session_pk is not None:
                self._feed_session(fleet, now)
                return False
            if fleet.t_ready is None and all(s != "preparing" for s in states.values()):
                fleet.t_ready = now  # every vehicle at its q[0]: slot 1 is due now
            if fleet.t_ready is None or coordinator.state is not FleetState.FLYING:
                return False
            slot = coordinator.released + 1
            if now < fleet.t_ready + (slot - 1) * fleet.slot_wall_s:
                return False
            self._watch(fleet, now)
            if coordinator.state is not FleetState.FLYING:
                return False
            for uav in fleet.members:
                item = fleet.slots[uav][slot - 1]
                point = item.decision.breaking_point_m
                self._apply(fleet, coordinator.decide(uav, slot, (point[0], point[1]), now, item))
            self._watch(fleet, now)  # the release race: see _watch
        return False

    def _observe(self, fleet: LiveFleet, now: float) -> None:
        """The members' reported positions to the coordinator (too close holds them all)."""
        motions: dict[str, MemberMotion] = {}
        for uav, live in fleet.members.items():
            if live.guided is None:
                continue
            m = live.guided.motion()
            if m["position_m"] is not None:
                motions[uav] = MemberMotion(m["position_m"], m["target_m"], m["speed_mps"])
        self._apply(fleet, fleet.coordinator.observe(motions, now))

    def _watch(self, fleet: LiveFleet, now: float) -> dict[str, str]:
        """Every member's state; a change goes to the coordinator (a failsafe holds the rest).

        The release race: called just before a slot is released (a member that failed
        before holds the fleet, and nothing of that slot is sent) and again just after
        it, under the same lock: a member that failed between the first look and a send
        (its state change also wakes the driver at once) holds every vehicle right after,
        those just sent included.  No target is released once a failsafe is known; one
        sent in the same instant as a failsafe happens is held at the next look, as one
        sent an instant before it would be.

        An abort that came through the database (``POST .../abort`` on another replica)
        is the operator's: every other member gets the same action, not a fleet hold.
        """
        states: dict[str, str] = {}
        for uav, live in fleet.members.items():
            guided = live.guided
            state = "failed" if guided is None else guided.state
            states[uav] = state
            if fleet.seen.get(uav) != state:
                fleet.seen[uav] = state
                if state == "aborted" and live.abort_applied is not None:
                    self._operator_abort(fleet, live.abort_applied, now)
                    continue
                reason = None if guided is None else guided.view().get("reason")
                self._apply(fleet, fleet.coordinator.member(uav, state, reason, now))
        return states

    def _operator_abort(self, fleet: LiveFleet, action: str, now: float) -> None:
        coordinator = fleet.coordinator
        if coordinator.state in (FleetState.FLYING, FleetState.DONE):
            coordinator.abort(f"aborted by the operator: {action}", now)
        for live in fleet.members.values():
            if live.guided is not None and live.guided.state not in TERMINAL:
                live.abort_applied = live.abort_applied or action
                live.guided.abort(action)

    def _feed_session(self, fleet: LiveFleet, now: float) -> None:
        """A fleet session's decisions (the inbox, and the database now and then) to the
        coordinator, in slot order."""
        decided: dict[int, list[dict[str, Any]]] = {}
        users: dict[int, list[list[list[float]]] | None] = {}
        with self._lock:
            for slot, uavs, slot_users in fleet.inbox:
                decided[slot], users[slot] = uavs, slot_users
            fleet.inbox.clear()
        if now - fleet.polled_at >= self.flights.settings.flight_poll_s:
            fleet.polled_at = now
            assert fleet.session_pk is not None
            for record in self.repo.decisions(fleet.session_pk, after_slot=fleet.fed):
                if record.fleet is not None:
                    decided.setdefault(record.slot, record.fleet["uavs"])
        coordinator = fleet.coordinator
        if fleet.fed + 1 in decided:
            self._watch(fleet, now)
        while fleet.fed + 1 in decided and coordinator.state is FleetState.FLYING:
            slot = fleet.fed + 1
            fleet.fed = slot
            for part in decided[slot]:
                uav = str(part["name"])
                if uav not in fleet.members:
                    continue
                item = self._member_slot(fleet, slot, uav, part, users.get(slot))
                point = item.decision.breaking_point_m
                self._apply(fleet, coordinator.decide(uav, slot, (point[0], point[1]), now, item))
            self._watch(fleet, now)  # the release race: see _watch

    def _member_slot(
        self,
        fleet: LiveFleet,
        slot: int,
        uav: str,
        part: dict[str, Any],
        users: list[list[list[float]]] | None = None,
    ) -> _PlanSlot:
        """A UAV's part of a fleet session's slot answer as its member session's decision."""
        rates = [float(r) for r in part["rates_bps_hz"]]
        fleet.totals[uav] = fleet.totals.get(uav, 0.0) + sum(rates)
        body = {"fleet_session": fleet.session_id, "slot": slot, "uav": uav}
        digest = hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()
        decision = DecisionRecord(
            slot=slot,
            body_sha256=digest,
            breaking_point_m=[float(v) for v in part["breaking_point_m"]],
            power_w=[float(p) for p in part["power_w"]],
            rates_bps_hz=rates,
            slot_rate_bps_hz=sum(rates),
            total_rate_bps_hz=fleet.totals[uav],
            end_miss_m=0.0,
        )
        return _PlanSlot(decision, users)  # no users (decided elsewhere): no flown rate

    def _apply(self, fleet: LiveFleet, commands: list[SendTarget | HoldVehicle]) -> None:
        if commands:
            self._set_part(fleet)  # stored with each member before any of them ends
        for command in commands:
            live = fleet.members[command.uav]
            guided = live.guided
            if isinstance(command, HoldVehicle):
                if guided is not None and guided.state not in TERMINAL:
                    log.warning("fleet flight %s: holding %s: %s", fleet.id, command.uav,
                                command.reason)  # fmt: skip
                    guided.abort("hold", f"fleet hold: {command.reason}")
                continue
            self._send(fleet, live, command)

    def _send(self, fleet: LiveFleet, live: LiveFlight, command: SendTarget) -> None:
        item = command.payload
        assert isinstance(item, _PlanSlot)
        decision = item.decision
        arrived = time.perf_counter()
        body = {"plan": fleet.plan_id, "slot": decision.slot, "uav": command.uav}
        try:
            if not self.repo.add_decision(live.session_pk, body, decision):
                return  # the session was ended
        except SlotTakenError:
            pass
        except Exception:
            log.exception("fleet flight %s: %s slot %d not stored", fleet.id, command.uav,
                          decision.slot)  # fmt: skip
            return
        answer = slot_answer(decision)
        try:
            self.flights.decided(
                live.session_id, decision.slot, decision.breaking_point_m, arrived, answer,
                item.users, released=True,
            )  # fmt: skip
        except BridgeError as exc:
            log.warning("fleet flight %s: %s slot %d not flown: %s", fleet.id, command.uav,
                        decision.slot, exc)  # fmt: skip

    # -- what the members carry (any replica reads it) ----------------------------------
    def _set_part(self, fleet: LiveFleet, extra: dict[str, Any] | None = None) -> None:
        """The coordinator's part of the fleet view, on every member (stored with it)."""
        part = {
            **fleet.coordinator.view(),
            "fleet_flight": fleet.id,
            "plan": fleet.plan_id,
            "session": fleet.session_id,
            "bands": fleet.bands,
            **(extra or {}),
        }
        previous = fleet.part or {}
        if {k: v for k, v in previous.items() if k != "seq"} == part:
            return
        part["seq"] = int(previous.get("seq", 0)) + 1
        fleet.part = part
        for live in fleet.members.values():
            live.fleet_part = part
            self._touch(live)

    def _touch(self, live: LiveFlight) -> None:
        with self.flights._cv:
            live.dirty = True
            self.flights._cv.notify_all()

    def _publish(self, fleet: LiveFleet, now: float, final: bool = False) -> None:
        """After each look: the part if it changed; the shared-band figures now and then."""
        with fleet.lock:
            self._set_part(fleet)
        if fleet.bands != "shared" or not (final or now - fleet.figures_at >= FIGURES_PERIOD_S):
            return
        fleet.figures_at = now
        try:
            figures = shared_figures(fleet.members, fleet.shared_cache)
        except Exception:  # the figures must never stop a flight
            log.exception("fleet flight %s: shared-band flown rates not computed", fleet.id)
            return
        for uav, value in figures.items():
            live = fleet.members[uav]
            if live.fleet_figures != value:
                live.fleet_figures = value
                self._touch(live)

    # -- views ---------------------------------------------------------------------------
    def _live_fleet(self, plan_id: str) -> LiveFleet | None:
        with self._lock:
            fleets = [f for f in self._fleets.values() if f.plan_id == plan_id]
        return fleets[-1] if fleets else None

    def _view(self, fleet: LiveFleet) -> dict[str, Any]:
        flights = {}
        for uav, live in fleet.members.items():
            try:
                flights[uav] = (
                    self.flights.view(live.session_id) if live.guided is None else live.view()
                )
            except NotFoundError:
                continue
        with fleet.lock:
            part = {
                **fleet.coordinator.view(),
                "fleet_flight": fleet.id,
                "plan": fleet.plan_id,
                "session": fleet.session_id,
                "bands": fleet.bands,
            }
        return fleet_view(part, flights)

    def _stored_members(self, plan_id: str) -> dict[str, dict[str, Any]]:
        """The newest fleet flight's member views of ``plan_id`` (a plan's or a fleet
        session's id), from the database."""
        members: dict[str, dict[str, Any]] = {}
        fleet_id = None
        for session_id in self.repo.plan_sessions(plan_id):  # newest first
            record = self.repo.flights.latest(session_id)
            if record is None or record.view.get("fleet_flight") is None:
                continue
            if fleet_id is None:
                fleet_id = record.view["fleet_flight"]
            if record.view["fleet_flight"] != fleet_id:
                break
            try:
                view = self.flights.view(session_id)
            except NotFoundError:
                continue
            members[str(record.view.get("uav"))] = view
        return dict(reversed(list(members.items())))

    def _stored_view(self, key: str, session: bool = False) -> dict[str, Any]:
        """The fleet view from the members' stored rows (what any replica answers)."""
        members = self._stored_members(key)
        if not members:
            raise NotFoundError(f"{'session' if session else 'plan'} {key} has no flight")
        parts = [v["fleet_coordinator"] for v in members.values() if v.get("fleet_coordinator")]
        part: dict[str, Any] = max(parts, key=lambda p: int(p.get("seq", 0))) if parts else {}
        first = next(iter(members.values()))
        part = {
            **part,
            "fleet_flight": first.get("fleet_flight"),
            "plan": None if session else key,
            "session": key if session else None,
        }
        if "reason" not in part or part.get("reason") is None:
            reasons = [v.get("reason") for v in members.values() if v.get("reason")]
            part["reason"] = reasons[0] if reasons else None
        return fleet_view(part, members)


def fleet_view(part: dict[str, Any], flights: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """``GET …/flight`` of a fleet: the coordinator's part, each member's view, the totals.

    The fleet's flown-rate totals (issue 21's names) are the sums over the members of
    theirs (bit/s/Hz: with orthogonal bands each in its own band, with a shared band each
    with the others' flown positions as interference); ``tracking_error_m`` the largest
    ``max`` and the root mean square of the members' ``rms``.
    """
    states = [str(v["state"]) for v in flights.values()]
    coordinator = part.get("coordinator")
    state = aggregate_state(states, holding=coordinator == "holding")
    if coordinator == "aborted" and all(s in TERMINAL for s in states) and state != "failed":
        state = "aborted"
    totals: dict[str, Any] = {}
    for key in FLOWN_TOTALS[:3]:
        values = [v.get(key) for v in flights.values()]
        known = [float(x) for x in values if isinstance(x, (int, float))]
        totals[key] = sum(known) if known and len(known) == len(values) else None
    errors = [v.get("tracking_error_m") for v in flights.values()]
    known_errors = [e for e in errors if isinstance(e, dict)]
    totals["tracking_error_m"] = (
        {
            "rms": float(np.sqrt(np.mean([e["rms"] ** 2 for e in known_errors]))),
            "max": max(e["max"] for e in known_errors),
        }
        if known_errors and len(known_errors) == len(errors)
        else None
    )
    return {
        "id": part.get("fleet_flight"),
        "plan": part.get("plan"),
        "session": part.get("session"),
        "state": state,
        "fleet": True,
        "flights": flights,
        "coordinator": coordinator,
        "reason": part.get("reason"),
        "released_slot": part.get("released_slot"),
        "min_segment_distance_m": part.get("min_segment_distance_m"),
        "min_flown_distance_m": part.get("min_flown_distance_m"),
        "bands": part.get("bands"),
        **totals,
    }


def _user_gains(cfg: OnlineConfig, points_m: np.ndarray, users_m: np.ndarray) -> np.ndarray:
    """Normalised gains ``(M, U)`` of each user from a UAV at each of ``points_m``."""
    if len(users_m) == 0:
        return np.zeros((len(points_m), 0))
    single = users_m.reshape(-1, 1, 2)  # every user a group of one: its own gain
    present = np.ones(single.shape[:2], dtype=bool)
    return np.asarray(
        normalised_gains(points_m, single, present, cfg.altitude_m, cfg.gamma0, cfg.channel_model)
    )


def shared_rates(
    cfg: OnlineConfig,
    plan: SlotPlan,
    own_m: np.ndarray,
    others: list[tuple[np.ndarray, float]],
) -> np.ndarray:
    r"""UAV k's slot rate ``(M,)`` at ``own_m`` ``(M, 2)`` with the others' interference.

    ``others``: each other UAV's positions ``(M, 2)`` at the same times and its total
    power.  User u of k's group g (issue 25's shared band, as the planner's model):
    :math:`\mathrm{SINR}_u = p_g h_{ku} / (h_{ku} \sum_{j \in O_g} p_j + \sum_l P_l h_{lu}
    + 1)`, :math:`O_g` k's groups of larger group gain (least user gain), the group's rate
    the least over its users, k's rate the sum over its groups.
    """
    power = np.asarray(plan.power_w, dtype=float)
    total = np.zeros(len(own_m))
    groups = [np.asarray(u, dtype=float).reshape(-1, 2) for u in plan.users]
    own = [_user_gains(cfg, own_m, u) for u in groups]
    group_gain = np.stack(
        [g.min(axis=1) if g.shape[1] else np.zeros(len(own_m)) for g in own], axis=1
    )
    for g, users in enumerate(groups):
        if power[g] <= 0 or len(users) == 0:
            continue
        above = (group_gain > group_gain[:, [g]]) & (power > 0)[None, :]
        intra = (above * power[None, :]).sum(axis=1)[:, None] * own[g]
        inter = sum((p * _user_gains(cfg, where, users) for where, p in others),
                    np.zeros_like(own[g]))  # fmt: skip
        sinr = power[g] * own[g] / (intra + inter + 1.0)
        total += np.log2(1.0 + sinr).min(axis=1)
    return total


def _at(wall: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """Recorded positions ``(S, 4)`` (wall s, east, north, up) interpolated at ``wall``."""
    return np.stack(
        [np.interp(wall, samples[:, 0], samples[:, k]) for k in (1, 2)], axis=1
    )


def shared_figures(
    members: dict[str, LiveFlight],
    cache: dict[tuple[str, int], dict[str, Any]] | None = None,
) -> dict[str, tuple[dict[int, dict[str, Any]], dict[str, Any]]]:
    """Each member's flown figures with one shared band (issue 21's names, per slot and
    in total): its own ``planned_rate_bps_hz`` and ``tracking_error_m``, and its
    ``path_rate_bps_hz`` / ``flown_rate_bps_hz`` with the other UAVs' planned / flown
    positions at the same instants (and their slot powers) as interference.

    A slot is counted once every member has it planned and positions over its window.
    ``cache``: the complete slots' rows, kept between calls (a long flight stays cheap).
    """
    cache = {} if cache is None else cache
    own: dict[str, tuple[FlownRates, np.ndarray, float | None, dict[int, dict[str, Any]]]] = {}
    for uav, live in members.items():
        if live.guided is None or live.rates is None:
            return {}
        samples = live.guided.flown()
        t1 = live.guided.controller.t1
        with live._rates_lock:
            per_slot, _ = live.rates.view(t1, samples)
        own[uav] = (live.rates, np.asarray(samples, dtype=float).reshape(-1, 4), t1, per_slot)
    out: dict[str, tuple[dict[int, dict[str, Any]], dict[str, Any]]] = {}
    for uav, (rates, flown, t1, per_slot) in own.items():
        cfg, tau, speedup = rates._channel(), rates.slot_duration_s, rates.speedup
        rows: dict[int, dict[str, Any]] = {}
        sums = {"planned_rate_bps_hz": 0.0, "path_rate_bps_hz": 0.0, "flown_rate_bps_hz": 0.0}
        complete = 0
        for slot, figures in sorted(per_slot.items()):
            cached = cache.get((uav, slot))
            if cached is not None:
                rows[slot] = cached
                complete += 1
                for key in sums:
                    sums[key] += float(cached[key])
                continue
            plan = rates.plans.get(slot)
            others = [(o[0].plans.get(slot), o[1]) for u, o in own.items() if u != uav]
            if plan is None or t1 is None or any(p is None or len(f) == 0 for p, f in others):
                continue
            offsets, planned = plan.path(tau)
            wall = t1 + ((slot - 1) * tau + offsets) / speedup
            usable = wall <= min([flown[-1, 0], *(f[-1, 0] for _, f in others)])
            count = int(np.count_nonzero(usable))
            if count == 0:
                continue
            wall, offsets, planned = wall[:count], offsets[:count], planned[:count]
            flown_others, planned_others = [], []
            for other, track in others:
                assert other is not None
                p_total = float(np.sum(other.power_w))
                flown_others.append((_at(wall, track), p_total))
                o_t, o_pos = other.path(tau)
                o_planned = np.stack(
                    [np.interp(offsets, o_t, o_pos[:, 0]), np.interp(offsets, o_t, o_pos[:, 1])],
                    axis=1,
                )
                planned_others.append((o_planned, p_total))
            row = {
                **figures,
                "path_rate_bps_hz": _trapezoid_mean(
                    shared_rates(cfg, plan, planned, planned_others), offsets
                ),
                "flown_rate_bps_hz": _trapezoid_mean(
                    shared_rates(cfg, plan, _at(wall, flown), flown_others), offsets
                ),
                "complete": bool(figures.get("complete")) and count == len(usable),
            }
            rows[slot] = row
            if row["complete"]:
                cache[(uav, slot)] = row
                complete += 1
                for key in sums:
                    sums[key] += float(row[key])
        errors = [r["tracking_error_m"] for r in rows.values() if r["complete"]]
        totals: dict[str, Any] = {k: (v if complete else None) for k, v in sums.items()}
        totals["tracking_error_m"] = (
            {
                "rms": float(np.sqrt(np.mean([e["rms"] ** 2 for e in errors]))),
                "max": max(e["max"] for e in errors),
            }
            if errors
            else None
        )
        out[uav] = rows, totals
    return out
