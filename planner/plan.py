"""Offline planning: :func:`plan` runs the requested method and builds a :class:`PlanResult`."""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from planner import _jit
from planner.alternation._socp import project_to_speed_limit
from planner.alternation.alternate import AsmOutcome, Rival, alternate, paper_initial_power
from planner.certificate.bounds import diagnose
from planner.certificate.certify import certified_bound
from planner.energy import flight_energy
from planner.errors import (
    AirspaceInfeasible,
    Infeasible,
    InvalidProblem,
    PlannerError,
)
from planner.evaluation import (
    ENERGY_RTOL,
    Evaluation,
    evaluate,
    straight_line,
    trajectory_gains,
)
from planner.kinematics.result import KinematicResult
from planner.kinematics.spline import samples_per_slot
from planner.lattice.grid import plan_lattice, search_box
from planner.lattice.search import lattice_search, tube_refine, tube_refine_many
from planner.model import FloatArray, rates_bps_hz
from planner.online.decision import greedy_path
from planner.problem import Problem, problem_from_request
from planner.research.altitude_plan import plan_altitude
from planner.research.budget import budget_start, check_budget

if TYPE_CHECKING:  # the airspace stack (shapely, scipy) loads with an airspace only (issue 22)
    from planner.airspace.zones import Airspace


def relative_gap(bound: float | None, total: float) -> float | None:
    """``(bound - total) / bound`` (at least 0; 0 for a bound <= 0), None without a bound."""
    if bound is None:
        return None
    if bound <= 0.0:
        return 0.0
    return max(0.0, (bound - total) / bound)


@dataclass(frozen=True)
class PlanResult:
    """The outcome of :func:`plan` (the result JSON of ``skycast plan``)."""

    method: str
    status: str  # "converged" | "iteration_limit"
    breaking_points_m: FloatArray  # (N+1, 2)
    power_w: FloatArray  # (N, G)
    rates_bps_hz: FloatArray  # (N, G)
    total_rate_bps_hz: float
    upper_bound_bps_hz: float | None
    slot_duration_s: float
    altitude_m: float
    group_names: tuple[str, ...]
    iterations: list[float]  # true total rate after each ASM iteration (entry 0: start point)
    solve_time_s: float  # the solve only: without kernel_load_s
    notes: list[str] = field(default_factory=list)
    #: The request's airspace (echoed) and the flown path's smallest distance to it (m).
    airspace: Airspace | None = None
    airspace_clearance_m: float | None = None
    # issue 12: propulsion of the reported trajectory (planner.energy)
    propulsion_power_w: FloatArray = field(default_factory=lambda: np.zeros(0), kw_only=True)
    propulsion_energy_j: float = field(default=0.0, kw_only=True)
    altitudes_m: FloatArray | None = field(default=None, kw_only=True)  # N+1, altitude range only
    #: Issue 21: velocities, the sampled trajectory and the path rates (kinematics only).
    kinematic: KinematicResult | None = field(default=None, kw_only=True)
    #: Issue 21, ``solver.rate_model: path`` without kinematics: the path-averaged rates.
    path_rates_bps_hz: FloatArray | None = field(default=None, kw_only=True)
    #: issue 22: seconds this call spent loading or compiling kernels (0.0 once a process
    #: has them, e.g. after :func:`planner.warm_up`); not part of ``solve_time_s``.
    kernel_load_s: float = field(default=0.0, kw_only=True)

    @property
    def optimality_gap(self) -> float | None:
        r"""The certified relative gap :math:`(\bar R - R) / \bar R`, ``None`` without a bound.

        :math:`\bar R` is ``upper_bound_bps_hz`` (a true upper bound of the
        continuous problem) and :math:`R` the plan's total rate; the optimum
        lies in :math:`[R, \bar R]`, so the plan is within this fraction of it.
        """
        return relative_gap(self.upper_bound_bps_hz, self.total_rate_bps_hz)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary (the result schema of the README)."""
        return {
            "status": self.status,
            "method": self.method,
            "breaking_points_m": self.breaking_points_m.tolist(),
            "power_w": self.power_w.tolist(),
            "rates_bps_hz": self.rates_bps_hz.tolist(),
            "total_rate_bps_hz": self.total_rate_bps_hz,
            "upper_bound_bps_hz": self.upper_bound_bps_hz,
            "optimality_gap": self.optimality_gap,
            "slot_duration_s": self.slot_duration_s,
            "altitude_m": self.altitude_m,
            "groups": list(self.group_names),
            "iterations": [
                {"iteration": k, "total_rate_bps_hz": v} for k, v in enumerate(self.iterations)
            ],
            "solve_time_s": self.solve_time_s,
            # only where this call paid it: a warm process's results are as before
            **({"kernel_load_s": self.kernel_load_s} if self.kernel_load_s > 0.0 else {}),
            "notes": list(self.notes),
            "airspace_clearance_m": self.airspace_clearance_m,
            "airspace": None if self.airspace is None else self.airspace.to_dict(),
            "propulsion_energy_j": self.propulsion_energy_j,
            "propulsion_power_w": self.propulsion_power_w.tolist(),
            **({} if self.altitudes_m is None else {"altitudes_m": self.altitudes_m.tolist()}),
            **({} if self.kinematic is None else self.kinematic.to_dict()),
            **(
                {}
                if self.path_rates_bps_hz is None
                else {
                    "path_rates_bps_hz": self.path_rates_bps_hz.tolist(),
                    "path_total_rate_bps_hz": float(self.path_rates_bps_hz.sum()),
                }
            ),
        }


@dataclass(frozen=True)
class _Clock:
    """The solve's clock (issue 22): kernel loading is not solving.

    Started after :func:`planner._jit.prepare` (and, for a plain ``global`` plan, after
    :func:`planner._jit.preload` of :data:`GLOBAL_KERNELS`); a kernel loaded (or compiled)
    during the solve is taken out of the solve time and counted in ``kernel_load_s``
    instead, as the set-up is."""

    started: float
    loaded_at_entry: float  # planner._jit.loading_seconds() before the set-up
    loaded_at_start: float  # and when the clock started

    @classmethod
    def start(cls, problem: Problem | None = None) -> _Clock:
        entry = _jit.loading_seconds()
        plain = problem is not None and _plain_global(problem)
        # timed by the same counter; nothing (not even numba's import) where the C
        # extension serves every kernel of a plain global plan
        _jit.prepare(GLOBAL_KERNELS if plain else None)
        if plain:
            _jit.preload(GLOBAL_KERNELS)
        return cls(time.perf_counter(), entry, _jit.loading_seconds())

    def split(self) -> tuple[float, float]:
        """``(solve_time_s, kernel_load_s)`` now."""
        elapsed = time.perf_counter() - self.started
        loaded = _jit.loading_seconds()
        return max(0.0, elapsed - (loaded - self.loaded_at_start)), loaded - self.loaded_at_entry


#: The kernels a plain ``global`` plan calls (no airspace, kinematics, energy budget,
#: altitude range or path rate model): loaded before its clock (:func:`planner._jit.preload`).
#: ``tests/planner/test_cold_start.py`` checks that such a plan loads nothing else.
GLOBAL_KERNELS = (
    "planner._slot_kernels.scorer_parts",
    "planner._slot_kernels.maximise_kernel",
    "planner._slot_kernels.polish_kernel",
    "planner.lattice._kernels.row_dilation",
    "planner.lattice._kernels.worst_sq_distance",
    "planner.lattice._kernels.tube_round_many",
    "planner.alternation._worst_users._candidates_loop",
    "planner.certificate._kernels.gain_bounds",
    "planner.certificate._kernels.shared_step",
    "planner.certificate._kernels.chain_forward",
    "planner.certificate._kernels.chain_backward",
)


def _plain_global(problem: Problem) -> bool:
    return (
        problem.method == "global"
        and problem.airspace is None
        and problem.kinematics is None
        and problem.energy_budget_j is None
        and problem.altitude_range is None
        and problem.rate_model == "breaking_points"
    )


def _airspace_path(problem: Problem, checked: dict[bytes, bool] | None = None) -> FloatArray | None:
    """Airspace only: the allowed path with the fewest slots, flown with a breaking point at
    each bend and the spare slots spread over the longest moves (None if it needs > N).

    ``checked`` (see :func:`_airspace_ok`) records the path's check."""
    from planner.airspace.zones import resample_path

    assert problem.airspace is not None
    polyline = _fewest_slot_polyline(
        problem.airspace,
        problem.max_step_m,
        np.ascontiguousarray(problem.start_m, dtype=np.float64).tobytes(),
        np.ascontiguousarray(problem.end_m, dtype=np.float64).tobytes(),
    )
    if polyline is None:
        return None
    q = resample_path(polyline, problem.slots, problem.max_step_m)
    return q if q is not None and _airspace_ok(problem, q, checked) else None


@functools.lru_cache(maxsize=64)
def _fewest_slot_polyline(
    airspace: Airspace, step_m: float, start: bytes, end: bytes
) -> FloatArray | None:
    """The fewest-slot allowed polyline between two points (their exact floats), remembered
    per airspace and step: plans in one operating area between the same points (a depot)
    do not search the visibility graph again.  Read-only (it is shared)."""
    from planner.airspace.zones import geometry

    geom = geometry(airspace, step_m)
    _, polyline = geom.shortest_path(np.frombuffer(start), np.frombuffer(end), step_m)
    if polyline is not None:
        polyline.setflags(write=False)
    return polyline


def _airspace_ok(
    problem: Problem, q: FloatArray | None, checked: dict[bytes, bool] | None = None
) -> bool:
    """True without airspace; with it, every point and segment of ``q`` is allowed.

    ``checked`` maps the bytes of paths (``(N+1, 2)`` float64) already checked in
    this plan to their answer: the same path is not tested twice (the answer is
    a function of the path's floats alone)."""
    if q is None or problem.airspace is None:
        return q is not None
    from planner.airspace.zones import geometry

    if checked is None:
        return geometry(problem.airspace, problem.max_step_m).path_allowed(q)
    key = np.ascontiguousarray(q, dtype=np.float64).tobytes()
    if key not in checked:
        checked[key] = geometry(problem.airspace, problem.max_step_m).path_allowed(q)
    return checked[key]


def _start_path(problem: Problem) -> FloatArray | None:
    """The straight line, or with an airspace the fewest-slot allowed path (if one fits)."""
    if problem.airspace is None:
        return straight_line(problem)
    line = straight_line(problem)
    return line if _airspace_ok(problem, line) else _airspace_path(problem)


def _feasible_start(problem: Problem, notes: list[str]) -> Evaluation:
    """The straight line at constant speed, or the lattice path when that misses a minimum rate."""
    if problem.airspace is not None:
        return _feasible_start_airspace(problem, notes)
    line = evaluate(problem, straight_line(problem))
    if line.feasible:
        notes.append("started from the straight line flown at constant speed")
        return line
    path = lattice_search(problem)
    if path is None or not (start := evaluate(problem, path)).feasible:
        raise diagnose(problem)
    notes.append("the straight line misses a minimum rate: started from the lattice search path")
    return start


def _feasible_start_airspace(problem: Problem, notes: list[str]) -> Evaluation:
    """:func:`_feasible_start` with an airspace: the shortest allowed path, else the lattice."""
    path = _start_path(problem)
    if path is not None and (start := evaluate(problem, path)).feasible:
        notes.append("started from the allowed path with the fewest slots, at constant speed")
        return start
    path = lattice_search(problem)
    if path is None or not (start := evaluate(problem, path)).feasible:
        raise _airspace_diagnosis(problem)
    notes.append("the shortest allowed path misses a minimum rate: started from the lattice path")
    return start


def _airspace_diagnosis(problem: Problem) -> PlannerError:
    """Infeasible with an airspace: the path cannot fit (slots), or the QoS diagnosis."""
    from planner.airspace.zones import geometry

    assert problem.airspace is not None
    geom = geometry(problem.airspace, problem.max_step_m)
    slots, _ = geom.shortest_path(problem.start_m, problem.end_m, problem.max_step_m)
    if slots > problem.slots and lattice_search(problem) is None:
        length, _ = geom.shortest_path(problem.start_m, problem.end_m)
        return AirspaceInfeasible(
            slots=[],
            max_common_min_rate_bps_hz=0.0,
            shortest_path_m=length,
            max_path_m=problem.slots * problem.max_step_m,
            detail=(
                f"flown in straight moves of at most S_max that stay out of the zones it "
                f"needs {slots:.0f} slots, the horizon has {problem.slots}"
            ),
        )
    return diagnose(problem)


#: The refinement of ``global`` stops when an iteration gains less than this fraction
#: (short horizons: iterations are cheap, so it goes on to the last digits).
REFINE_MIN_GAIN_REL = 1e-5
REFINE_MIN_GAIN_REL_SHORT = 1e-9
#: Relative distance under N * S_max below which start and end force the straight line.
FORCED_RTOL = 1e-6
#: How far (lattice cells) a move of the lattice DP may overshoot before projection.
RELAX_CELLS = 0.5
#: Tube refinement rounds; long horizons get fewer (the cone steps do the fine work there).
TUBE_ROUNDS = 10
TUBE_ROUNDS_LONG = 4
TUBE_TRIAL_ROUNDS = 4
TUBE_SHRINK = 2.5
#: Largest horizon for which the asm alternation from the straight line is one more
#: start (its cone programmes have every user of every slot, no trust region).
ASM_START_MAX_SLOTS = 30
#: With an airspace: whether the greedy path seeds the search and whether the asm
#: alternation from the fewest-slot allowed path is one more start.  Off: on the
#: airspace benchmark (bench/bench_airspace.py, 8 seeds) neither changed any result,
#: and together they cost about a quarter of the solve time.
AIRSPACE_GREEDY_SEED = False
AIRSPACE_ASM_START = False
#: Largest horizon for which the greedy path seeds the global search (it costs
#: one branch and bound per slot).
GREEDY_SEED_MAX_SLOTS = 200


def _refine_trust_radius_m(problem: Problem) -> float:
    """Trust radius of the ``asm`` refinement that follows the search.

    The search leaves the path within a lattice cell of its local optimum, so
    the refinement need not move further than a cell, four slots' moves, or
    2 % of the area; the smaller the radius, the fewer users can become a
    group's worst and the smaller each cone programme.
    """
    box = search_box(problem)
    spacing = plan_lattice(problem, box).spacing_m
    radius = min(
        spacing, 4.0 * problem.max_step_m, 0.02 * float(np.hypot(box[2] - box[0], box[3] - box[1]))
    )
    # A box of no size (start, end and every user at one point): the search left the path
    # where it is best, but a zero radius would divide the cone programme's scale by zero.
    return radius if radius > 0.0 else problem.max_step_m


def _global_start(problem: Problem, notes: list[str]) -> Evaluation:
    """Best of the tube-refined seeds: two lattice DP paths and the greedy path.

    The strict lattice (moves within the limit) and the relaxed one (moves may
    overshoot by ``RELAX_CELLS``, then projected) often land in different
    basins, and the greedy path in a third; which basin is best shows only
    after refinement: every seed gets the coarse rounds, the best the fine ones.
    """
    spacing = plan_lattice(problem, search_box(problem)).spacing_m
    memo: dict[bytes, FloatArray] = {}  # the two searches value the same grid
    relaxed = lattice_search(problem, relax_cells=RELAX_CELLS, memo=memo)
    seeds = {
        "lattice dynamic programme": lattice_search(problem, memo=memo),
        "relaxed lattice dynamic programme": None
        if relaxed is None
        else project_to_speed_limit(relaxed, problem.max_step_m),
    }
    short = problem.slots <= GREEDY_SEED_MAX_SLOTS
    if short and (problem.airspace is None or AIRSPACE_GREEDY_SEED):
        seeds["greedy path"] = greedy_path(problem)
    checked: dict[bytes, bool] = {}
    if problem.airspace is not None:
        seeds["fewest-slot allowed path"] = _airspace_path(problem, checked)
    rounds = TUBE_ROUNDS if short else TUBE_ROUNDS_LONG
    trial = TUBE_TRIAL_ROUNDS
    patch = 4.0 * spacing
    best: Evaluation | None = None
    best_name = ""
    usable = {
        name: path
        for name, path in seeds.items()
        if path is not None
        and evaluate(problem, path).feasible
        and _airspace_ok(problem, path, checked)
    }
    if usable and problem.airspace is None:  # the same rounds, the seeds in one batch
        refined_paths = list(
            tube_refine_many(problem, np.stack(list(usable.values())), patch, trial)
        )
    else:
        refined_paths = _refine_distinct(problem, list(usable.values()), patch, trial)
    for name, path in zip(usable, refined_paths, strict=True):
        refined = evaluate(problem, path)
        if best is None or refined.total_rate_bps_hz > best.total_rate_bps_hz:
            best, best_name = refined, name
    if best is not None and rounds > trial:
        fine = patch / TUBE_SHRINK**trial
        best = evaluate(
            problem, tube_refine(problem, best.breaking_points_m, fine, rounds=rounds - trial)
        )
    if best is None:
        raise diagnose(problem) if problem.airspace is None else _airspace_diagnosis(problem)
    notes.append(
        f"seeds: {', '.join(seeds)}; best after tube refinement: {best_name}; then asm iterations"
    )
    return best


def _refine_distinct(
    problem: Problem, paths: list[FloatArray], patch_m: float, rounds: int
) -> list[FloatArray]:
    """``[tube_refine(problem, q, patch_m, rounds=rounds) for q in paths]``, each distinct
    path refined once (the refinement is a function of the path's floats: a seed equal to
    an earlier one gets that one's result; it cannot win, the earlier one is kept on ties)."""
    done: dict[bytes, FloatArray] = {}
    out = []
    for q in paths:
        key = np.ascontiguousarray(q, dtype=np.float64).tobytes()
        if key not in done:
            done[key] = tube_refine(problem, q, patch_m, rounds=rounds)
        out.append(done[key])
    return out


def plan(problem: Problem) -> PlanResult:
    """Solve ``problem`` with ``problem.method`` (``global``, ``asm`` or ``paper``).

    Raises
    ------
    Infeasible
        when no trajectory meets every minimum rate (with the diagnosis).
    SolverFailed
        when a convex sub-problem cannot be solved.
    """
    started = _Clock.start(problem)  # before the clock: numba's set-up, global's kernels
    notes: list[str] = []
    bound: float | None = None
    if problem.energy_budget_j is not None and problem.kinematics is not None:  # 12 + 21
        return _plan_kinematic_budget(problem, notes, started)
    if problem.energy_budget_j is not None:  # issue 12: planner.research.budget
        outcome, bound = _plan_with_budget(problem, notes)
        return _result(problem, outcome, bound, notes, started)
    if problem.altitude_range is not None:  # issue 12: planner.research.altitude_plan
        outcome, altitudes, bound = plan_altitude(problem, notes)
        return _result(problem, outcome, bound, notes, started, altitudes)
    gap = float(np.linalg.norm(problem.end_m - problem.start_m))
    if gap >= problem.slots * problem.max_step_m * (1.0 - FORCED_RTOL):
        # Start and end are N * S_max apart: the straight line at full speed is the only path.
        line = evaluate(problem, straight_line(problem))
        if problem.airspace is not None and not _airspace_ok(problem, line.breaking_points_m):
            from planner.airspace.zones import geometry

            length, _ = geometry(problem.airspace).shortest_path(problem.start_m, problem.end_m)
            raise AirspaceInfeasible(
                slots=[],
                max_common_min_rate_bps_hz=0.0,
                shortest_path_m=length,
                max_path_m=problem.slots * problem.max_step_m,
            )
        if not line.feasible:
            raise diagnose(problem)
        notes.append("start and end are N * S_max apart: the straight line is the only trajectory")
        outcome = AsmOutcome(evaluation=line, history=[line.total_rate_bps_hz], converged=True)
        if problem.method == "global":
            bound = line.total_rate_bps_hz
    elif problem.method == "global":
        start = _global_start(problem, notes)
        trust = _refine_trust_radius_m(problem)
        outcome = alternate(
            problem,
            start.breaking_points_m,
            start.power_w,
            "asm",
            problem.max_iterations,
            trust_radius_m=trust,
            min_gain_rel=REFINE_MIN_GAIN_REL_SHORT
            if problem.slots <= GREEDY_SEED_MAX_SLOTS
            else REFINE_MIN_GAIN_REL,
            evaluated=start,
        )
        if problem.slots <= ASM_START_MAX_SLOTS and (
            problem.airspace is None or AIRSPACE_ASM_START
        ):
            # One more start: the asm alternation from the straight line (with an airspace:
            # the fewest-slot allowed path); keep the better.
            path = _start_path(problem)
            line = evaluate(problem, straight_line(problem) if path is None else path)
            if path is not None and line.feasible:
                local = alternate(
                    problem,
                    line.breaking_points_m,
                    line.power_w,
                    "asm",
                    problem.max_iterations,
                    min_gain_rel=REFINE_MIN_GAIN_REL_SHORT,
                    rival=Rival(
                        outcome.evaluation.total_rate_bps_hz,
                        outcome.evaluation.breaking_points_m,
                        trust,
                    ),
                    evaluated=line,
                )
                if local.evaluation.total_rate_bps_hz > outcome.evaluation.total_rate_bps_hz:
                    notes.append("the asm alternation from the straight line ended higher: kept")
                    outcome = local
        bound = certified_bound(problem, outcome.evaluation.total_rate_bps_hz)
    else:
        start = _feasible_start(problem, notes)
        power = start.power_w
        if problem.method == "paper":
            power = paper_initial_power(problem, start.breaking_points_m)
            notes.append(
                "paper start powers: every minimum rate plus half the largest common surplus"
            )
        outcome = alternate(
            problem, start.breaking_points_m, power, problem.method, problem.max_iterations
        )
    return _result(problem, outcome, bound, notes, started)


def _result(
    problem: Problem,
    outcome: AsmOutcome,
    bound: float | None,
    notes: list[str],
    started: _Clock,
    altitudes_m: FloatArray | None = None,
) -> PlanResult:
    if problem.kinematics is not None:  # issue 21: the kinematically feasible trajectory
        return _kinematic_result(problem, outcome, bound, notes, started)
    path_rates = None
    if problem.rate_model == "path":  # issue 21: rates averaged along the chords
        outcome, path_rates = _path_outcome(problem, outcome, notes)
        bound = None
    final = outcome.evaluation
    clearance = None
    if problem.airspace is not None:
        if not _airspace_ok(problem, final.breaking_points_m):
            raise PlannerError("internal: the planned path leaves the allowed airspace")
        from planner.airspace.zones import path_clearance_m

        clearance = path_clearance_m(problem.airspace, final.breaking_points_m)
    flight = flight_energy(
        problem.propulsion, final.breaking_points_m, problem.slot_duration_s, altitudes_m
    )
    solve_time_s, kernel_load_s = started.split()
    return PlanResult(
        method=problem.method,
        status="converged" if outcome.converged else "iteration_limit",
        breaking_points_m=final.breaking_points_m,
        power_w=final.power_w,
        rates_bps_hz=final.rates_bps_hz,
        total_rate_bps_hz=final.total_rate_bps_hz,
        upper_bound_bps_hz=bound,
        slot_duration_s=problem.slot_duration_s,
        altitude_m=problem.altitude_m if altitudes_m is None else float(altitudes_m[0]),
        group_names=problem.group_names,
        iterations=outcome.history,
        solve_time_s=solve_time_s,
        notes=notes,
        airspace=problem.airspace,
        airspace_clearance_m=clearance,
        propulsion_power_w=flight.power_w,
        propulsion_energy_j=flight.energy_j,
        altitudes_m=altitudes_m,
        path_rates_bps_hz=path_rates,
        kernel_load_s=kernel_load_s,
    )


def _kinematic_result(
    problem: Problem,
    outcome: AsmOutcome,
    bound: float | None,
    notes: list[str],
    started: _Clock,
    energy_cap_j: float | None = None,
) -> PlanResult:
    """Issue 21: the plan's breaking points made kinematically feasible
    (:func:`planner.kinematics.plan.kinematic_plan`), with the result's new fields.

    ``rate_model: path``: then the path-averaged total maximised over the breaking points
    (:func:`planner.path_model.kinematic_path_search`), every candidate refitted and
    checked, keeping ``energy_cap_j`` (the budget, which ``problem`` does not carry here)."""
    from planner.kinematic_plan import describe, kinematic_plan  # kinematics only (clarabel)
    from planner.path_model import kinematic_path_search

    kin = kinematic_plan(problem, outcome.evaluation, notes)
    final = kin.evaluation
    result = kin.result
    if problem.rate_model == "path":  # issue 21: the path-averaged total, on the curve
        found = kinematic_path_search(problem, kin.spline, energy_cap_j, final.power_w)
        final = _with_power(problem, found.spline.q, found.power_w)
        kin = describe(problem, final, found.spline)
        result = replace(kin.result, path_rates_bps_hz=found.path_rates_bps_hz)
        bound = None
        notes.append(
            "rate_model path: path-averaged total along the cubic pieces "
            f"{found.start_total_bps_hz:.6g} (the breaking-point plan's trajectory, per slot "
            "the better of its powers and the path powers) -> "
            f"{float(found.path_rates_bps_hz.sum()):.6g} bit/s/Hz by a gradient and pattern "
            f"search over the breaking points ({found.fits} refits of the whole horizon, "
            f"{found.accepted} moves kept); no certified bound"
        )
    solve_time_s, kernel_load_s = started.split()
    return PlanResult(
        method=problem.method,
        status="converged" if outcome.converged else "iteration_limit",
        breaking_points_m=final.breaking_points_m,
        power_w=final.power_w,
        rates_bps_hz=final.rates_bps_hz,
        total_rate_bps_hz=final.total_rate_bps_hz,
        upper_bound_bps_hz=bound,
        slot_duration_s=problem.slot_duration_s,
        altitude_m=problem.altitude_m,
        group_names=problem.group_names,
        iterations=outcome.history,
        solve_time_s=solve_time_s,
        notes=notes,
        airspace=problem.airspace,
        airspace_clearance_m=kin.airspace_clearance_m,
        propulsion_power_w=kin.propulsion_power_w,
        propulsion_energy_j=float(kin.propulsion_power_w.sum() * problem.slot_duration_s),
        kinematic=result,
        kernel_load_s=kernel_load_s,
    )


def _with_power(problem: Problem, q: FloatArray, power: FloatArray) -> Evaluation:
    """``q`` with the given powers: the breaking-point rates (the path model's minimums hold
    for the path averages, not necessarily at the breaking points)."""
    rates = rates_bps_hz(trajectory_gains(problem, q), power)
    return Evaluation(q, power, rates, True, float(rates.sum()))


def _path_outcome(
    problem: Problem, outcome: AsmOutcome, notes: list[str]
) -> tuple[AsmOutcome, FloatArray]:
    """Issue 21, ``rate_model: path`` without kinematics: the pattern search on the
    path-averaged totals along the chords (:mod:`planner.path_model`) from the plan."""
    from planner.path_model import chord_samples, path_search, slot_path

    start = outcome.evaluation.breaking_points_m
    m = samples_per_slot(problem.slot_duration_s)
    _, before = slot_path(problem, start, chord_samples(start, m))
    q = path_search(problem, start)
    power, path_rates = slot_path(problem, q, chord_samples(q, m))
    notes.append(
        f"rate_model path: path-averaged total {float(before.sum()):.6g} -> "
        f"{float(path_rates.sum()):.6g} bit/s/Hz by a pattern search along the chords; "
        "no certified bound"
    )
    final = _with_power(problem, q, power)
    return AsmOutcome(final, [*outcome.history], outcome.converged), path_rates


def _plan_with_budget(problem: Problem, notes: list[str]) -> tuple[AsmOutcome, float | None]:
    """Issue 12: ``global`` and ``asm`` under ``uav.energy_budget_j``.

    The budget's planner is :mod:`planner.research.budget`.
    """
    least = check_budget(problem)
    budget = problem.energy_budget_j
    assert budget is not None
    notes.append(f"energy budget {budget:.6g} J; the least energy of any plan is {least:.6g} J")
    relaxed = replace(problem, energy_budget_j=None)
    candidates: list[Evaluation] = []
    bound: float | None = None
    if problem.airspace is not None:
        # The Lagrangian search does not know the airspace yet: only a budget the plan
        # without it keeps is supported together with an airspace.
        plain = plan(relaxed)
        if plain.propulsion_energy_j > budget:
            raise InvalidProblem(
                "uav.energy_budget_j",
                "a binding budget is not supported together with an airspace (yet): the plan "
                f"without the budget uses {plain.propulsion_energy_j:.6g} J",
            )
        notes.append("the plan without the budget keeps it")
        notes.extend(plain.notes)
        evaluation = evaluate(problem, plain.breaking_points_m, plain.power_w)
        return AsmOutcome(
            evaluation, list(plain.iterations), plain.status == "converged"
        ), plain.upper_bound_bps_hz
    if problem.method == "global":
        plain = plan(relaxed)
        bound = plain.upper_bound_bps_hz
        if plain.propulsion_energy_j <= budget:
            notes.append("the plan without the budget keeps it")
            notes.extend(plain.notes)
            evaluation = evaluate(problem, plain.breaking_points_m, plain.power_w)
            return AsmOutcome(
                evaluation, list(plain.iterations), plain.status == "converged"
            ), bound
        notes.append(
            f"the plan without the budget uses {plain.propulsion_energy_j:.6g} J: "
            "Lagrangian lattice search"
        )
        scale = plain.total_rate_bps_hz
        trust = _refine_trust_radius_m(problem)
    else:
        line = evaluate(relaxed, straight_line(relaxed))
        scale = line.total_rate_bps_hz if line.feasible else float(problem.slots)
        trust = None

    start = budget_start(problem, candidates, notes, lambda: scale)
    outcome = alternate(
        problem,
        start.breaking_points_m,
        start.power_w,
        "asm",
        problem.max_iterations,
        trust_radius_m=trust,
        min_gain_rel=REFINE_MIN_GAIN_REL_SHORT if trust is not None else 0.0,
    )
    notes.append("then asm iterations that keep the budget")
    return outcome, bound


#: Issue 12 + 21: re-plans with a tighter chord budget while the kinematic trajectory is over
#: the budget and its energy still falls, at most this many in all.
KINEMATIC_BUDGET_ROUNDS = 3


def _plan_kinematic_budget(problem: Problem, notes: list[str], started: _Clock) -> PlanResult:
    r"""Issue 12 + 21: ``uav.energy_budget_j`` with kinematics.

    The budget's planner (:func:`_plan_with_budget`) works on the straight constant-speed
    chords; the kinematic fit (:func:`_kinematic_result`) then moves the breaking points
    and the speed varies within each slot (from rest, to rest).  The budget is kept by the
    energy integrated along the kinematic trajectory's samples (the result's
    ``propulsion_energy_j``).  While that is over the budget and still falling, the chord
    budget is scaled by budget / path energy and the plan made again.  A budget that the
    trajectory still breaks is refused (2 / 422 naming ``uav.energy_budget_j``): the chord
    energy is a poor proxy of the path energy (the speed profile's slow start and stop
    dominate it, which the chord budget does not move), and an energy term in the
    kinematic fit itself is not built.
    """
    budget = problem.energy_budget_j
    assert budget is not None
    along = replace(problem, energy_budget_j=None)  # the fit keeps rates, not the chords' J
    chord_budget = budget
    used = math.inf
    for _ in range(KINEMATIC_BUDGET_ROUNDS):
        round_notes = list(notes)
        # The chords are planned on the paper's objective: rate_model path is the search
        # on the curve (_kinematic_result), not the chord search of _path_outcome.
        chord = replace(
            problem,
            kinematics=None,
            energy_budget_j=chord_budget,
            rate_model="breaking_points",
        )
        try:
            outcome, bound = _plan_with_budget(chord, round_notes)
        except Infeasible:
            if chord_budget == budget:
                raise
            break  # the tightened chord budget is below any plan's
        result = _kinematic_result(along, outcome, bound, round_notes, started, budget)
        if result.propulsion_energy_j <= budget * (1.0 + ENERGY_RTOL):
            round_notes.append(
                f"energy along the kinematic trajectory {result.propulsion_energy_j:.6g} J "
                f"keeps the budget (chords planned to {chord_budget:.6g} J)"
            )
            notes[:] = round_notes
            return result
        if result.propulsion_energy_j >= used:
            break  # a tighter chord budget no longer lowers the path's energy
        used = result.propulsion_energy_j
        chord_budget *= budget / used * (1.0 - 1e-6)
    raise InvalidProblem(
        "uav.energy_budget_j",
        f"is {budget:.6g} J; the kinematic trajectory near the best plan uses {used:.6g} J: "
        "a budget binding along the kinematic trajectory is not supported (yet); the "
        "budget is planned on the chords and checked along the trajectory",
    )


def plan_request(request: Mapping[str, Any]) -> dict[str, Any]:
    """Validate a request, plan it, and return the result dictionary."""
    return plan(problem_from_request(request)).to_dict()


__all__ = ["PlanResult", "plan", "plan_request"]
