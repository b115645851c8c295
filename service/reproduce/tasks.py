"""One unit of work of ``skycast reproduce`` and the function that executes it.

A :class:`Task` is plain, picklable data: a planner request (the ``skycast
plan`` contract) and, for mobile users, how to realise their tracks.  It runs
in any worker process (a local process pool or a Dask worker) through
:func:`execute`, which never raises: planner errors and unexpected failures
become an :class:`Outcome` with a ``status`` so that one bad instance never
stops a reproduction.

Two kinds of task exist:

``plan``
    :func:`planner.plan` on the request.  With :class:`Mobility` the users'
    tracks are first realised exactly as :func:`planner.simulate` realises
    them (same seed, same area, same draws), so an offline plan is the oracle
    of the online run with the same mobility.
``online``
    :func:`planner.simulate` with a policy; its ``offline`` part (the
    request's method on the same realised tracks) is kept for the ratio.
``fleet``
    (issue 25) :func:`planner.plan_request` on a fleet request (``uavs``; a
    fleet of one is today's ``uav`` request and result); verified by the
    planner's fleet evaluation (``planner.fleet.evaluate.fleet_rates``).
"""

from __future__ import annotations

import importlib
import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from planner import (
    Infeasible,
    InvalidProblem,
    Problem,
    SolverFailed,
    evaluate,
    pack_users,
    plan,
    plan_request,
    problem_from_request,
    simulate,
)
from planner.model import FloatArray
from planner.research.altitude_plan import at_profile
from planner.simulation.mobility import (
    Area,
    MaybePoint,
    present_users,
    simulate_tracks,
    user_tracks_json,
)

#: Statuses of an :class:`Outcome`.
OK, INFEASIBLE, INVALID, FAILED, ERROR = "ok", "infeasible", "invalid", "solver_failed", "error"
Tracks = list[list[FloatArray]]
#: Relative agreement demanded between a reported total rate and an independent evaluation.
VERIFY_RTOL = 1e-6


@dataclass(frozen=True)
class Mobility:
    """How the users move: the planner's random way point, optionally with Poisson group sizes."""

    seed: int
    user_speed_mps: tuple[float, float] = (0.0, 3.0)
    poisson_rate: float | None = None
    area_radius_m: float = 50.0


@dataclass(frozen=True)
class Task:
    """A planner request plus what to do with it (see the module docstring)."""

    kind: str  # "plan" | "online"
    request: dict[str, Any]
    mobility: Mobility | None = None
    policy: str = "greedy"
    reachability: bool = True

    @property
    def key(self) -> str:
        """A canonical text of the task: equal keys give equal outcomes (used to share work)."""
        return json.dumps(asdict(self), sort_keys=True)

    @property
    def instance_key(self) -> str:
        """The key without the solver options: the same instance, whatever the method."""
        return replace(self, request={k: v for k, v in self.request.items() if k != "solver"}).key

    @property
    def method(self) -> str:
        return str(self.request.get("solver", {}).get("method", "global"))

    @property
    def cost_rank(self) -> int:
        """Submission order: the slow ``paper`` tasks first, so that the pool ends together."""
        return 0 if self.method == "paper" else 1


@dataclass
class Outcome:
    """What a task produced; plain data, shipped back from the worker."""

    status: str
    total_rate_bps_hz: float = float("nan")
    solve_time_s: float = float("nan")
    upper_bound_bps_hz: float | None = None
    breaking_points_m: list[list[float]] = field(default_factory=list)
    verified: bool = False
    reached_end: bool | None = None
    end_miss_m: float | None = None
    offline_total_rate_bps_hz: float | None = None
    offline_breaking_points_m: list[list[float]] = field(default_factory=list)
    tracks_m: list[list[list[MaybePoint]]] = field(default_factory=list)
    message: str = ""
    # issue 12: the plan's propulsion energy and (altitude range) its profile
    propulsion_energy_j: float | None = None
    altitudes_m: list[float] = field(default_factory=list)
    # issue 25: a fleet's UAVs, each group's mean rate over the slots, the least distance
    uav_breaking_points_m: list[list[list[float]]] = field(default_factory=list)
    group_rates_bps_hz: list[float] = field(default_factory=list)
    min_separation_m: float | None = None

    @property
    def least_group_rate_bps_hz(self) -> float:
        """The least over the groups of a group's mean rate over the slots (NaN without)."""
        return min(self.group_rates_bps_hz) if self.group_rates_bps_hz else float("nan")

    @property
    def ok(self) -> bool:
        return self.status == OK


def realised_problem(task: Task) -> tuple[Problem, Tracks | None]:
    """The task's :class:`planner.Problem`, with the users' tracks realised when it has mobility.

    Returns
    -------
    problem : Problem
        The problem, its ``users_m`` replaced by the realised tracks.
    tracks : list or None
        ``tracks[n][g]``, an ``(U_ng, 2)`` array, or ``None`` for fixed users.
    """
    problem = problem_from_request(task.request)
    if task.mobility is None:
        return problem, None
    mob = task.mobility
    # The same draws as planner.simulate: a fresh generator from the seed, the tracks first.
    rng = np.random.default_rng(mob.seed)
    initial = [problem.users_m[0, g][: len(problem.user_names[g])] for g in range(problem.n_groups)]
    tracks = simulate_tracks(
        rng,
        initial,
        problem.slots,
        problem.slot_duration_s,
        mob.user_speed_mps,
        Area(np.zeros(2), mob.area_radius_m),
        mob.poisson_rate,
    )
    users_m, present = pack_users(tracks)
    return replace(problem, users_m=users_m, present=present), tracks


def _tracks_json(tracks: Tracks | None) -> list[list[list[MaybePoint]]]:
    if tracks is None:
        return []
    return user_tracks_json(tracks)


def _verify(problem: Problem, breaking_points_m: Any, power_w: Any, total: float) -> bool:
    """An independent evaluation of the model confirms feasibility and the total rate."""
    check = evaluate(problem, np.asarray(breaking_points_m, float), np.asarray(power_w, float))
    return bool(check.feasible) and abs(check.total_rate_bps_hz - total) <= VERIFY_RTOL * max(
        1.0, abs(total)
    )


def _run_plan(task: Task) -> Outcome:
    problem, tracks = realised_problem(task)
    result = plan(problem)
    checked = problem
    if result.altitudes_m is not None:  # issue 12: verify each slot at its altitude
        checked = at_profile(problem, result.altitudes_m)
    return Outcome(
        status=OK,
        total_rate_bps_hz=result.total_rate_bps_hz,
        solve_time_s=result.solve_time_s,
        upper_bound_bps_hz=result.upper_bound_bps_hz,
        breaking_points_m=result.breaking_points_m.tolist(),
        verified=_verify(
            checked, result.breaking_points_m, result.power_w, result.total_rate_bps_hz
        ),
        tracks_m=_tracks_json(tracks),
        propulsion_energy_j=result.propulsion_energy_j,
        altitudes_m=[] if result.altitudes_m is None else result.altitudes_m.tolist(),
    )


def _run_online(task: Task) -> Outcome:
    if task.mobility is None:
        raise ValueError("an online task needs a mobility model")
    mob = task.mobility
    problem = problem_from_request(task.request)
    started = time.perf_counter()
    doc = simulate(
        problem,
        policy=task.policy,
        reachability=task.reachability,
        user_speed_mps=mob.user_speed_mps,
        poisson_rate=mob.poisson_rate,
        seed=mob.seed,
        area=Area(np.zeros(2), mob.area_radius_m),
    )
    wall_s = time.perf_counter() - started
    online, offline = doc["online"], doc["offline"]
    tracks = present_users(doc["tracks_m"])
    users_m, present = pack_users(tracks)
    realised = replace(problem, users_m=users_m, present=present)
    # The online path is verified only where it claims to be a valid plan (it reached the end).
    verified = bool(doc["reached_end"]) and _verify(
        realised, online["breaking_points_m"], online["power_w"], online["total_rate_bps_hz"]
    )
    return Outcome(
        status=OK,
        total_rate_bps_hz=float(online["total_rate_bps_hz"]),
        solve_time_s=max(0.0, wall_s - float(offline["solve_time_s"])),
        breaking_points_m=online["breaking_points_m"],
        verified=verified,
        reached_end=bool(doc["reached_end"]),
        end_miss_m=float(online["end_miss_m"]),
        offline_total_rate_bps_hz=float(offline["total_rate_bps_hz"]),
        offline_breaking_points_m=offline["breaking_points_m"],
        tracks_m=doc["tracks_m"],
    )


def _verify_fleet(request: dict[str, Any], result: dict[str, Any]) -> bool:
    """The planner's fleet evaluation confirms the rates, the total and the separation."""
    # Imported by name: the fleet package is the planner's, this module only calls it.
    problem_mod: Any = importlib.import_module("planner.fleet.problem")
    evaluate_mod: Any = importlib.import_module("planner.fleet.evaluate")
    fp = problem_mod.fleet_from_request(request)
    names = [u["name"] for u in result["uavs"]]
    q_m = np.array([u["breaking_points_m"] for u in result["uavs"]], float)
    power_w = np.array([u["power_w"] for u in result["uavs"]], float)
    assoc = np.array([[names.index(a) for a in row] for row in result["association"]])
    rates = np.asarray(evaluate_mod.fleet_rates(fp, q_m, assoc, power_w), float)
    reported = np.asarray(result["rates_bps_hz"], float)
    total = float(result["total_rate_bps_hz"])
    least = float(np.min(evaluate_mod.chord_min_distances(q_m)[np.triu_indices(len(names), 1)]))
    d = float(result["fleet"]["min_separation_m"])
    return (
        bool(np.allclose(rates, reported, rtol=VERIFY_RTOL, atol=1e-9))
        and abs(float(rates.sum()) - total) <= VERIFY_RTOL * max(1.0, abs(total))
        and least >= d * (1 - 1e-9)
    )


def _run_fleet(task: Task) -> Outcome:
    result = plan_request(task.request)
    rates = np.asarray(result["rates_bps_hz"], float)
    if "uavs" not in result:  # a fleet of one: today's request and result
        problem = problem_from_request(task.request)
        verified = _verify(
            problem, result["breaking_points_m"], result["power_w"], result["total_rate_bps_hz"]
        )
        points = [result["breaking_points_m"]]
        separation = None
    else:
        verified = _verify_fleet(task.request, result)
        points = [u["breaking_points_m"] for u in result["uavs"]]
        separation = float(result["min_separation_m"])
    bound = result.get("upper_bound_bps_hz")
    return Outcome(
        status=OK,
        total_rate_bps_hz=float(result["total_rate_bps_hz"]),
        solve_time_s=float(result["solve_time_s"]),
        upper_bound_bps_hz=None if bound is None else float(bound),
        breaking_points_m=points[0],
        verified=verified,
        uav_breaking_points_m=points,
        group_rates_bps_hz=[float(x) for x in rates.mean(axis=0)],
        min_separation_m=None if separation is None or math.isinf(separation) else separation,
    )


def execute(task: Task) -> Outcome:
    """Run one task in the current process; every failure becomes a status, never an exception."""
    try:
        if task.kind == "fleet":
            return _run_fleet(task)
        return _run_online(task) if task.kind == "online" else _run_plan(task)
    except Infeasible as exc:
        return Outcome(status=INFEASIBLE, message=" ".join(str(exc).split()))
    except InvalidProblem as exc:
        return Outcome(status=INVALID, message=" ".join(str(exc).split()))
    except SolverFailed as exc:
        return Outcome(status=FAILED, message=" ".join(str(exc).split()))
    except Exception as exc:  # reported per instance in report.md, the sweep goes on
        return Outcome(status=ERROR, message=f"{type(exc).__name__}: {' '.join(str(exc).split())}")
