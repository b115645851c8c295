"""Issue 25: fleet sessions over the database (``uavs`` + ``fleet``): create, decide a slot,
read the history.

The same rules as :mod:`service.api.online` (slot order, replay of an identical body, 409
for a different one, committed before answered), the same storage: a fleet decision is a
``session_slots`` row whose top-level columns hold the first UAV's breaking point, each
group's power from its server and the fleet's rates, and whose JSON ``kinematics`` column
holds the fleet's parts under ``"fleet"`` (:class:`service.db.DecisionRecord`).  Each slot
is :func:`planner.fleet.online.decide_fleet` of the stored request, the previous slot's
points and association, and the body's users, so a restarted service continues a session.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from planner.energy import DEFAULT_PROPULSION, flight_energy, parse_propulsion
from planner.fleet.session import FleetSessionConfig
from service.db import DecisionRecord, SessionRecord

#: The worker task of a fleet decision (:func:`service.api.tasks.decide_fleet_slot`).
TASK = "fleet_slot"


def is_fleet(config: dict[str, Any]) -> bool:
    """A stored session config of a fleet (``uavs`` rather than ``uav``)."""
    return config.get("uavs") is not None


def created_json(record: SessionRecord, fleet: FleetSessionConfig) -> dict[str, Any]:
    """``POST /v1/sessions``'s answer for a fleet: every UAV at its start."""
    return {
        "id": record.id,
        "slot": 0,
        "position_m": [float(v) for v in fleet.uavs[0].start_m],
        "slots": fleet.slots,
        "policy": fleet.policy,
        "groups": list(fleet.group_names),
        "status": "active",
        "uavs": [
            {"name": name, "position_m": [float(v) for v in uav.start_m]}
            for name, uav in zip(fleet.names, fleet.uavs, strict=True)
        ],
    }


def slot_payload(
    config: dict[str, Any], slot: int, previous: DecisionRecord | None, users: list[Any]
) -> dict[str, Any]:
    """The worker's input: the previous slot's points and association (the starts at slot 1)."""
    if previous is None:
        previous_m = [list(u["start_m"]) for u in config["uavs"]]
        association = None
    else:
        assert previous.fleet is not None
        previous_m = [u["breaking_point_m"] for u in previous.fleet["uavs"]]
        association = previous.fleet["association"]
    payload = {
        "config": config,
        "slot": slot,
        "previous_m": previous_m,
        "users": users,
        "previous_association": association,
    }
    uavs = [] if previous is None or previous.fleet is None else previous.fleet["uavs"]
    if any("velocity_mps" in u for u in uavs):
        # Issue 21: every kinematic UAV's previous decided state (q, v, a), None for the others.
        payload["previous_velocity_mps"] = [u.get("velocity_mps") for u in uavs]
        payload["previous_accel_mps2"] = [
            u["trajectory"]["acceleration_mps2"][-1] if "trajectory" in u else None for u in uavs
        ]
    return payload


def decision_record(
    slot: int, digest: str, result: dict[str, Any], previous: DecisionRecord | None
) -> DecisionRecord:
    """The row of a fleet decision (see the module's note on the columns)."""
    uavs = result["uavs"]
    group_power = np.sum([u["power_w"] for u in uavs], axis=0)
    cumulative = (previous.total_rate_bps_hz if previous is not None else 0.0) + result[
        "slot_rate_bps_hz"
    ]
    return DecisionRecord(
        slot=slot,
        body_sha256=digest,
        breaking_point_m=list(uavs[0]["breaking_point_m"]),
        power_w=[float(v) for v in group_power],
        rates_bps_hz=result["rates_bps_hz"],
        slot_rate_bps_hz=result["slot_rate_bps_hz"],
        total_rate_bps_hz=cumulative,
        end_miss_m=result["end_miss_m"],
        fleet={
            "uavs": uavs,
            "association": result["association"],
            "min_separation_m": result["min_separation_m"],
        },
    )


#: A UAV's keys in a fleet slot answer (velocity_mps, trajectory: kinematics only, issue 21;
#: airspace_clearance_m: with an airspace only).
ANSWER_KEYS = (
    "name",
    "breaking_point_m",
    "power_w",
    "rates_bps_hz",
    "velocity_mps",
    "trajectory",
    "airspace_clearance_m",
)


def decision_json(record: DecisionRecord) -> dict[str, Any]:
    """The answer to a fleet slot update (/work/wt/CONTRACTS.md, "Sessions")."""
    fleet = record.fleet
    assert fleet is not None
    return {
        "slot": record.slot,
        "uavs": [
            {k: u[k] for k in ANSWER_KEYS if k in u}  # issue 21 and 9's keys where present
            for u in fleet["uavs"]
        ],
        "association": fleet["association"],
        "rates_bps_hz": record.rates_bps_hz,
        "slot_rate_bps_hz": record.slot_rate_bps_hz,
        "total_rate_bps_hz": record.total_rate_bps_hz,
        "min_separation_m": fleet["min_separation_m"],
        "end_miss_m": record.end_miss_m,
    }


def _energy(config: dict[str, Any], decisions: list[DecisionRecord]) -> list[dict[str, Any]]:
    """Per UAV: its propulsion power per decided slot and its energy so far (issue 12)."""
    horizon = config["horizon"]
    tau = float(horizon["duration_s"]) / int(horizon["slots"])
    out = []
    for k, uav in enumerate(config["uavs"]):
        points = np.array(
            [list(uav["start_m"])]
            + [d.fleet["uavs"][k]["breaking_point_m"] for d in decisions if d.fleet],
            dtype=float,
        )
        if "max_accel_mps2" in uav:  # issue 21: each slot's power along its trajectory
            power = [float(d.fleet["uavs"][k]["propulsion_power_w"]) for d in decisions if d.fleet]
            out.append({"propulsion_power_w": power, "propulsion_energy_j": sum(power) * tau})
            continue
        model = parse_propulsion(uav["propulsion"]) if "propulsion" in uav else DEFAULT_PROPULSION
        flight = flight_energy(model, points, tau)
        out.append(
            {"propulsion_power_w": flight.power_w.tolist(), "propulsion_energy_j": flight.energy_j}
        )
    return out


def _slot_clearance_m(decision: DecisionRecord) -> float | None:
    """Issue 9: a slot's least airspace clearance over the UAVs (None without an airspace)."""
    assert decision.fleet is not None
    uavs = decision.fleet["uavs"]
    found = [u["airspace_clearance_m"] for u in uavs if "airspace_clearance_m" in u]
    return float(min(found)) if found else None


def _kinematics(uav: dict[str, Any], mine: list[dict[str, Any]]) -> dict[str, Any]:
    """Issue 21, a kinematic UAV's history: its velocities (the start's first) and every
    decided slot's trajectory samples; nothing for a UAV without kinematics."""
    if "max_accel_mps2" not in uav:
        return {}
    start = uav.get("start_velocity_mps") or [0.0, 0.0]
    return {
        "velocities_mps": [list(start)] + [u["velocity_mps"] for u in mine],
        "trajectories": [u["trajectory"] for u in mine],
    }


def answer_extras(config: dict[str, Any], decisions: list[DecisionRecord]) -> dict[str, Any]:
    """The fleet's propulsion figures up to the last of ``decisions``: this slot's power and
    the energy so far, summed over the UAVs (and per UAV in ``uavs``)."""
    energy = _energy(config, decisions)
    return {
        "propulsion_power_w": float(sum(e["propulsion_power_w"][-1] for e in energy)),
        "propulsion_energy_j": float(sum(e["propulsion_energy_j"] for e in energy)),
        "airspace_clearance_m": _slot_clearance_m(decisions[-1]),
    }


def answer_json(config: dict[str, Any], decisions: list[DecisionRecord]) -> dict[str, Any]:
    """The slot answer for the last of ``decisions`` (the event feed sends the same)."""
    return {**decision_json(decisions[-1]), **answer_extras(config, decisions)}


def history_fields(config: dict[str, Any], decisions: list[DecisionRecord]) -> dict[str, Any]:
    """``GET /v1/sessions/{id}`` of a fleet: the whole's fields and ``uavs``, ``association``."""
    energy = _energy(config, decisions)
    uavs = []
    for k, uav in enumerate(config["uavs"]):
        mine = [d.fleet["uavs"][k] for d in decisions if d.fleet]
        uavs.append(
            {
                "name": uav["name"],
                "breaking_points_m": [list(uav["start_m"])] + [u["breaking_point_m"] for u in mine],
                "power_w": [u["power_w"] for u in mine],
                "rates_bps_hz": [u["rates_bps_hz"] for u in mine],
                "total_rate_bps_hz": float(sum(sum(u["rates_bps_hz"]) for u in mine)),
                "altitude_m": float(uav["altitude_m"]),
                **energy[k],
                **_kinematics(uav, mine),
            }
        )
    n = len(decisions)
    per_slot = [_slot_clearance_m(d) for d in decisions if d.fleet]
    clear = [c for c in per_slot if c is not None]
    return {
        "breaking_points_m": uavs[0]["breaking_points_m"],
        "altitude_m": uavs[0]["altitude_m"],
        "uavs": uavs,
        "association": [d.fleet["association"] for d in decisions if d.fleet],
        "min_separation_m": min(
            (d.fleet["min_separation_m"] for d in decisions if d.fleet), default=None
        ),
        "fleet": _fleet_rules(config),
        "propulsion_power_w": [
            float(sum(e["propulsion_power_w"][i] for e in energy)) for i in range(n)
        ],
        "propulsion_energy_j": float(sum(e["propulsion_energy_j"] for e in energy)),
        **_airspace(config),
        "airspace_clearance_m": min(clear) if clear else None,
        "slot_clearance_m": per_slot,
    }


def _airspace(config: dict[str, Any]) -> dict[str, Any]:
    """Issue 9: the fleet session's airspace, normalised (None without one)."""
    if config.get("airspace") is None:
        return {"airspace": None}
    from planner.airspace.zones import parse_airspace

    airspace = parse_airspace(config["airspace"])
    return {"airspace": None if airspace is None else airspace.to_dict()}


def _fleet_rules(config: dict[str, Any]) -> dict[str, Any]:
    fleet = config.get("fleet") or {}
    return {
        "bands": fleet.get("bands", "orthogonal"),
        "min_separation_m": float(fleet.get("min_separation_m", 10.0)),
        "association": fleet.get("association", "auto"),
        "reassociate": bool(fleet.get("reassociate", False)),
    }

