"""Issue 21: online sessions with an airspace and kinematics (every point of each piece clear)."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest

from planner.errors import KinematicsInfeasible
from planner.online.config import OnlineConfig
from planner.online.decision import OnlinePlanner, decide
from tests.planner.kinematics.test_kinematics import _session
from tests.utils.kinematics_check import check_clearance, check_trajectory, joined_segments

DISK = {"center_m": [0.0, 0.0], "radius_m": 8.0}
SQUARE = {"polygon_m": [[-6.0, -6.0], [6.0, -6.0], [6.0, 6.0], [-6.0, 6.0]]}
MARGIN = 1.0


def _request(policy: str, jerk: float | None, zone: dict[str, Any]) -> dict[str, Any]:
    _, _, request = _session(policy, jerk)  # the kinematic session of test_kinematics
    request["airspace"] = {"no_fly": [zone], "margin_m": MARGIN}
    return request


def _polygon_clearance(position_m: list[list[float]], polygon: list[list[float]]) -> float:
    """Independent: the sampled polyline's distance to a convex polygon (shapely-free)."""
    pts = np.asarray(position_m)
    poly = np.asarray(polygon)
    # inside test for a convex counter-clockwise polygon
    edges = np.roll(poly, -1, axis=0) - poly
    cross = edges[None, :, 0] * (pts[:, None, 1] - poly[None, :, 1]) - edges[None, :, 1] * (
        pts[:, None, 0] - poly[None, :, 0]
    )
    if np.any((cross > 0).all(axis=1)):
        return 0.0
    best = np.inf
    for a, b in itertools.pairwise(np.vstack([poly, poly[:1]])):
        # distance between the segment a-b and every chord of the path, sampled finely
        t = np.linspace(0.0, 1.0, 201)[:, None]
        edge = a + t * (b - a)
        for p, q in itertools.pairwise(pts):
            ab = q - p
            s = np.clip(((edge - p) @ ab) / max(ab @ ab, 1e-300), 0.0, 1.0)
            best = min(best, float(np.linalg.norm(p + s[:, None] * ab - edge, axis=1).min()))
    return best


@pytest.mark.parametrize("policy", ["greedy", "receding"])
@pytest.mark.parametrize("jerk", [None, 5.0])
@pytest.mark.parametrize("zone", [DISK, SQUARE], ids=["disk", "square"])
def test_online_airspace_kinematics_every_point_clear(
    policy: str, jerk: float | None, zone: dict[str, Any]
) -> None:
    request = _request(policy, jerk, zone)
    config = OnlineConfig.from_request(request)
    users = [np.array([u["position_m"] for u in g["users"]]) for g in request["groups"]]
    planner = OnlinePlanner(config)
    for n in range(config.slots):
        planner.step([u + np.array([1.0 * n, 0.0]) for u in users])
    d = planner.decisions
    segments = [x.trajectory for x in d]
    assert all(s is not None for s in segments)
    traj = joined_segments(segments)
    q = planner.breaking_points_m
    vel = np.vstack([np.zeros(2)] + [x.velocity_mps for x in d])
    check_trajectory(traj, q.tolist(), vel.tolist(), 3.0, 10.0, 2.5, jerk)
    np.testing.assert_array_equal(q[-1], config.end_m)
    sag = 2.5 * traj["dt_s"] ** 2 / 8
    for seg, decision in zip(segments, d, strict=True):
        assert decision.airspace_clearance_m is not None
        assert decision.airspace_clearance_m >= MARGIN - 1e-9
        pos = seg.position_m.tolist()
        if "center_m" in zone:
            got = check_clearance(pos, [zone], sag)
        else:
            got = _polygon_clearance(pos, zone["polygon_m"]) - sag
        assert got >= MARGIN - 1e-6
    # the straight line crosses the zone: the trajectory really went round it
    assert np.abs(np.asarray(traj["position_m"])[:, 1]).max() > 6.0


def test_online_airspace_kinematics_decision_is_pure() -> None:
    request = _request("greedy", 5.0, DISK)
    config = OnlineConfig.from_request(request)
    users = [np.array([u["position_m"] for u in g["users"]]) for g in request["groups"]]
    first = decide(config, 1, config.start_m, users)
    second = decide(
        config, 2, first.breaking_point_m, users, first.velocity_mps, first.acceleration_mps2
    )
    again = decide(
        config, 2, first.breaking_point_m, users, first.velocity_mps, first.acceleration_mps2
    )
    np.testing.assert_array_equal(second.trajectory.position_m, again.trajectory.position_m)
    assert second.airspace_clearance_m == again.airspace_clearance_m


def test_online_airspace_kinematics_no_piece_clears_is_infeasible_naming_airspace() -> None:
    # Flying at 10 m/s straight at a zone 8 m ahead: no piece brakes or dodges in time.
    request = _request("greedy", None, {"center_m": [-20.0, 0.0], "radius_m": 6.0})
    request["uav"]["start_velocity_mps"] = [10.0, 0.0]
    config = OnlineConfig.from_request(request)
    users = [np.array([u["position_m"] for u in g["users"]]) for g in request["groups"]]
    with pytest.raises(KinematicsInfeasible) as err:
        decide(config, 1, config.start_m, users)
    assert err.value.field_name == "airspace"
