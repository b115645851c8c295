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
* the member flights are stored as today's rows, each view carrying ``uav`` and
  ``fleet_flight`` (the fleet flight's id), so any replica answers ``GET``.

The coordinator lives with the instance that started the flight: a member taken over by
another instance (its lease ran out) is held there, not flown on alone.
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

from mavlink_bridge.errors import BridgeError
from mavlink_bridge.flight.fleet import (
    FleetCoordinator,
    FleetState,
    HoldVehicle,
    SendTarget,
    aggregate_state,
)
from planner import InvalidProblem, OnlineConfig
from service.api.errors import ConflictError, NotFoundError, RequestInvalidError
from service.api.flights import TERMINAL, FlightManager, LiveFlight, PreparedFlight
from service.api.plan_flights import PlanFlights, _PlanSlot, session_config, slot_answer
from service.api.schemas import FlightRequest
from service.db import DecisionRecord, Repository, SlotTakenError

__all__ = ["FleetFlights", "is_fleet_result", "member_plan"]

log = logging.getLogger("skycast.flights")
DRIVER_PERIOD_S = 0.02  # how often the driver looks at its members and the schedule
DEFAULT_SEPARATION_M = 10.0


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
    inbox: list[tuple[int, list[dict[str, Any]]]] = field(default_factory=list)
    fed: int = 0  # the last session slot handed to the coordinator
    polled_at: float = 0.0
    totals: dict[str, float] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)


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
        if live.guided is not None and live.guided.state not in TERMINAL:
            log.warning("fleet flight %s: member %s taken over: held", live.fleet_id, live.uav)
            live.guided.abort(
                "hold",
                f"fleet flight {live.fleet_id}: taken over by another instance; a fleet "
                "member is held, never flown on without its fleet",
            )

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
            names, vehicles, configs, body, separation_of(request, result), plan_id=plan_id
        )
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
    ) -> LiveFleet:
        """A member session per UAV, every claim (all or none), every vehicle in control."""
        fleet_id = uuid.uuid4().hex
        prepared: list[PreparedFlight] = []
        for name in names:
            config, slots = configs[name]
            session = self.repo.create_session(config, slots, plan_id=plan_id)
            member_body = body.model_copy(update={"vehicle": vehicles[name], "vehicles": None})
            prepared.append(self.flights.prepare(session.id, member_body, uav=name))
        lives = self.flights.claim(prepared, fleet_id)  # all or none (409)
        self._take_control(lives, prepared)
        starts = {p.uav or "": p.start_m for p in prepared}
        return LiveFleet(
            fleet_id,
            plan_id,
            {name: live for name, live in zip(names, lives, strict=True)},
            {},
            FleetCoordinator(starts, min_separation_m, prepared[0].settings.slots),
            prepared[0].settings.slot_wall_s,
        )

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
        fleet = self._launch(names, vehicles, configs, body, separation)
        fleet.session_id, fleet.session_pk = session_id, session.pk
        self._run(fleet)
        return self._view(fleet)

    def session_decided(self, session_id: str, slot: int, answer: dict[str, Any]) -> None:
        """A fleet session's slot answer (non-blocking): queued for its flight's driver."""
        fleet = self._fleet_of_session(session_id)
        if fleet is None or not isinstance(answer.get("uavs"), list):
            return
        with self._lock:
            fleet.inbox.append((slot, list(answer["uavs"])))

    def session_view(self, session_id: str) -> dict[str, Any]:
        """``GET /v1/sessions/{id}/flight`` of a fleet session (the driving instance's)."""
        fleet = self._fleet_of_session(session_id, ended=True)
        if fleet is None:
            raise NotFoundError(f"session {session_id} has no flight here")
        return self._view(fleet)

    def session_abort(self, session_id: str, action: str) -> dict[str, Any]:
        """``POST /v1/sessions/{id}/flight/abort`` of a fleet session: every vehicle."""
        fleet = self._fleet_of_session(session_id, ended=True)
        if fleet is None:
            raise NotFoundError(f"session {session_id} has no flight here")
        self._abort_fleet(fleet, action)
        return self._view(fleet)

    def session_ended(self, session_id: str) -> bool:
        """``DELETE /v1/sessions/{id}``: a fleet session's flight is held; True if it had one."""
        fleet = self._fleet_of_session(session_id)
        if fleet is None:
            return False
        self._abort_fleet(fleet, "hold")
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
                    return
                time.sleep(DRIVER_PERIOD_S)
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
        return False

    def _watch(self, fleet: LiveFleet, now: float) -> dict[str, str]:
        """Every member's state; a change goes to the coordinator (a failsafe holds the rest).

        Called again just before a slot is released, so that a member that failed meanwhile
        holds the fleet before the others are sent a slot it will not fly (the window left
        is between this look and the send, a few milliseconds).
        """
        states: dict[str, str] = {}
        for uav, live in fleet.members.items():
            guided = live.guided
            state = "failed" if guided is None else guided.state
            states[uav] = state
            if fleet.seen.get(uav) != state:
                fleet.seen[uav] = state
                reason = None if guided is None else guided.view().get("reason")
                self._apply(fleet, fleet.coordinator.member(uav, state, reason, now))
        return states

    def _feed_session(self, fleet: LiveFleet, now: float) -> None:
        """A fleet session's decisions (the inbox, and the database now and then) to the
        coordinator, in slot order."""
        decided: dict[int, list[dict[str, Any]]] = {}
        with self._lock:
            for slot, uavs in fleet.inbox:
                decided[slot] = uavs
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
                item = self._member_slot(fleet, slot, uav, part)
                point = item.decision.breaking_point_m
                self._apply(fleet, coordinator.decide(uav, slot, (point[0], point[1]), now, item))

    def _member_slot(
        self, fleet: LiveFleet, slot: int, uav: str, part: dict[str, Any]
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
        return _PlanSlot(decision, None)

    def _apply(self, fleet: LiveFleet, commands: list[SendTarget | HoldVehicle]) -> None:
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
            coordinator = fleet.coordinator.view()
            holding = fleet.coordinator.state is FleetState.HOLDING
            aborted = fleet.coordinator.state is FleetState.ABORTED
        states = [str(v["state"]) for v in flights.values()]
        state = aggregate_state(states, holding=holding)
        if aborted and all(s in TERMINAL for s in states) and state != "failed":
            state = "aborted"
        return {
            "id": fleet.id,
            "plan": fleet.plan_id,
            "session": fleet.session_id,
            "state": state,
            "fleet": True,
            "flights": flights,
            **coordinator,
        }

    def _stored_members(self, plan_id: str) -> dict[str, dict[str, Any]]:
        """The newest fleet flight's member views of ``plan_id``, from the database."""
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

    def _stored_view(self, plan_id: str) -> dict[str, Any]:
        members = self._stored_members(plan_id)
        if not members:
            raise NotFoundError(f"plan {plan_id} has no flight")
        first = next(iter(members.values()))
        reasons = [v.get("reason") for v in members.values() if v.get("reason")]
        return {
            "id": first.get("fleet_flight"),
            "plan": plan_id,
            "session": None,
            "state": aggregate_state(str(v["state"]) for v in members.values()),
            "fleet": True,
            "reason": reasons[0] if reasons else None,
            "flights": members,
        }
