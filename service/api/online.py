"""Online sessions over the database: create, decide a slot, read the history, end.

No session state lives in process memory.  A slot decision is a pure function
of the stored configuration, the stored previous breaking point and the
request's users (:func:`planner.decide`), so any replica can serve any slot:
it reads the previous decision, decides in a solver process, and commits the
new row under a unique ``(session, slot)`` constraint *before* answering.  Two
replicas racing on one slot both compute; the second insert fails and that
replica answers with the winner's row when the bodies are equal, 409 if not.

Slot rules: slot ``n`` is decided when ``n - 1`` is; re-sending a decided
slot with the same body returns the stored decision; a different body for a
decided slot, or a skipped slot, is 409.  A group the body leaves out has no
users in that slot.
"""

from __future__ import annotations

import asyncio
import hashlib
import itertools
import json
import time
from typing import Any

import numpy as np

from planner import Infeasible, InvalidProblem, OnlineConfig, check_finite
from planner.airspace.zones import parse_airspace, path_clearance_m
from planner.energy import DEFAULT_PROPULSION, Propulsion, flight_energy, parse_propulsion
from planner.fleet.session import (
    fleet_session_from_request,
    is_fleet_request,
    single_session_request,
)
from planner.kinematics.path import trapezoid_mean
from planner.problem import DEFAULT_METHOD
from planner.resources import RequestLimits, check_request_limits
from planner.uavs import renamed
from service.api import fleet_sessions
from service.api.deps import AppState
from service.api.errors import ConflictError, NotFoundError, RequestInvalidError, SolveTimeoutError
from service.api.plan_flights import refuse_plan_slot
from service.api.schemas import SessionRequest, SlotUpdate
from service.api.slotfallback import Fallback, outcome_json, waive_min_rates
from service.api.tasks import hold_slot
from service.api.wallclock import (
    clock_json,
    planner_config,
    refuse_hand_posted,
    slot_outcomes,
    take_clock,
    wall_history,
)
from service.db import DecisionRecord, SessionRecord, SlotTakenError


def request_limits(state: AppState) -> RequestLimits:
    """The settings' limits, named by their environment variables."""
    s = state.settings
    return RequestLimits(
        max_slots=s.max_slots,
        max_groups=s.max_groups,
        max_users_per_group=s.max_users_per_group,
        memory_budget_bytes=s.memory_budget_bytes,
        slots_name="SKYCAST_MAX_SLOTS",
        groups_name="SKYCAST_MAX_GROUPS",
        users_name="SKYCAST_MAX_USERS_PER_GROUP",
        memory_name="SKYCAST_MEMORY_BUDGET_MB",
    )


def check_plan_limits(state: AppState, request: dict[str, Any]) -> None:
    """Slot, group, user and memory limits of a plan request (422 naming field and setting)."""
    solver = request.get("solver") or {}
    method = str(solver.get("method", DEFAULT_METHOD)) if isinstance(solver, dict) else None
    check_request_limits(request, request_limits(state), method=method)


def body_digest(body: SlotUpdate | dict[str, Any]) -> str:
    """SHA-256 of the canonical JSON of a slot update (what "the same body" means)."""
    if isinstance(body, SlotUpdate):
        body = body.model_dump(mode="json")
    text = json.dumps(body, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def decision_json(record: DecisionRecord) -> dict[str, Any]:
    """The answer to a slot update (HTTP and WebSocket alike)."""
    return {
        "slot": record.slot,
        "breaking_point_m": record.breaking_point_m,
        "power_w": record.power_w,
        "rates_bps_hz": record.rates_bps_hz,
        "total_rate_bps_hz": record.total_rate_bps_hz,
        "slot_rate_bps_hz": record.slot_rate_bps_hz,
        "end_miss_m": record.end_miss_m,
        **(record.kinematics or {}),  # issue 21: velocity_mps, trajectory
    }


async def create_session(state: AppState, body: SessionRequest) -> dict[str, Any]:
    """Validate (limits, then the planner's own checks) and store a new session."""
    check_finite(body.model_dump(exclude_unset=True))  # JSON mode would write NaN as null
    config = body.model_dump(mode="json", exclude_unset=True)
    config.setdefault("policy", body.policy)
    clock = take_clock(config, time.time())  # issue 23: None for a client session
    check_request_limits(config, request_limits(state))
    if is_fleet_request(config):  # issue 25: a fleet of one is today's session
        single = single_session_request(config)
        if single is None:
            return await _create_fleet(state, config, clock)
        config = single
        with renamed(0):  # errors name the field the client sent: uavs[0].*
            online = OnlineConfig.from_request(config)
    else:
        online = OnlineConfig.from_request(config)
    if clock is not None:
        config["clock"] = clock
    record = await asyncio.to_thread(
        state.repo.create_session, config, online.slots, wall_clock=clock is not None
    )
    answer: dict[str, Any] = {
        "id": record.id,
        "slot": 0,
        "position_m": [float(v) for v in online.start_m],
        "slots": online.slots,
        "policy": online.policy,
        "groups": list(online.group_names),
        "status": "active",
    }
    if clock is not None:
        answer["clock"] = clock_json(clock, online.slots, 0)
    return answer


async def _create_fleet(
    state: AppState, config: dict[str, Any], clock: dict[str, Any] | None
) -> dict[str, Any]:
    """Issue 25: store a fleet session (the request as given, validated as a fleet)."""
    fleet = fleet_session_from_request(config)
    assert fleet is not None
    if clock is not None:
        config["clock"] = clock
    record = await asyncio.to_thread(
        state.repo.create_session, config, fleet.slots, wall_clock=clock is not None
    )
    answer = fleet_sessions.created_json(record, fleet)
    if clock is not None:
        answer["clock"] = clock_json(clock, fleet.slots, 0)
    return answer


def _group_names(config: dict[str, Any]) -> list[str]:
    return [str(g["name"]) for g in config["groups"]]


def users_by_group(
    state: AppState, names: list[str], update: SlotUpdate
) -> list[list[list[float]]]:
    """Map the body's groups onto the session's group order (422 naming the field)."""
    index = {name: i for i, name in enumerate(names)}
    users: list[list[list[float]]] = [[] for _ in names]
    seen: set[str] = set()
    limit = state.settings.max_users_per_group
    for g, group in enumerate(update.groups):
        if group.name not in index:
            raise RequestInvalidError(
                f"groups[{g}].name",
                f"unknown group {group.name!r}; the session's groups are {', '.join(names)}",
            )
        if group.name in seen:
            raise RequestInvalidError(f"groups[{g}].name", f"group {group.name!r} appears twice")
        seen.add(group.name)
        if len(group.users) > limit:
            raise RequestInvalidError(
                f"groups[{g}].users", f"at most {limit} users per group are allowed"
            )
        user_names: set[str] = set()
        for u, user in enumerate(group.users):
            if user.name is not None:
                if user.name in user_names:
                    raise RequestInvalidError(
                        f"groups[{g}].users[{u}].name",
                        f"duplicate user name {user.name!r} in the group",
                    )
                user_names.add(user.name)
        users[index[group.name]] = [list(user.position_m) for user in group.users]
    return users


async def _load(
    state: AppState, session_id: str, slot: int
) -> tuple[SessionRecord, DecisionRecord | None, DecisionRecord | None]:
    found = await asyncio.to_thread(state.repo.session_state, session_id, slot)
    if found is None or found[0].status != "active":
        raise NotFoundError(f"no active session {session_id!r}")
    return found


def _propulsion(config: dict[str, Any]) -> Propulsion:
    uav = config["uav"]
    return parse_propulsion(uav["propulsion"]) if "propulsion" in uav else DEFAULT_PROPULSION


def _flight_json(config: dict[str, Any], decisions: list[DecisionRecord]) -> dict[str, Any]:
    """Issue 12: propulsion power of every decided slot and the energy so far."""
    horizon = config["horizon"]
    tau = float(horizon["duration_s"]) / int(horizon["slots"])
    points = np.array(
        [list(config["uav"]["start_m"])] + [d.breaking_point_m for d in decisions], dtype=float
    )
    flight = flight_energy(_propulsion(config), points, tau)
    if decisions and all(d.kinematics is not None for d in decisions):
        # Issue 21: the speed varies within a slot; the model integrated over its samples.
        power = np.array([_slot_power_w(config, d.kinematics) for d in decisions if d.kinematics])
        return {
            "propulsion_power_w": power.tolist(),
            "propulsion_energy_j": float(power.sum() * tau),
        }
    return {
        "propulsion_power_w": flight.power_w.tolist(),
        "propulsion_energy_j": flight.energy_j,
    }


def _slot_power_w(config: dict[str, Any], kinematics: dict[str, Any]) -> float:
    """Issue 21: a slot's mean propulsion power along its trajectory samples (trapezoid)."""
    speeds = np.linalg.norm(np.asarray(kinematics["trajectory"]["velocity_mps"], float), axis=1)
    return float(trapezoid_mean(_propulsion(config).power_w(speeds)[None])[0])


def _kinematics_json(config: dict[str, Any], decisions: list[DecisionRecord]) -> dict[str, Any]:
    """Issue 21 (sessions with kinematics): the decided velocities (the start's first) and
    every decided slot's trajectory samples; nothing for other sessions."""
    if "max_accel_mps2" not in config["uav"]:
        return {}
    start = config["uav"].get("start_velocity_mps") or [0.0, 0.0]
    return {
        "velocities_mps": [list(start)]
        + [d.kinematics["velocity_mps"] for d in decisions if d.kinematics],
        "trajectories": [d.kinematics["trajectory"] for d in decisions if d.kinematics],
    }


def _airspace_json(config: dict[str, Any], decisions: list[DecisionRecord]) -> dict[str, Any]:
    """Issue 9: the session's airspace (normalised) and each decided segment's clearance (m)."""
    airspace = parse_airspace(config.get("airspace"))
    if airspace is None:
        return {"airspace": None, "airspace_clearance_m": None, "slot_clearance_m": []}
    points = [list(config["uav"]["start_m"])] + [d.breaking_point_m for d in decisions]
    per_slot = [
        path_clearance_m(airspace, np.array([a, b], dtype=float))
        for a, b in itertools.pairwise(points)
    ]
    return {
        "airspace": airspace.to_dict(),
        "airspace_clearance_m": min(c for c in per_slot if c is not None)
        if any(c is not None for c in per_slot)
        else None,
        "slot_clearance_m": per_slot,
    }


def answer_extras(config: dict[str, Any], decisions: list[DecisionRecord]) -> dict[str, Any]:
    """What a slot answer adds to the stored decision of the last of ``decisions``.

    Issue 12: ``propulsion_power_w`` (that slot's, W) and ``propulsion_energy_j`` (the
    session's energy up to it, J); issue 9: ``airspace_clearance_m`` (that slot's
    segment's smallest distance to a zone or the boundary, null without airspace).
    The energy is summed over every slot as the history's is (the same figure to
    the last bit); the clearance is that of the last segment only.
    """
    flight = _flight_json(config, decisions)
    airspace = parse_airspace(config.get("airspace"))
    clearance = None
    if airspace is not None and decisions:
        start_m = config["uav"]["start_m"]
        previous = decisions[-2].breaking_point_m if len(decisions) > 1 else start_m
        segment = np.array([list(previous), decisions[-1].breaking_point_m], dtype=float)
        clearance = path_clearance_m(airspace, segment)
    return {
        "propulsion_power_w": flight["propulsion_power_w"][-1],
        "propulsion_energy_j": flight["propulsion_energy_j"],
        "airspace_clearance_m": clearance,
    }


def answer_json(config: dict[str, Any], decisions: list[DecisionRecord]) -> dict[str, Any]:
    """The slot answer for the last of ``decisions`` (slots 1..n, in order), as
    :func:`decide_slot` gives it; the session event feed sends the same."""
    if fleet_sessions.is_fleet(config):
        return fleet_sessions.answer_json(config, decisions)
    return {**decision_json(decisions[-1]), **answer_extras(config, decisions)}


async def decide_slot(
    state: AppState,
    session_id: str,
    update: SlotUpdate,
    clock_record: dict[str, Any] | None = None,
    fallback: Fallback | None = None,
) -> dict[str, Any]:
    """Decide (or replay) one slot of a session; the decision JSON.

    When this instance flies the session live, the stored decision (the
    replayed one for a re-sent slot, which the flight does not fly twice)
    becomes the vehicle's next target before the answer goes out.

    Issue 12: the answer also has ``propulsion_power_w`` (this slot's, W) and
    ``propulsion_energy_j`` (the session's energy up to this slot, J, like the
    cumulative ``total_rate_bps_hz``), recomputed from the stored breaking points.

    Issue 23: ``clock_record`` is a wall session's own decision (its scheduler's record of
    the users used, stored in the slot body as ``clock``); without it such a session is 409.
    With it the stored record and the answer get ``outcome`` (:func:`outcome_json`): how the
    slot was decided, ``fallback`` the scheduler's rung after a failure
    (:mod:`service.api.slotfallback`).
    """
    arrived = time.perf_counter()
    flying = state.flights.arriving(session_id, update.slot, arrived)
    record, answer = await _decide_slot(state, session_id, update, clock_record, fallback)
    fleet = fleet_sessions.is_fleet(record.config)
    if fleet:
        # Issue 25: a fleet flight's coordinator takes it (queued, never blocking here).
        users = users_by_group(state, _group_names(record.config), update)
        state.flights.plans.session_decided(session_id, update.slot, answer, users)
    elif flying:
        # Inline, not in a thread: handing over is a locked, non-blocking socket send
        # (microseconds), and a thread hop would add to the command latency.  The users
        # and the answer are kept for the slot's flown rate (issue 21).
        users = users_by_group(state, _group_names(record.config), update)
        state.flights.decided(
            session_id, answer["slot"], answer["breaking_point_m"], arrived, answer, users
        )
    # Slots 1..slot are decided (and immutable): known here, else read once.
    decisions = state.repo.known_decisions(record.pk, update.slot)
    if decisions is None:
        decisions = await asyncio.to_thread(
            state.repo.decisions, record.pk, 0, through_slot=update.slot
        )
    extras = fleet_sessions.answer_extras if fleet else answer_extras
    answer.update(extras(record.config, decisions))
    return answer


async def _decide_slot(
    state: AppState,
    session_id: str,
    update: SlotUpdate,
    clock_record: dict[str, Any] | None,
    fallback: Fallback | None = None,
) -> tuple[SessionRecord, dict[str, Any]]:
    slot = update.slot
    # The next slot of a session this process knows (the usual case): no read before the
    # solve, so one database transaction and one thread hop per slot instead of two; the
    # write's unique (session, slot) and status check find what another replica did.
    known = state.repo.next_slot_state(session_id, slot) if clock_record is None else None
    if known is not None:
        record, previous = known
        existing: DecisionRecord | None = None
    else:
        record, previous, existing = await _load(state, session_id, slot)
    if clock_record is None:
        refuse_hand_posted(record.config, slot, record.last_slot)
        # Issue 21: a plan's session is fed by its flight (one read per session, cached).
        if state.repo.plan_known(record.pk):
            refuse_plan_slot(state.repo, record.pk, slot, record.last_slot)
        else:
            await asyncio.to_thread(refuse_plan_slot, state.repo, record.pk, slot, record.last_slot)
    body = update.model_dump(mode="json")
    digest = body_digest(body)
    # The body is checked against the session first (422 for an unknown or repeated
    # group), so a bad body for a decided slot is a 422 too, not a 409.
    users = users_by_group(state, _group_names(record.config), update)
    if existing is not None:
        if existing.body_sha256 == digest:
            return record, _decision_json(record, existing)
        raise ConflictError(
            f"slot {slot} was already decided with a different body",
            slot=slot,
            last_slot=record.last_slot,
        )
    if slot > record.slots:
        raise ConflictError(
            f"the session has {record.slots} slots; slot {slot} does not exist",
            slot=slot,
            last_slot=record.last_slot,
        )
    if slot != record.last_slot + 1:
        raise ConflictError(
            f"slot {slot} is out of order: the next slot is {record.last_slot + 1}",
            slot=slot,
            last_slot=record.last_slot,
        )
    # Issue 23: a wall slot's fallback waives minimum rates or serves nobody (a fleet has no
    # straight hold: its skip is the fleet decision with nobody to serve).
    served = [[] for _ in users] if fallback is not None and fallback.no_users else users
    if fleet_sessions.is_fleet(record.config):
        policy = str(record.config.get("policy", "greedy"))
        config = waive_min_rates(planner_config(record.config), fallback)
        payload = fleet_sessions.slot_payload(config, slot, previous, served)
        result = await _run_slot(state, fleet_sessions.TASK, payload, policy)
        decision = fleet_sessions.decision_record(slot, digest, result, previous)
    else:
        decision = await _decide_single(
            state, record, slot, digest, previous, served, fallback
        )
    slot_outcome = None
    if clock_record is not None:
        slot_outcome = outcome_json(record.config, users, decision.rates_bps_hz, fallback)
        body["clock"] = {**clock_record, "outcome": slot_outcome}
    try:
        stored = await _store_decision(state, record.pk, body, decision)
    except SlotTakenError:
        _, _, winner = await _load(state, session_id, slot)
        if winner is not None and winner.body_sha256 == digest:
            return record, _decision_json(record, winner)
        raise ConflictError(
            f"slot {slot} was decided concurrently with a different body", slot=slot
        ) from None
    if not stored:
        raise NotFoundError(f"session {session_id!r} was ended")
    state.feed.publish(session_id)
    answer = _decision_json(record, decision)
    if slot_outcome is not None:
        answer["outcome"] = slot_outcome
    return record, answer


async def _store_decision(
    state: AppState, session_pk: int, body: dict[str, Any], decision: DecisionRecord
) -> bool:
    """Commit a decision (False: the session was ended); issue 24: with other sessions' in
    one transaction (:mod:`service.db.writer`) unless ``SKYCAST_DB_GROUP_COMMIT=0``.

    Raises :class:`SlotTakenError` when the slot was decided elsewhere first.
    """
    if not state.settings.db_group_commit:
        return await asyncio.to_thread(state.repo.add_decision, session_pk, body, decision)
    outcome = await asyncio.wrap_future(state.repo.write_decision(session_pk, body, decision))
    if outcome is None:
        raise SlotTakenError(str(decision.slot))
    return outcome


async def _run_slot(
    state: AppState, task: str, payload: dict[str, Any], policy: str, hold: bool = False
) -> dict[str, Any]:
    """One decision in a solver process (``slot``, or issue 25's ``fleet_slot``), counted.

    ``hold`` (issue 23, a wall slot's last rung): hold position without the solver, which may
    be what is slow.
    """
    started = time.perf_counter()
    try:
        if hold:
            result: dict[str, Any] = await asyncio.to_thread(hold_slot, payload)
        else:
            result = await state.slot_pool.run(task, payload, state.settings.slot_timeout_s)
    except (Infeasible, InvalidProblem, SolveTimeoutError) as exc:
        outcome = "timeout" if isinstance(exc, SolveTimeoutError) else "infeasible"
        if isinstance(exc, InvalidProblem):
            outcome = "invalid"
        state.metrics.solves.labels("slot", outcome).inc()
        raise
    except Exception:
        state.metrics.solves.labels("slot", "error").inc()
        raise
    state.metrics.solve_seconds.labels("slot", policy).observe(time.perf_counter() - started)
    state.metrics.solves.labels("slot", "ok").inc()
    return result


def _decision_json(record: SessionRecord, decision: DecisionRecord) -> dict[str, Any]:
    if fleet_sessions.is_fleet(record.config):
        return fleet_sessions.decision_json(decision)
    return decision_json(decision)


async def _decide_single(
    state: AppState,
    record: SessionRecord,
    slot: int,
    digest: str,
    previous: DecisionRecord | None,
    users: list[list[list[float]]],
    fallback: Fallback | None = None,
) -> DecisionRecord:
    """Today's single-UAV decision of ``slot`` (not stored yet); ``users`` are those served."""
    payload = single_payload(record.config, slot, previous, users, fallback)
    policy = str(record.config.get("policy", "greedy"))
    hold = fallback is not None and fallback.hold
    result = await _run_slot(state, "slot", payload, policy, hold)
    return single_decision(slot, digest, previous, result)


def single_payload(
    config: dict[str, Any],
    slot: int,
    previous: DecisionRecord | None,
    users: Any,
    fallback: Fallback | None = None,
) -> dict[str, Any]:
    """The solver's ``slot`` task for a single-UAV session (``users`` per group)."""
    previous_m = previous.breaking_point_m if previous is not None else config["uav"]["start_m"]
    planner = waive_min_rates(planner_config(config), fallback)
    payload = {"config": planner, "slot": slot, "previous_m": previous_m, "users": users}
    if previous is not None and previous.kinematics is not None:
        # Issue 21: the previous decided state (q, v, a): the decision is a function of it.
        payload["previous_velocity_mps"] = previous.kinematics["velocity_mps"]
        payload["previous_accel_mps2"] = previous.kinematics["trajectory"]["acceleration_mps2"][-1]
    return payload


def single_decision(
    slot: int, digest: str, previous: DecisionRecord | None, result: dict[str, Any]
) -> DecisionRecord:
    """The decision record of a single-UAV ``slot`` task's ``result`` (not stored yet)."""
    cumulative = (previous.total_rate_bps_hz if previous is not None else 0.0) + result[
        "slot_rate_bps_hz"
    ]
    return DecisionRecord(
        slot=slot,
        body_sha256=digest,
        breaking_point_m=result["breaking_point_m"],
        power_w=result["power_w"],
        rates_bps_hz=result["rates_bps_hz"],
        slot_rate_bps_hz=result["slot_rate_bps_hz"],
        total_rate_bps_hz=cumulative,
        end_miss_m=result["end_miss_m"],
        kinematics={"velocity_mps": result["velocity_mps"], "trajectory": result["trajectory"]}
        if "velocity_mps" in result
        else None,
    )


def history_json(record: SessionRecord, decisions: list[DecisionRecord]) -> dict[str, Any]:
    """A session's history in the plan result's shape."""
    config = record.config
    horizon = config["horizon"]
    last = decisions[-1] if decisions else None
    if record.status != "active":
        status = record.status
    else:
        status = "complete" if record.last_slot >= record.slots else "active"
    whole = {
        "id": record.id,
        "status": status,
        "slot": record.last_slot,
        "slots": record.slots,
        "policy": str(config.get("policy", "greedy")),
        "groups": _group_names(config),
        "power_w": [d.power_w for d in decisions],
        "rates_bps_hz": [d.rates_bps_hz for d in decisions],
        "total_rate_bps_hz": last.total_rate_bps_hz if last is not None else 0.0,
        "slot_duration_s": float(horizon["duration_s"]) / int(horizon["slots"]),
        "created_at": record.created_at,
    }
    if fleet_sessions.is_fleet(config):  # issue 25
        return {
            **whole,
            **fleet_sessions.history_fields(config, decisions),
            **wall_history(config, record.slots, record.last_slot),
        }
    return {
        **whole,
        "breaking_points_m": [list(config["uav"]["start_m"])]
        + [d.breaking_point_m for d in decisions],
        "altitude_m": float(config["uav"]["altitude_m"]),
        **_flight_json(config, decisions),
        **_airspace_json(config, decisions),
        **wall_history(config, record.slots, record.last_slot),  # issue 23: wall only
        **_kinematics_json(config, decisions),
    }


async def session_history(state: AppState, session_id: str) -> dict[str, Any]:
    """``GET /v1/sessions/{id}``."""
    record = await asyncio.to_thread(state.repo.get_session, session_id)
    if record is None or record.status != "active":
        raise NotFoundError(f"no active session {session_id!r}")
    decisions = await asyncio.to_thread(state.repo.decisions, record.pk)
    return {**history_json(record, decisions), **await _wall_outcomes(state, record)}


async def _wall_outcomes(state: AppState, record: SessionRecord) -> dict[str, Any]:
    """Issue 23: a wall session's ``slot_outcomes`` (nothing for a client session)."""
    if "clock" not in record.config:
        return {}
    outcomes = await asyncio.to_thread(state.repo.positions.outcomes, record.pk)
    return slot_outcomes(record.config, outcomes)


async def end_session(state: AppState, session_id: str) -> dict[str, Any]:
    """``DELETE /v1/sessions/{id}``: abort its live flight with hold, then mark it ended."""
    await asyncio.to_thread(state.flights.end_session, session_id)
    record = await asyncio.to_thread(state.repo.end_session, session_id)
    if record is None:
        raise NotFoundError(f"no active session {session_id!r}")
    state.feed.publish(session_id)
    decisions = await asyncio.to_thread(state.repo.decisions, record.pk)
    return history_json(record, decisions)
