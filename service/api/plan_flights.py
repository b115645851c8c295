"""Offline plans flown live on their schedule (issue 21): ``POST /v1/plans/{id}/flight``.

A mission in AUTO keeps only the plan's path; this keeps its times.  The
flight is the session flight machinery itself (:class:`~service.api.flights.FlightManager`),
not a copy: the plan becomes an online session of its own (its platform,
channel and groups, policy ``greedy`` -- never asked for a decision), the
flight of that session is started with the same body, states, failsafes,
vehicle claim, telemetry and flown rate, and once the vehicle is at q[0]
(state ``ready``) a feeder stores slot n's decision -- the plan's breaking
point q[n], its powers and rates and, with kinematics, its velocity and
trajectory segment -- at ``t_ready + (n-1) tau / speedup`` and hands it to the
flight, exactly as a session's slot update would be: slot n's target is due
at n tau.

The plan -> session link is stored with the session (table ``plan_flights``,
written in the session's own transaction): every replica, and a restarted one,
answers ``GET`` and ``/abort`` (the session's flight, live here or through the
database).  The slots are fed by whoever drives the flight -- the instance
holding the vehicle's claim: after a take-over the new owner resumes the flight
and starts a feeder of its own (:meth:`PlanFlights.resumed`), on the flight's
own clock (slot n at t1 + (n-1) tau / speedup, t1 from the resumed snapshot),
so the slots due while nobody drove are posted at once and the rest on time.
A slot posted by hand to a plan's session is 409 (:func:`refuse_plan_slot`).
"""

from __future__ import annotations

import hashlib
import json
import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner import InvalidProblem, OnlineConfig, problem_from_request
from service.api.errors import ConflictError, NotFoundError, RequestInvalidError
from service.api.flights import TERMINAL, FlightManager, LiveFlight
from service.api.schemas import FlightRequest
from service.db import DecisionRecord, Repository, SlotTakenError

__all__ = ["PlanFlights", "refuse_plan_slot", "session_config", "slot_answer"]

log = logging.getLogger("skycast.flights")
READY_WAIT_S = 600.0  # the feeder waits this long (wall) for the vehicle to reach q[0]


def session_config(request: dict[str, Any]) -> dict[str, Any]:
    """The online session of an offline plan's request: its platform, channel and groups."""
    config: dict[str, Any] = {
        "uav": dict(request["uav"]),
        "horizon": dict(request["horizon"]),
        "groups": [
            {"name": g["name"], "min_rate_bps_hz": g["min_rate_bps_hz"]} for g in request["groups"]
        ],
        "policy": "greedy",
    }
    for key in ("channel", "airspace"):
        if key in request:
            config[key] = request[key]
    return config


def refuse_plan_slot(repo: Repository, session_pk: int, slot: int, last_slot: int) -> None:
    """A slot posted by hand (HTTP or WebSocket) to a plan's session: 409 naming the plan."""
    plan_id = repo.plan_of_session(session_pk)
    if plan_id is not None:
        raise ConflictError(
            f"this session flies plan {plan_id}: its slots are the plan's, fed on the plan's "
            "schedule by the instance flying it; nobody may post them "
            f"(see /v1/plans/{plan_id}/flight)",
            slot=slot,
            last_slot=last_slot,
            plan=plan_id,
        )


def slot_segment(trajectory: dict[str, Any], slot: int, slots: int) -> dict[str, Any]:
    """Slot ``slot``'s rows of an offline result's ``trajectory`` (both ends)."""
    steps = (len(trajectory["position_m"]) - 1) // slots
    lo, hi = (slot - 1) * steps, slot * steps + 1
    return {
        "dt_s": trajectory["dt_s"],
        "position_m": trajectory["position_m"][lo:hi],
        "velocity_mps": trajectory["velocity_mps"][lo:hi],
        "acceleration_mps2": trajectory["acceleration_mps2"][lo:hi],
    }


def slot_answer(decision: DecisionRecord) -> dict[str, Any]:
    """What a flight keeps of a plan's stored slot decision (as a session's slot answer)."""
    return {
        "slot": decision.slot,
        "breaking_point_m": decision.breaking_point_m,
        "power_w": decision.power_w,
        "slot_rate_bps_hz": decision.slot_rate_bps_hz,
        **(decision.kinematics or {}),
    }


@dataclass
class _PlanSlot:
    decision: DecisionRecord
    users: list[list[list[float]]] | None


class PlanFlights:
    """The plan flights of one instance (plan id -> its session's flight)."""

    def __init__(self, repo: Repository, flights: FlightManager) -> None:
        self.repo = repo
        self.flights = flights

    def _slots(
        self, plan_id: str, request: dict[str, Any], result: dict[str, Any]
    ) -> list[_PlanSlot]:
        problem = problem_from_request(request)
        points = result["breaking_points_m"]
        slots = len(points) - 1
        out: list[_PlanSlot] = []
        cumulative = 0.0
        for n in range(1, slots + 1):
            rates = [float(r) for r in result["rates_bps_hz"][n - 1]]
            cumulative += sum(rates)
            kinematics = None
            if "trajectory" in result:
                kinematics = {
                    "velocity_mps": result["velocities_mps"][n],
                    "trajectory": slot_segment(result["trajectory"], n, slots),
                }
            body = {"plan": plan_id, "slot": n}
            digest = hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()
            decision = DecisionRecord(
                slot=n,
                body_sha256=digest,
                breaking_point_m=[float(v) for v in points[n]],
                power_w=[float(p) for p in result["power_w"][n - 1]],
                rates_bps_hz=rates,
                slot_rate_bps_hz=sum(rates),
                total_rate_bps_hz=cumulative,
                end_miss_m=0.0,
                kinematics=kinematics,
            )
            users = []
            for g in range(problem.n_groups):
                row = np.asarray(problem.users_m[n - 1, g])
                users.append(row.tolist() if problem.present[n - 1, g] else [])
            out.append(_PlanSlot(decision, users))
        return out

    def start(self, plan_id: str, body: FlightRequest) -> dict[str, Any]:
        """``POST /v1/plans/{id}/flight`` (blocking): a session of the plan, flown on schedule."""
        record = self.repo.get_plan(plan_id)
        if record is None:
            raise NotFoundError(f"no plan {plan_id!r}")
        live = self._live_session(plan_id)
        if live is not None:
            raise ConflictError(f"plan {plan_id} already flies (session {live})", session=live)
        config = session_config(record.request)
        try:
            online = OnlineConfig.from_request(config)
            slots = self._slots(plan_id, record.request, record.result)
        except InvalidProblem as exc:
            raise RequestInvalidError(
                exc.field, f"this plan cannot be flown live: {exc.message}"
            ) from None
        session = self.repo.create_session(config, online.slots, plan_id=plan_id)
        view = self.flights.start_flight(session.id, body)
        live_flight = self.flights.live_for_session(session.id)
        if live_flight is not None:
            self._start_feeder(plan_id, live_flight, slots)
        return {**view, "plan": plan_id}

    def resumed(self, live: LiveFlight) -> None:
        """A flight this instance took over (or resumed after a restart): if it is a plan's,
        feed the plan's slots not stored yet, on the flight's own schedule."""
        plan_id = self.repo.plan_of_session(live.session_pk)
        if plan_id is None:
            return
        record = self.repo.get_plan(plan_id)
        if record is None:
            log.warning("plan flight %s: plan %s is gone; nothing to feed", live.id, plan_id)
            return
        try:
            slots = self._slots(plan_id, record.request, record.result)
        except InvalidProblem:
            log.exception("plan flight %s: plan %s cannot be fed", live.id, plan_id)
            return
        log.info("plan flight %s: feeding plan %s after a take-over", live.id, plan_id)
        self._start_feeder(plan_id, live, slots)

    def _start_feeder(self, plan_id: str, live: LiveFlight, slots: list[_PlanSlot]) -> None:
        threading.Thread(
            target=self._feed,
            args=(plan_id, live, slots),
            name=f"plan-flight-{plan_id[:8]}",
            daemon=True,
        ).start()

    def _live_session(self, plan_id: str) -> str | None:
        """The plan's session whose flight has not ended (by the database), or None."""
        for session_id in self.repo.plan_sessions(plan_id):
            flight = self.repo.flights.latest(session_id)
            if flight is not None and flight.ended_at is None:
                return session_id
        return None

    def _feed(self, plan_id: str, live: LiveFlight, slots: list[_PlanSlot]) -> None:
        """Store and fly slot n's decision at t1 + (n-1) tau (the plan's schedule).

        t1 is the flight's own clock (slot 1's decision, kept in its snapshot); before
        slot 1 it is the moment the vehicle is ready at q[0].  Slots already stored
        (by the instance that drove before) are skipped; the feeder stops as soon as
        this instance no longer drives the flight (``retired``: its claim was lost).
        """
        end = time.monotonic() + READY_WAIT_S
        guided = live.guided
        if guided is None:
            return
        while not live.retired and time.monotonic() < end:
            state = guided.state
            if state in TERMINAL:
                return
            if state != "preparing":
                break
            time.sleep(0.01)
        else:
            return
        t1 = guided.controller.t1
        if t1 is None:
            t1 = time.time()
        session = self.repo.get_session(live.session_id)
        if session is None:
            return
        for item in slots:
            decision = item.decision
            if decision.slot <= session.last_slot:
                continue  # stored before (a take-over): the flight reads it from the database
            time.sleep(max(t1 + (decision.slot - 1) * live.slot_wall_s - time.time(), 0.0))
            if guided.state in TERMINAL or live.retired:
                return
            arrived = time.perf_counter()
            body = {"plan": plan_id, "slot": decision.slot}
            try:
                if not self.repo.add_decision(session.pk, body, decision):
                    return  # the session was ended
            except SlotTakenError:
                pass  # stored by the previous driver in its last instant: the same decision
            except Exception:
                log.exception("plan flight %s: slot %d not stored", session.id, decision.slot)
                return
            answer = slot_answer(decision)
            self.flights.decided(
                session.id, decision.slot, decision.breaking_point_m, arrived, answer, item.users
            )

    def _session_of(self, plan_id: str) -> str:
        if self.repo.get_plan(plan_id) is None:
            raise NotFoundError(f"no plan {plan_id!r}")
        # The newest session with a flight (a start refused before its flight was stored,
        # e.g. the vehicle held by another, leaves a session without one).
        for session_id in self.repo.plan_sessions(plan_id):
            if self.repo.flights.latest(session_id) is not None:
                return session_id
        raise NotFoundError(f"plan {plan_id} has no flight")

    def view(self, plan_id: str) -> dict[str, Any]:
        """``GET /v1/plans/{id}/flight``: the plan's latest flight, from any replica."""
        return {**self.flights.view(self._session_of(plan_id)), "plan": plan_id}

    def abort(self, plan_id: str, action: str) -> dict[str, Any]:
        """``POST /v1/plans/{id}/flight/abort``: here, or through the driving instance."""
        return {**self.flights.abort(self._session_of(plan_id), action), "plan": plan_id}
