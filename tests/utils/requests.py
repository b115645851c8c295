"""Requests that exercise every field of the request schemas (for generated tests)."""

from __future__ import annotations

import copy
from typing import Any


def _platform() -> dict[str, Any]:
    return {
        "uav": {
            "start_m": [-20.0, 0.0],
            "end_m": [20.0, 0.0],
            "altitude_m": 25.0,
            "max_speed_mps": 10.0,
            "max_power_w": 2.0,
            # Zeng, Xu, Zhang (TWC 2019) Table I, every field given; a budget that binds nothing.
            "propulsion": {
                "weight_n": 20.0,
                "air_density_kg_m3": 1.225,
                "rotor_radius_m": 0.4,
                "rotor_disc_area_m2": 0.503,
                "blade_angular_velocity_rad_s": 300.0,
                "tip_speed_mps": 120.0,
                "rotor_solidity": 0.05,
                "fuselage_drag_ratio": 0.6,
                "induced_power_correction": 0.1,
                "profile_drag_coefficient": 0.012,
            },
            "energy_budget_j": 1.0e7,
        },
        "horizon": {"duration_s": 6.0, "slots": 3},
        # Issue 12: the probabilistic LoS channel with its four numbers by name (urban).
        "channel": {
            "ref_gain_db": -30.0,
            "noise_power_dbw": -90.0,
            "model": "probabilistic_los",
            "los": {"a": 9.61, "b": 0.16, "eta_los_db": 1.0, "eta_nlos_db": 20.0},
        },
        # Issue 9: every airspace field, away from the straight line (it binds nothing).
        "airspace": {
            "boundary_m": [[-40.0, -30.0], [40.0, -30.0], [40.0, 30.0], [-40.0, 30.0]],
            "no_fly": [
                {"name": "school", "polygon_m": [[-5.0, 20.0], [5.0, 20.0], [5.0, 25.0]]},
                {"name": "mast", "center_m": [0.0, -25.0], "radius_m": 2.0},
            ],
            "margin_m": 0.5,
        },
    }


def _users() -> list[list[dict[str, Any]]]:
    return [
        [
            {"name": "u1", "position_m": [3.5, -12.0]},
            {"name": "u2", "track_m": [[0.0, 5.0], [1.0, 5.0], None]},
        ],
        [{"name": "u1", "track_m": [[-10.0, 10.0], [-9.0, 10.0], [-8.0, 10.0]]}],
    ]


def rich_plan_request() -> dict[str, Any]:
    """A valid ``POST /v1/plans`` request with every field (a fixed user, tracks, a null)."""
    return {
        **_platform(),
        "groups": [
            {"name": f"g{g + 1}", "min_rate_bps_hz": 0.25, "users": users}
            for g, users in enumerate(_users())
        ],
        "solver": {"method": "asm", "max_iterations": 5},
    }


def rich_session_request() -> dict[str, Any]:
    """A ``POST /v1/sessions`` body with every field of the schema (groups carry users too).

    It passes the schema; the planner refuses ``uav.energy_budget_j`` for sessions,
    so a session to post slot updates to comes from :func:`valid_session_request`.
    """
    return {
        **_platform(),
        "groups": [
            {"name": f"g{g + 1}", "min_rate_bps_hz": 0.25, "users": users}
            for g, users in enumerate(_users())
        ],
        "policy": "greedy",
        "reachability": True,
    }


def valid_session_request() -> dict[str, Any]:
    """:func:`rich_session_request` without the fields sessions refuse (``energy_budget_j``)."""
    request = rich_session_request()
    del request["uav"]["energy_budget_j"]
    return request


def rich_slot_update() -> dict[str, Any]:
    """A valid slot-1 update of :func:`valid_session_request`'s session."""
    return {
        "slot": 1,
        "groups": [
            {"name": "g1", "users": [{"name": "u1", "position_m": [3.5, -12.0]}]},
            {"name": "g2", "users": [{"name": "u1", "position_m": [-10.0, 10.0]}]},
        ],
    }


def with_altitude_range(request: dict[str, Any]) -> dict[str, Any]:
    """The other form of ``uav.altitude_m`` (issue 12): a range, with its companion fields.

    A request holds one form only, so the schema walk covers the union of both.
    """
    out = copy.deepcopy(request)
    out["uav"].update(
        altitude_m={"min": 20.0, "max": 30.0},
        max_climb_mps=2.0,
        start_altitude_m=25.0,
        end_altitude_m=25.0,
    )
    return out


def with_kinematics(request: dict[str, Any]) -> dict[str, Any]:
    """Issue 21: the kinematic fields of ``uav`` (not combined with an energy budget, so
    it is dropped); a form of its own for the schema walk, as the altitude range is."""
    out = copy.deepcopy(request)
    out["uav"].pop("energy_budget_j", None)
    out["uav"].update(
        max_accel_mps2=2.5,
        max_jerk_mps3=5.0,
        start_velocity_mps=[0.5, 0.0],
        end_velocity_mps=[0.0, 0.0],
    )
    return out


def with_wall_clock(request: dict[str, Any]) -> dict[str, Any]:
    """Issue 23: a session that keeps its own clock, with every clock field (a form of its
    own for the schema walk: those fields go with ``clock: "wall"`` only)."""
    out = copy.deepcopy(request)
    groups = [g["name"] for g in out["groups"]]
    out.update(
        clock="wall",
        lead_s=1.5,
        clock_speedup=10.0,
        roster=[{"user": "alice/phone", "group": groups[0]}],
        unknown_users=groups[-1],
        max_age_s=4.0,
        max_accuracy_m=25.0,
        origin={"lat_deg": -33.86, "lon_deg": 151.21, "alt_m": 20.0},
    )
    return out


def with_fleet(request: dict[str, Any]) -> dict[str, Any]:
    """Issue 25: ``uav`` as a fleet of two (``uavs``, the second 15 m north) with every
    ``fleet`` field; a form of its own for the schema walk."""
    out = copy.deepcopy(request)
    uav = out.pop("uav")
    second = copy.deepcopy(uav)
    second["start_m"] = [uav["start_m"][0], uav["start_m"][1] + 15.0]
    second["end_m"] = [uav["end_m"][0], uav["end_m"][1] + 15.0]
    out["uavs"] = [{"name": "a", **uav}, {"name": "b", **second}]
    out["fleet"] = {
        "bands": "orthogonal",
        "min_separation_m": 10.0,
        "association": "auto",
        "reassociate": False,
    }
    return out
