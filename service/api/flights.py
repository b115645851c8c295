"""Live flights: the service drives one :class:`~mavlink_bridge.flight.GuidedFlight` per flying
session, persists it on every change and shares it with the other replicas.

Who flies what is decided in the database, not in memory: a flight and its
vehicle's claim are stored together (:meth:`~service.db.FlightStore.create`;
the claim's key is the vehicle name, so exactly one of two racing replicas
wins).  The instance that won drives the flight over the Fleet's link and
renews the claim's lease.  Every event of the flight (state change, target
sent, target reached) marks it dirty; a writer thread stores the
controller's snapshot and view, so that

* any replica answers ``GET .../flight`` (its own live view, or the stored one);
* a slot decided on another replica reaches the driving one within
  ``SKYCAST_FLIGHT_POLL_S`` (it reads the decisions it has not flown yet);
* an instance killed mid-flight is replaced: once its lease has run out,
  another instance (or the restarted one) takes the claim over and resumes
  the flight from the stored snapshot, then flies the decisions it has not
  flown.  The vehicle holds its last target meanwhile.  A target sent in the
  last instant before the kill and not yet stored is sent once more on
  resume (the same target again, which a position-holding autopilot treats
  as the target it already has), never a slot twice in sequence.

The flight's final state and the claim's release are one transaction.  On a
graceful shutdown the flights are left flying (claims kept): the next
instance resumes them.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from mavlink_bridge import Origin, airspace_target_check, fence_for_result
from mavlink_bridge.errors import BridgeError
from mavlink_bridge.flight import TERMINAL_STATES, FlightSettings, GuidedFlight, TargetCheck
from mavlink_bridge.flight.base import FlightChanges
from mavlink_bridge.flight.encoding import enu_of
from mavlink_bridge.flight.fence import enable_fence
from mavlink_bridge.flight.limits import LimitsCheck, VehicleLimits, refusal
from mavlink_bridge.link import VehicleLink
from service.api.errors import ConflictError, NotFoundError, RequestInvalidError
from service.api.fleet import Fleet
from service.api.flown import FlownRates, SlotPlan
from service.api.metrics import Metrics
from service.api.relay import TelemetryRelay
from service.api.schemas import FlightRequest
from service.api.telemetry import Subscriber, TelemetryHub
from service.api.transit import check_transits, transit_planner_for
from service.db import (
    ClaimRecord,
    FlightRecord,
    NewFlight,
    Repository,
    SessionFlyingError,
    VehicleClaimedError,
    WholeSaveNeeded,
)
from service.db.repository import new_id
from service.settings import Settings

log = logging.getLogger("skycast.flights")
TERMINAL = frozenset(str(s) for s in TERMINAL_STATES)
SOFT_SAVE_PERIOD_S = 1.0  # positions alone refresh the stored view at most this often
ABORT_WAIT_S = 5.0
IN_FLIGHT_GRACE_S = 2.0  # a slot update being decided here is not also fed from the database
FLOWN_POSITION_RATE_HZ = 10.0  # GLOBAL_POSITION_INT asked for the flown rate (issue 21)
FLOWN_TOTALS = ("planned_rate_bps_hz", "path_rate_bps_hz", "flown_rate_bps_hz", "tracking_error_m")


def target_check_for(config: dict[str, Any]) -> TargetCheck | None:
    """The session's extra target check (the controller's ``target_check`` hook).

    With ``airspace`` in the session's request, every target is checked before
    it is sent: the straight segment from the previous target may not enter a
    no-fly zone or leave the boundary -- the zones as the geofence holds them,
    without the planner's margin (:func:`mavlink_bridge.airspace_target_check`);
    a refused target is never sent and the flight holds with the reason.
    Without airspace there is no extra check; the controller's own check (reach
    within ``max_speed_mps`` * tau plus the acceptance radius, at the plan
    altitude) always runs.
    """
    return airspace_target_check(config.get("airspace"))


def _vehicle_and_home_m(
    link: VehicleLink, origin: Origin, wait_s: float = 2.0
) -> tuple[tuple[float, float] | None, tuple[float, float] | None]:
    """Where the vehicle is and its home, [east, north] m of ``origin`` (None: not reported)."""
    link.wait_heartbeat()
    end = time.monotonic() + wait_s
    status = link.status()
    while status.position is None and time.monotonic() < end:
        time.sleep(0.05)
        status = link.status()
    home = link.home(wait_s)
    vehicle_m = (
        None
        if status.position is None
        else enu_of(origin, status.position.lat_deg, status.position.lon_deg)
    )
    home_m = None if home is None else enu_of(origin, home.lat_deg, home.lon_deg)
    return vehicle_m, home_m


def limits_check_for(config: dict[str, Any]) -> LimitsCheck:
    """The refusal of a session (or plan) against the vehicle's limits read before arming.

    Refused (409 with the reason, before the vehicle arms): ``uav.max_speed_mps``
    above the vehicle's speed limit (WPNAV_SPEED / WP_SPD / MPC_XY_VEL_MAX),
    ``uav.max_accel_mps2`` (when the request has it) above its acceleration
    limit, or GUID_OPTIONS bit 6 set.  A limit the vehicle did not answer is
    not checked (:func:`mavlink_bridge.flight.limits.refusal`).
    """
    uav = config["uav"]
    speed = float(uav["max_speed_mps"])
    accel = uav.get("max_accel_mps2")
    accel_mps2 = None if accel is None else float(accel)

    def check(limits: VehicleLimits) -> str | None:
        return refusal(limits, speed, accel_mps2)

    return check


def flight_settings(
    config: dict[str, Any], slots: int, body: FlightRequest, arm_timeout_s: float = 120.0
) -> FlightSettings:
    """The controller's settings from a session's stored configuration and the flight request.

    Issue 21: ``guidance`` defaults to ``trajectory`` when the session has
    kinematics (``uav.max_accel_mps2``), else ``position``; ``trajectory``
    without kinematics is a 422 naming ``guidance``.  Positions are asked at
    10 Hz (the flown rate's samples).
    """
    uav, horizon = config["uav"], config["horizon"]
    kinematics = "max_accel_mps2" in uav
    guidance = body.guidance or ("trajectory" if kinematics else "position")
    if guidance == "trajectory" and not kinematics:
        raise RequestInvalidError(
            "guidance",
            "trajectory guidance needs a plan with kinematics (uav.max_accel_mps2); "
            "this one has none: use position",
        )
    accel = uav.get("max_accel_mps2")
    jerk = uav.get("max_jerk_mps3")
    return FlightSettings(
        altitude_m=float(uav["altitude_m"]),
        max_speed_mps=float(uav["max_speed_mps"]),
        slot_duration_s=float(horizon["duration_s"]) / int(horizon["slots"]),
        slots=slots,
        speedup=body.speedup,
        acceptance_radius_m=body.acceptance_radius_m,
        stall_slots=body.stall_slots,
        on_stall=body.on_stall,
        finish=body.finish,
        takeoff=body.takeoff,
        arm_timeout_s=arm_timeout_s,
        # A vehicle still booting is waited for as long as arming is (the
        # request answers within the arming wait and 30 s more).
        boot_timeout_s=arm_timeout_s,
        position_rate_hz=FLOWN_POSITION_RATE_HZ,
        guidance=guidance,
        setpoint_rate_hz=body.setpoint_rate_hz,
        max_accel_mps2=None if accel is None else float(accel),
        max_jerk_mps3=None if jerk is None else float(jerk),
    )


@dataclass(eq=False)
class LiveFlight:
    """A flight this instance drives."""

    id: str
    session_id: str
    session_pk: int
    vehicle: str
    slot_wall_s: float
    guided: GuidedFlight | None = None
    received: dict[int, float] = field(default_factory=dict)  # slot -> perf_counter at arrival
    dirty: bool = True
    soft: bool = False
    whole_next: bool = True  # the next save stores the whole view (first, after a failure)
    saved_at: float = 0.0
    retired: bool = False
    abort_applied: str | None = None
    fence: dict[str, Any] | None = None  # the geofence read back before take-off
    rates: FlownRates | None = None  # issue 21: the flown rate (None: not computable)
    points: dict[int, tuple[float, float]] = field(default_factory=dict)  # decided q[n]
    start_m: tuple[float, float] = (0.0, 0.0)  # q[0]
    uav: str | None = None  # issue 25: the UAV of a fleet flight this vehicle flies
    fleet_id: str | None = None  # ... and that fleet flight's id
    # Issue 25, set by the fleet's driver: its coordinator's part of the fleet view (stored
    # with the member, so that any replica answers the fleet's GET), the member's flown
    # figures as the fleet computes them (shared bands), and a wake-up on state changes.
    fleet_part: dict[str, Any] | None = None
    fleet_figures: tuple[dict[int, dict[str, Any]], dict[str, Any]] | None = None
    on_state: Callable[[], None] | None = None
    _rates_lock: threading.Lock = field(default_factory=threading.Lock)
    # One save at a time (the writer thread, a start, a shutdown): changes taken by one
    # save must be written before the next takes its own.
    save_lock: threading.Lock = field(default_factory=threading.Lock)
    # The fleet's per-slot figures as last saved (change-only saves of a shared band).
    _fleet_rows_saved: dict[int, dict[str, Any]] = field(default_factory=dict)

    def view(self) -> dict[str, Any]:
        """The ``GET .../flight`` body, with the flown-rate figures (issue 21)."""
        assert self.guided is not None
        return self._whole(self.guided.view())

    def outputs(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """The view and the controller's snapshot at one instant (a whole save)."""
        assert self.guided is not None
        view, snapshot = self.guided.outputs()
        with self._rates_lock:
            if self.rates is not None:
                self.rates.take_changed()  # the whole view holds them
        return self._whole(view), snapshot

    def _whole(self, view: dict[str, Any]) -> dict[str, Any]:
        per_slot, totals = self.flown_figures()
        for row in view["targets"]:
            row.update(per_slot.get(row["slot"], {}))
        return self._outer(view, totals)

    def _outer(self, view: dict[str, Any], totals: dict[str, Any]) -> dict[str, Any]:
        fleet: dict[str, Any] = (
            {} if self.fleet_id is None else {"uav": self.uav, "fleet_flight": self.fleet_id}
        )
        if self.fleet_part is not None:
            fleet["fleet_coordinator"] = self.fleet_part
        return {**view, **totals, "id": self.id, "session": self.session_id,
                "vehicle": self.vehicle, "fence": self.fence, **fleet}  # fmt: skip

    def changes(self) -> FlightChanges:
        """What changed since the last :meth:`changes` or :meth:`outputs`, in a size that
        does not grow with the flight: the view and snapshot without their slot rows, and
        the rows of the slots whose target, decision or flown figures changed."""
        assert self.guided is not None
        if self.fleet_figures is not None:  # issue 25: the fleet's figures (shared band)
            per_slot, totals = self.fleet_figures
            changed = {slot for slot, row in per_slot.items()
                       if self._fleet_rows_saved.get(slot) != row}  # fmt: skip
            changes = self.guided.changes(changed)
            for slot, row in changes.targets.items():
                row.update(per_slot.get(slot, {}))
                if slot in per_slot:
                    self._fleet_rows_saved[slot] = dict(per_slot[slot])
            changes.view = self._outer(changes.view, totals)
            return changes
        _, totals = self._update_figures()
        with self._rates_lock:
            changed = self.rates.take_changed() if self.rates is not None else set()
        changes = self.guided.changes(changed)
        with self._rates_lock:
            if self.rates is not None:
                for slot, row in changes.targets.items():
                    row.update(self.rates.public_of(slot))
        changes.view = self._outer(changes.view, totals)
        return changes

    def _update_figures(self) -> tuple[bool, dict[str, Any]]:
        """Bring the flown figures up to date with the positions since the slots not
        complete yet; the totals (null when not computable)."""
        if self.guided is None or self.rates is None:
            return False, dict.fromkeys(FLOWN_TOTALS)
        t1 = self.guided.controller.t1
        with self._rates_lock:
            since = self.rates.since(t1)
        flown = [] if since is None else self.guided.flown_after(since)
        with self._rates_lock:
            try:
                self.rates.update(t1, flown)
                return True, self.rates.totals()
            except Exception:  # the figures must never break a flight's view
                log.exception("flight %s: flown rate not computed", self.id)
                return False, dict.fromkeys(FLOWN_TOTALS)

    def flown_figures(self) -> tuple[dict[int, dict[str, Any]], dict[str, Any]]:
        """Per-slot figures and totals (:mod:`service.api.flown`) of the positions so far."""
        if self.fleet_figures is not None:  # issue 25: the fleet's (shared band)
            return self.fleet_figures
        computed, totals = self._update_figures()
        if not computed or self.rates is None:
            return {}, totals
        with self._rates_lock:
            return self.rates.per_slot(), totals

    def slot_figures(self, slot: int) -> dict[str, Any]:
        """Slot ``slot``'s figures now (for the telemetry ``reached`` message; null if none yet).

        A target reached before any position of its slot came (a target already
        within the acceptance radius) has null figures there; the view has them
        once the slot is flown.
        """
        self._update_figures()
        with self._rates_lock:
            figures = self.rates.public_of(slot) if self.rates is not None else {}
        if not figures:
            return {**dict.fromkeys(FLOWN_TOTALS), "complete": False}
        return dict(figures)

    def plan_slot(
        self,
        slot: int,
        target_m: tuple[float, float],
        answer: dict[str, Any] | None,
        users: list[list[list[float]]] | None,
    ) -> None:
        """Keep what slot ``slot`` planned (its answer and users) for its flown rate."""
        self.points[slot] = target_m
        if self.rates is None or answer is None or users is None:
            return
        previous = self.points.get(slot - 1, self.start_m if slot == 1 else None)
        if previous is None:
            return
        plan = SlotPlan(
            slot=slot,
            start_m=previous,
            end_m=target_m,
            users=users,
            power_w=[float(p) for p in answer["power_w"]],
            planned_rate_bps_hz=float(answer["slot_rate_bps_hz"]),
            trajectory=answer.get("trajectory"),
        )
        with self._rates_lock:
            self.rates.add(plan)


def single_vehicle(body: FlightRequest) -> str:
    """``body.vehicle`` of a one-UAV flight: ``vehicles`` there is a 422 naming it."""
    if body.vehicles is not None:
        raise RequestInvalidError(
            "vehicles", "vehicles is for a fleet's flight; this one flies one UAV: give vehicle"
        )
    if body.vehicle is None:
        raise RequestInvalidError("vehicle", "required: the configured vehicle to fly")
    return body.vehicle


@dataclass
class PreparedFlight:
    """A flight checked and not yet claimed (:meth:`FlightManager.prepare`)."""

    session_id: str
    session_pk: int
    vehicle: str
    body: FlightRequest
    config: dict[str, Any]
    settings: FlightSettings
    origin: Origin
    start_m: tuple[float, float]
    initial: dict[str, Any]
    flight_id: str
    uav: str | None = None


def stored_view(record: FlightRecord) -> dict[str, Any]:
    """A stored flight's last view (what another replica saw)."""
    return {
        **record.view,
        "id": record.id,
        "session": record.session_id,
        "vehicle": record.vehicle,
        "state": record.state,
    }


class FlightManager:
    """The live flights of one instance.

    Parameters
    ----------
    settings : Settings
    repo : Repository
    fleet : Fleet
    metrics : Metrics
    """

    def __init__(self, settings: Settings, repo: Repository, fleet: Fleet, metrics: Metrics):
        self.settings = settings
        self.repo = repo
        self.fleet = fleet
        self.metrics = metrics
        self.owner = f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"
        self.telemetry = TelemetryHub(fleet.link)
        self._live: dict[str, LiveFlight] = {}
        self.relay = TelemetryRelay(repo.flights, self.telemetry.publish)
        self._cv = threading.Condition()
        self._stop = threading.Event()
        # Issue 21: offline plans flown on their schedule (service.api.plan_flights), set
        # by the application once built (it builds on this manager).
        self.plans: Any = None
        self._threads = [
            threading.Thread(target=self._write_loop, name="flight-writer", daemon=True),
            threading.Thread(target=self._supervise_loop, name="flight-supervisor", daemon=True),
        ]

    # -- lifecycle -----------------------------------------------------------------
    def start(self) -> FlightManager:
        """Start the writer and the supervisor (which resumes orphaned flights)."""
        for thread in self._threads:
            thread.start()
        return self

    def close(self) -> None:
        """Store every live flight and stop driving it; the vehicles keep their targets."""
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        for thread in self._threads:
            thread.join(timeout=10)
        for live in self._all():
            try:
                self._save(live)
            except Exception:
                log.exception("flight %s: could not store its last state", live.id)
            if live.guided is not None:
                live.guided.close()
        self.telemetry.close()

    def _all(self) -> list[LiveFlight]:
        with self._cv:
            return list(self._live.values())

    def live_for_session(self, session_id: str) -> LiveFlight | None:
        """This instance's live flight of ``session_id``, if it drives one."""
        return next((f for f in self._all() if f.session_id == session_id), None)

    def live_for_vehicle(self, vehicle: str) -> LiveFlight | None:
        """This instance's live flight on ``vehicle``, if it drives one."""
        return next((f for f in self._all() if f.vehicle == vehicle), None)

    # -- starting ------------------------------------------------------------------
    def start_flight(self, session_id: str, body: FlightRequest) -> dict[str, Any]:
        """``POST /v1/sessions/{id}/flight`` (blocking): claim, take control, answer.

        Returns once the vehicle accepted control (GUIDED, armed, take-off
        acknowledged), with the flight still ``preparing``.
        """
        session = self.repo.get_session(session_id)
        if session is None or session.status != "active":
            raise NotFoundError(f"no active session {session_id!r}")
        if "uavs" in session.config:  # issue 25: one vehicle per UAV (FleetFlights)
            return dict(self.plans.start_session(session_id, body))
        vehicle = single_vehicle(body)
        prepared = self.prepare(session_id, body.model_copy(update={"vehicle": vehicle}))
        live = self.claim([prepared])[0]
        self.take_control(live, prepared)
        return live.view()

    def prepare(
        self, session_id: str, body: FlightRequest, uav: str | None = None
    ) -> PreparedFlight:
        """Check a flight of ``session_id`` on ``body.vehicle`` before anything is claimed."""
        session = self.repo.get_session(session_id)
        if session is None or session.status != "active":
            raise NotFoundError(f"no active session {session_id!r}")
        vehicle = single_vehicle(body)
        self.fleet.connection(vehicle)  # 404 for an unknown vehicle
        if session.last_slot != 0:
            raise ConflictError(
                f"a live flight starts at slot 0; session {session_id} is at slot "
                f"{session.last_slot}",
                slot=session.last_slot,
            )
        config = session.config
        settings = flight_settings(config, session.slots, body, self.settings.flight_arm_timeout_s)
        origin = Origin(body.origin.lat_deg, body.origin.lon_deg, body.origin.alt_m)
        start_m = (float(config["uav"]["start_m"][0]), float(config["uav"]["start_m"][1]))
        initial: dict[str, Any] = {
            "state": "preparing",
            "slot": 0,
            "position_m": None,
            "position": None,
            "targets": [],
            "events": [],
            "reason": None,
        }
        return PreparedFlight(
            session_id, session.pk, vehicle, body, config, settings, origin, start_m, initial,
            new_id(), uav,
        )  # fmt: skip

    def claim(
        self, prepared: list[PreparedFlight], fleet_id: str | None = None
    ) -> list[LiveFlight]:
        """Store the flights and claim their vehicles, all or none (409 naming the holder)."""
        if fleet_id is not None:
            for p in prepared:
                p.initial.update({"uav": p.uav, "fleet_flight": fleet_id})
        try:
            self.repo.flights.create_many(
                [
                    NewFlight(
                        flight_id=p.flight_id,
                        session_pk=p.session_pk,
                        session_id=p.session_id,
                        vehicle=p.vehicle,
                        request=p.body.model_dump(mode="json"),
                        view=p.initial,
                    )
                    for p in prepared
                ],
                owner=self.owner,
                state="preparing",
            )
        except VehicleClaimedError as exc:
            holder = exc.claim.session_id if exc.claim is not None else None
            vehicle = exc.claim.vehicle if exc.claim is not None else prepared[0].vehicle
            raise ConflictError(
                f"vehicle {vehicle!r} is controlled by session {holder}"
                + ("; nothing was claimed" if len(prepared) > 1 else ""),
                vehicle=vehicle,
                session=holder,
            ) from None
        except SessionFlyingError as exc:
            raise ConflictError(
                f"session {exc.flight.session_id} already flies vehicle {exc.flight.vehicle!r}",
                vehicle=exc.flight.vehicle,
                session=exc.flight.session_id,
            ) from None
        lives = []
        for p in prepared:
            live = LiveFlight(
                p.flight_id, p.session_id, p.session_pk, p.vehicle, p.settings.slot_wall_s
            )
            live.rates = FlownRates(p.config, p.settings.slot_duration_s, p.settings.speedup)
            live.start_m = p.start_m
            live.uav, live.fleet_id = p.uav, fleet_id
            lives.append(live)
        return lives

    def take_control(self, live: LiveFlight, p: PreparedFlight) -> None:
        """Fence, GUIDED, arm, take off: returns once the vehicle accepted control.

        A failure fails the flight (stored, claim released) and is raised.
        """
        config, body, origin, start_m = p.config, p.body, p.origin, p.start_m
        try:
            link = self.fleet.link(live.vehicle)
            check = target_check_for(config)
            planner = transit_planner_for(config)
            if planner is not None:
                # Nothing is sent before the transits are known to exist (409 naming the leg).
                vehicle_m, home_m = _vehicle_and_home_m(link, origin)
                check_transits(
                    planner,
                    check,
                    vehicle_m=vehicle_m,
                    start_m=start_m,
                    end_m=(float(config["uav"]["end_m"][0]), float(config["uav"]["end_m"][1])),
                    home_m=home_m,
                    finish=body.finish,
                )
            # The session's airspace becomes the vehicle's geofence before it takes off
            # (verified by read-back; a failure fails the start like any bridge error),
            # and is enabled and read back (FENCE_ENABLE / FENCE_TYPE / FENCE_ACTION).
            mode = body.fence_mode
            fence = fence_for_result(config, origin) if mode != "none" else None
            if fence is not None:
                link.upload_fence(fence)
                live.fence = enable_fence(link, mode).view()
            live.guided = GuidedFlight(
                link,
                p.settings,
                origin,
                start_m,
                on_event=self._listener(live),
                target_check=check,
                transit_planner=planner,
                limits_check=limits_check_for(config),
            )
            self._register(live, origin)
            live.guided.start()
            self._save(live)
            live.guided.wait_accepted(self.settings.flight_arm_timeout_s + 30.0)
        except BaseException as exc:
            self._fail_start(live, p.initial, exc)
            raise

    def _fail_start(self, live: LiveFlight, initial: dict[str, Any], exc: BaseException) -> None:
        reason = " ".join(str(exc).split()) or type(exc).__name__
        guided = live.guided
        view, snapshot = {**initial, "state": "failed", "reason": reason}, None
        if guided is not None:
            try:
                if guided.state not in TERMINAL:
                    guided.abort("hold")
                view = {**guided.view(), "state": "failed", "reason": reason}
                snapshot = guided.snapshot()
            except Exception:
                log.exception("flight %s: could not abort after a failed start", live.id)
        self._retire(live)
        self.repo.flights.save(live.id, state="failed", view=view, snapshot=snapshot, ended=True)

    def _register(self, live: LiveFlight, origin: Origin | None) -> None:
        with self._cv:
            self._live[live.id] = live
        self.telemetry.set_origin(live.vehicle, origin)

    def _retire(self, live: LiveFlight) -> None:
        with self._cv:
            if live.retired:
                return
            live.retired = True
            self._live.pop(live.id, None)
        self.telemetry.set_origin(live.vehicle, None)
        if live.guided is not None:
            # What this instance published itself is not relayed from the database again.
            if self.relay.following(live.vehicle):
                self.relay.local(live.vehicle, live.id, live.guided.view()["events"])
            live.guided.close()

    def subscribe(self, vehicle: str, loop: asyncio.AbstractEventLoop) -> Subscriber:
        """A new telemetry client of ``vehicle`` (blocking: may open the vehicle's link).

        The flight's events stored before this call are history to it; it gets
        every later one, from this instance's own flight or relayed from another's.
        """
        self.fleet.link(vehicle)  # opened before the relay's lock is taken
        live = self.live_for_vehicle(vehicle)
        local = None
        if live is not None and live.guided is not None:
            local = (live.id, live.guided.view()["events"])
        return self.relay.subscribe(vehicle, lambda: self.telemetry.subscribe(vehicle, loop), local)

    # -- events and persistence --------------------------------------------------
    def _listener(self, live: LiveFlight) -> Callable[[dict[str, Any]], None]:
        def on_event(event: dict[str, Any]) -> None:
            kind = event.get("type")
            if kind == "target":
                self.metrics.flight_targets_sent.labels(live.vehicle).inc()
                arrived = live.received.pop(int(event.get("slot", -1)), None)
                if arrived is not None:
                    self.metrics.flight_command_seconds.labels(live.vehicle).observe(
                        time.perf_counter() - arrived
                    )
            elif kind == "reached":
                if isinstance(event.get("slot"), int) and event["slot"] > 0:
                    # Issue 21: the slot's rates and tracking error so far.
                    event = {**event, **live.slot_figures(event["slot"])}
                self.metrics.flight_targets_reached.labels(live.vehicle).inc()
                late_s = event.get("late_s")
                tolerance_s = self.settings.flight_late_fraction * live.slot_wall_s
                if isinstance(late_s, (int, float)) and late_s > tolerance_s:
                    self.metrics.flight_targets_late.labels(live.vehicle).inc()
            if kind == "flight" and live.on_state is not None:
                live.on_state()  # issue 25: the fleet's driver looks at once
            if kind != "position":  # positions come from the link listener, thinned
                fleet = {} if live.uav is None else {"uav": live.uav}  # issue 25
                self.telemetry.publish(
                    live.vehicle,
                    {**event, "vehicle": live.vehicle, "session": live.session_id, **fleet},
                )
            with self._cv:
                if kind == "position":
                    live.soft = True
                else:
                    live.dirty = True
                self._cv.notify_all()

        return on_event

    def _save(self, live: LiveFlight) -> None:
        guided = live.guided
        if guided is None:
            return
        with live.save_lock:
            started = time.perf_counter()
            state = guided.state
            ended = state in TERMINAL
            try:
                view, writing = self._store(live, state, ended)
            except BaseException:
                live.whole_next = True  # the changes taken are lost to the next save
                raise
            done = time.perf_counter()
        self.metrics.flight_store_seconds.labels("write").observe(done - writing)
        self.metrics.flight_store_seconds.labels("save").observe(done - started)
        live.saved_at = time.monotonic()
        if ended:
            log.info("flight %s ended: %s (%s)", live.id, state, view.get("reason"))
            self._retire(live)

    def _store(self, live: LiveFlight, state: str, ended: bool) -> tuple[dict[str, Any], float]:
        """Store ``live``: what changed since its last save (issue 24 section 2: a write that
        costs the same at slot 2,000 as at slot 2), or the whole view and snapshot on its
        first save here, at its end and after a failed save.  The view stored (whole or the
        changes' rest) and when the write began."""
        flights = self.repo.flights
        if not (live.whole_next or ended):
            changes = live.changes()
            writing = time.perf_counter()
            slots: dict[str, dict[int, Any]] = {
                "target": changes.targets, "record": changes.records,
                "decision": changes.decisions,
            }  # fmt: skip
            try:
                flights.save_changes(live.id, state=state, view=changes.view,
                                     snapshot=changes.snapshot, slots=slots)  # fmt: skip
                return changes.view, writing
            except WholeSaveNeeded:
                pass
        live.whole_next = False
        view, snapshot = live.outputs()
        writing = time.perf_counter()
        flights.save(live.id, state=state, view=view, snapshot=snapshot, ended=ended)
        return view, writing

    def _due(self, now: float) -> list[LiveFlight]:
        due = []
        for live in self._live.values():
            if live.dirty or (live.soft and now - live.saved_at >= SOFT_SAVE_PERIOD_S):
                live.dirty = live.soft = False
                due.append(live)
        return due

    def _write_loop(self) -> None:
        while not self._stop.is_set():
            with self._cv:
                self._cv.wait_for(
                    lambda: self._stop.is_set() or bool(self._due_probe()), timeout=0.5
                )
                batch = self._due(time.monotonic())
            for live in batch:
                try:
                    self._save(live)
                except Exception:
                    log.exception("flight %s: could not store its state (retrying)", live.id)
                    with self._cv:
                        live.dirty = True
                    self._stop.wait(0.5)

    def _due_probe(self) -> bool:
        now = time.monotonic()
        return any(
            f.dirty or (f.soft and now - f.saved_at >= SOFT_SAVE_PERIOD_S)
            for f in self._live.values()
        )

    # -- decisions, aborts -------------------------------------------------------
    def arriving(self, session_id: str, slot: int, arrived: float) -> bool:
        """A slot update came in (not yet decided); True when this instance flies the session.

        The slot is then left to :meth:`decided` (the request's own path) rather
        than to the supervisor's look in the database, and its latency is measured
        from ``arrived`` (``time.perf_counter()``).
        """
        live = self.live_for_session(session_id)
        if live is None:
            return False
        live.received.setdefault(slot, arrived)
        return True

    def decided(
        self,
        session_id: str,
        slot: int,
        target_m: list[float],
        arrived: float,
        answer: dict[str, Any] | None = None,
        users: list[list[list[float]]] | None = None,
        *,
        released: bool = False,
    ) -> None:
        """A stored decision of ``session_id`` (blocking, quick): fly it if this instance drives.

        ``released``: from a fleet flight's coordinator (a fleet member's flight takes
        nothing else, :mod:`service.api.fleet_flights`).

        ``answer`` (the slot answer: powers, rate, ``trajectory`` with kinematics) and
        ``users`` (per group) are kept for the slot's flown rate; the answer's
        ``trajectory`` is the segment trajectory guidance streams.
        """
        live = self.live_for_session(session_id)
        if live is None or live.guided is None:
            return
        if live.fleet_id is not None and not released:
            return  # a fleet member flies what its fleet's coordinator releases, nothing else
        live.received.setdefault(slot, arrived)
        target = (float(target_m[0]), float(target_m[1]))
        live.plan_slot(slot, target, answer, users)
        trajectory = answer.get("trajectory") if answer is not None else None
        try:
            live.guided.decide(slot, target, trajectory)
        except BridgeError as exc:
            log.warning("flight %s: slot %d not flown: %s", live.id, slot, exc)

    def _feed_stored(self, live: LiveFlight) -> None:
        """Fly the stored decisions the controller has not flown (other replicas, a resume)."""
        guided = live.guided
        if guided is None:
            return
        flown = guided.slot
        now = time.perf_counter()
        for decision in self.repo.decisions(live.session_pk, after_slot=flown):
            arrived = live.received.get(decision.slot)
            if arrived is not None and now - arrived < IN_FLIGHT_GRACE_S:
                continue  # its request is about to hand it over itself
            east_m, north_m = decision.breaking_point_m
            live.points.setdefault(decision.slot, (east_m, north_m))
            trajectory = (decision.kinematics or {}).get("trajectory")  # issue 21
            guided.decide(decision.slot, (east_m, north_m), trajectory)

    def view(self, session_id: str) -> dict[str, Any]:
        """``GET /v1/sessions/{id}/flight``: the live view here, else the stored one."""
        session = self.repo.get_session(session_id)
        if session is not None and "uavs" in session.config:  # issue 25
            return dict(self.plans.session_view(session_id))
        if session is None or session.status != "active":
            raise NotFoundError(f"no active session {session_id!r}")
        live = self.live_for_session(session_id)
        if live is not None and live.guided is not None:
            return live.view()
        record = self.repo.flights.latest(session_id)
        if record is None:
            raise NotFoundError(f"session {session_id} has no flight")
        return stored_view(record)

    def abort(self, session_id: str, action: str, *, require_active: bool = True) -> dict[str, Any]:
        """``POST .../flight/abort``: hold, RTL or land, here or through the driving instance."""
        if require_active:
            session = self.repo.get_session(session_id)
            if session is None or session.status != "active":
                raise NotFoundError(f"no active session {session_id!r}")
            if "uavs" in session.config:  # issue 25
                return dict(self.plans.session_abort(session_id, action))
        live = self.live_for_session(session_id)
        if live is not None and live.guided is not None:
            live.guided.abort(action)
            end = time.monotonic() + ABORT_WAIT_S
            while live.guided.state not in TERMINAL and time.monotonic() < end:
                time.sleep(0.02)
            view = live.view()
            with self._cv:
                live.dirty = True
                self._cv.notify_all()
            return view
        record = self.repo.flights.latest(session_id)
        if record is None:
            raise NotFoundError(f"session {session_id} has no flight")
        if record.ended_at is not None:
            raise ConflictError(
                f"the flight of session {session_id} has ended ({record.state})",
                state=record.state,
            )
        self.repo.flights.request_abort(record.id, action)
        # The driving instance sees the request within a poll; a dead one's successor
        # applies it when it takes the flight over.
        end = time.monotonic() + ABORT_WAIT_S + self.settings.flight_poll_s
        while time.monotonic() < end:
            current = self.repo.flights.get(record.id)
            if current is not None and current.ended_at is not None:
                return stored_view(current)
            time.sleep(0.05)
        current = self.repo.flights.get(record.id)
        return stored_view(current if current is not None else record)

    def end_session(self, session_id: str) -> None:
        """``DELETE /v1/sessions/{id}``: a flight that has not ended is aborted with hold first."""
        if self.plans is not None and self.plans.session_ended(session_id):
            return  # issue 25: a fleet session's flight, every vehicle held
        live = self.live_for_session(session_id)
        record = self.repo.flights.latest(session_id)
        if live is None and (record is None or record.ended_at is not None):
            return
        with contextlib.suppress(ConflictError):  # it ended meanwhile
            self.abort(session_id, "hold", require_active=False)

    def controller_of(self, vehicle: str) -> dict[str, Any] | None:
        """Which flight controls ``vehicle`` (id, session, state), or None."""
        claim = self.repo.flights.claim(vehicle)
        if claim is None:
            return None
        live = self.live_for_vehicle(vehicle)
        if live is not None and live.guided is not None and live.id == claim.flight_id:
            state = live.guided.state
        else:
            record = self.repo.flights.status(claim.flight_id)
            state = record.state if record is not None else "unknown"
        return {"id": claim.flight_id, "session": claim.session_id, "state": state}

    # -- supervision: decisions from other replicas, aborts, leases, take-over ---
    def _supervise_loop(self) -> None:
        lease_s = self.settings.flight_lease_s
        renew_every_s = lease_s / 5
        next_renew = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                for live in self._all():
                    self._poll_flight(live)
                self._relay_remote()
                if now >= next_renew:
                    next_renew = now + renew_every_s
                    self._renew()
                    self._adopt_orphans(lease_s)
            except Exception:
                log.exception("flight supervision failed (retrying)")
            self._stop.wait(self.settings.flight_poll_s)

    def _relay_remote(self) -> None:
        """Telemetry of flights another replica drives, from their stored views.

        For each vehicle followed here and not flown here, the events stored
        since the last poll (:class:`~service.api.relay.TelemetryRelay`).  A
        flight flown here publishes its own; its cursor moves past them when
        this instance stops driving it (:meth:`_retire`).
        """
        self.relay.keep_only(self.telemetry.followed)
        for vehicle in self.telemetry.followed():
            if self.live_for_vehicle(vehicle) is None:
                self.relay.poll(vehicle)

    def _poll_flight(self, live: LiveFlight) -> None:
        guided = live.guided
        if guided is None or live.retired:
            return
        record = self.repo.flights.status(live.id)  # not the view and snapshot: a poll
        if record is None:
            return
        if record.abort_action is not None and live.abort_applied is None:
            live.abort_applied = record.abort_action
            log.info("flight %s: abort %s asked through the database", live.id, record.abort_action)
            guided.abort(record.abort_action)
            return
        session = self.repo.get_session(live.session_id)
        if session is not None and session.status != "active" and live.abort_applied is None:
            live.abort_applied = "hold"
            guided.abort("hold")
            return
        if guided.state not in TERMINAL and live.fleet_id is None:  # members: coordinator only
            self._feed_stored(live)

    def _renew(self) -> None:
        lives = self._all()
        held = self.repo.flights.renew(self.owner, [f.id for f in lives])
        for live in lives:
            if live.id not in held and not live.retired:
                log.warning("flight %s: another instance took it over; stop driving", live.id)
                self._retire(live)

    def _adopt_orphans(self, lease_s: float) -> None:
        # Expired by the database's clock, checked again in the take-over's own statement:
        # this replica's clock may be wrong by any amount.
        for claim in self.repo.flights.expired_claims(lease_s):
            if claim.owner == self.owner or claim.vehicle not in self.fleet.vehicles:
                continue
            taken = self.repo.flights.take_over(claim, self.owner, expired_after_s=lease_s)
            if taken is not None:
                self._resume(taken)

    def _resume(self, claim: ClaimRecord) -> None:
        record = self.repo.flights.get(claim.flight_id)
        if record is None or record.ended_at is not None:
            self.repo.flights.release(claim.flight_id)
            return
        if record.snapshot is None:
            reason = "the service stopped before the flight's first snapshot was stored"
            self.repo.flights.save(
                record.id,
                state="failed",
                view={**record.view, "state": "failed", "reason": reason},
                snapshot=None,
                ended=True,
            )
            return
        session = self.repo.get_session(record.session_id)
        config = session.config if session is not None else {}
        request = FlightRequest.model_validate(record.request)
        origin = Origin(request.origin.lat_deg, request.origin.lon_deg, request.origin.alt_m)
        slot_wall_s = 1.0
        if session is not None:
            slot_wall_s = flight_settings(config, session.slots, request).slot_wall_s
        live = LiveFlight(
            record.id, record.session_id, record.session_pk, record.vehicle, slot_wall_s
        )
        live.uav, live.fleet_id = record.view.get("uav"), record.view.get("fleet_flight")
        if session is not None:  # the flown rate of the slots decided from now on
            resumed = flight_settings(config, session.slots, request)
            live.rates = FlownRates(config, resumed.slot_duration_s, resumed.speedup)
            live.start_m = (float(config["uav"]["start_m"][0]), float(config["uav"]["start_m"][1]))
        try:
            link = self.fleet.link(record.vehicle)
            live.guided = GuidedFlight.resume(
                link,
                record.snapshot,
                on_event=self._listener(live),
                target_check=target_check_for(config),
                transit_planner=transit_planner_for(config),
                limits_check=limits_check_for(config),
            )
            live.fence = record.view.get("fence")
        except BridgeError as exc:
            # Not registered, so the claim is not renewed: tried again once the lease runs out.
            log.warning("flight %s: cannot resume on %s yet: %s", record.id, record.vehicle, exc)
            return
        if self.relay.following(record.vehicle):
            self.relay.poll(record.vehicle)  # what the last driver stored, before this one's own
        self._register(live, origin)
        log.info("flight %s: resumed on %s at state %s", record.id, record.vehicle, record.state)
        self._poll_flight(live)
        if self.plans is not None:  # issue 21: a plan's flight is fed by whoever drives it
            self.plans.resumed(live)
