"""Online planning against simulated users, compared with the offline oracle.

:func:`simulate` realises user tracks (:mod:`planner.simulation.mobility`), runs the
online policy slot by slot on them, then plans offline on the same realised
tracks (the oracle that knew them in advance).  Both results have the shape
of the plan result, plus the tracks so that anyone can re-evaluate them.

``tracks_m[n][g][k]`` is user k of group g in slot n+1, ``None`` (JSON
``null``) when that user is absent; column k is one person throughout.  A
plan request whose ``groups[g].users[k].track_m`` is
``[tracks_m[n][g][k] for n in range(N)]`` (same platform and groups)
reproduces the ``offline`` result exactly.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from planner.errors import InvalidProblem
from planner.online.config import OnlineConfig
from planner.online.decision import OnlinePlanner, SlotDecision
from planner.plan import plan
from planner.problem import Problem, pack_users
from planner.simulation.mobility import Area, simulate_tracks, user_tracks_json


def simulate(
    problem: Problem,
    *,
    policy: str = "greedy",
    reachability: bool = True,
    user_speed_mps: tuple[float, float] = (0.0, 3.0),
    poisson_rate: float | None = None,
    seed: int = 0,
    area: Area | None = None,
    on_slot: Callable[[SlotDecision], None] | None = None,
) -> dict[str, Any]:
    """Run one simulation; returns the ``skycast simulate`` JSON (see README).

    The users start at the problem's slot-1 positions; ``area`` defaults to
    the disk around the origin holding them all, at least 50 m in radius
    (the paper's coverage radius).  ``on_slot`` is called with each slot's
    decision as soon as it is made, and may block (a caller flying the
    decisions waits there for the slot's real time).
    """
    rng = np.random.default_rng(seed)
    initial = [problem.users_m[0, g][: _count(problem, g)] for g in range(problem.n_groups)]
    if area is None:
        reach = max(
            (float(np.linalg.norm(p, axis=-1).max()) for p in initial if len(p)), default=0.0
        )
        area = Area(centre_m=np.zeros(2), radius_m=max(50.0, reach))
    tracks = simulate_tracks(
        rng, initial, problem.slots, problem.slot_duration_s, user_speed_mps, area, poisson_rate
    )
    # Issue 12: the online policies fly at one altitude and know no energy budget.
    if problem.energy_budget_j is not None:
        raise InvalidProblem("uav.energy_budget_j", "is not supported online (simulate)")
    if problem.altitude_range is not None:
        raise InvalidProblem("uav.altitude_m", "online policies fly at a fixed altitude (a number)")
    config = OnlineConfig.from_problem(problem, policy=policy, reachability=reachability)
    online = OnlinePlanner(config)
    for slot_users in tracks:
        decision = online.step(slot_users)
        if on_slot is not None:
            on_slot(decision)
    last = online.decisions[-1]
    users_m, present = pack_users(tracks)
    realised = replace(problem, users_m=users_m, present=present)
    offline = plan(realised).to_dict()
    return {
        "online": {
            "status": "reached_end" if last.end_miss_m == 0.0 else "missed_end",
            "policy": policy,
            "reachability": reachability,
            "breaking_points_m": online.breaking_points_m.tolist(),
            "power_w": [d.power_w.tolist() for d in online.decisions],
            "rates_bps_hz": [d.rates_bps_hz.tolist() for d in online.decisions],
            "total_rate_bps_hz": online.total_rate_bps_hz,
            "slot_duration_s": problem.slot_duration_s,
            "altitude_m": problem.altitude_m,
            "groups": list(problem.group_names),
            "end_miss_m": last.end_miss_m,
            "propulsion_energy_j": online.propulsion_energy_j,
            "propulsion_power_w": [d.propulsion_power_w for d in online.decisions],
        },
        "offline": offline,
        "reached_end": last.end_miss_m == 0.0,
        "tracks_m": user_tracks_json(tracks),
    }


def _count(problem: Problem, group: int) -> int:
    """Number of distinct user rows of ``group`` in slot 1 (undo the padding)."""
    if problem.user_names:
        return len(problem.user_names[group])
    return int(problem.users_m.shape[2])
