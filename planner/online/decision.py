r"""Online mode (Section IV-B): decide ``q[n]`` and ``p[n]`` slot by slot.

At slot ``n = 1..N-1`` the UAV is at ``q[n-1]`` and learns the users'
current positions (groups may change size or be empty).  Policies:

``greedy`` (the paper's)
    solve eq. ``optimizationproblemmainMULUUL``: maximise the slot's sum rate
    over :math:`\lVert q - q[n-1] \rVert \le S_{\max}` and the reachability
    constraint :math:`\lVert q - q[N] \rVert \le S_{\max}(N - n)` (eq.
    ``qmobile``).  With the exact power the slot value is a function of ``q``
    alone; it is maximised globally by branch and bound (:mod:`planner.certificate.bnb`)
    and polished by a zoom search.
``receding`` (beyond the paper)
    plan the whole remaining horizon as if the users stayed where they are
    now (lattice DP and tube refinement), and fly its first step.

At slot ``N`` the breaking point is the fixed end point and only the power
is allocated (eq. ``optmiationproblempowermain12``).  Without the
reachability constraint (the paper's ablation, figure ``Fig9``) the UAV may
be too far from the end point at slot ``N``; it then flies as close as it
can and the decision says by how much the end point was missed.

Every decision is a pure function of the configuration, the slot, the
previous breaking point and the current users, so a session can be resumed
from stored history by any process.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from planner.energy import slot_energy_j
from planner.errors import Infeasible, InvalidProblem, KinematicsInfeasible, SlotInfeasibility
from planner.kinematics.limits import Boundary
from planner.kinematics.path import SlotSamples, path_propulsion_power_w
from planner.kinematics.spline import Samples, Spline, samples_per_slot
from planner.model import FloatArray, normalised_gains, rates_bps_hz
from planner.online.config import OnlineConfig
from planner.online.receding import lattice_receding_plan, receding_plan_free
from planner.online.slot_search import FINE_POLISH_TICKS, SlotRegion, maximise_one, polish_one
from planner.power import (
    groups_short_of_power,
    max_common_rate,
    min_total_power,
    point_power,
    slot_scorer,
    slot_scorer_columns,
)
from planner.problem import Problem, pack_users


@dataclass(frozen=True)
class SlotDecision:
    """What the UAV does in slot ``slot``: fly to ``breaking_point_m``, transmit ``power_w``."""

    slot: int
    breaking_point_m: FloatArray  # (2,)
    power_w: FloatArray  # (G,)
    rates_bps_hz: FloatArray  # (G,)
    end_miss_m: float = 0.0  # at slot N: distance left to the end point (0 when reached)
    #: With an airspace: the smallest distance (m) of this slot's segment to a zone or the
    #: boundary; None without one.
    airspace_clearance_m: float | None = None
    # issue 12: propulsion of this slot's flight from the previous breaking point
    propulsion_power_w: float = 0.0
    propulsion_energy_j: float = 0.0
    #: Issue 21 (kinematics only): p'(n tau) and the slot's samples, (n-1) tau .. n tau.
    velocity_mps: FloatArray | None = None
    trajectory: Samples | None = None

    @property
    def acceleration_mps2(self) -> FloatArray | None:
        """p''(n tau) (kinematics only): the last sample of the slot's acceleration."""
        return None if self.trajectory is None else self.trajectory.acceleration_mps2[-1]

    @property
    def total_rate_bps_hz(self) -> float:
        return float(self.rates_bps_hz.sum())


def _slot_users(config: OnlineConfig, users: Sequence[FloatArray]) -> tuple[FloatArray, np.ndarray]:
    if len(users) != len(config.group_names):
        raise InvalidProblem(
            "groups", f"expected {len(config.group_names)} groups, got {len(users)}"
        )
    arrays = [np.asarray(u, dtype=np.float64).reshape(-1, 2) for u in users]
    packed, present = pack_users([arrays])
    if not np.isfinite(packed).all():  # one test; the first bad user is named below
        for g, arr in enumerate(arrays):
            if not np.all(np.isfinite(arr)):
                u = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
                raise InvalidProblem(f"groups[{g}].users[{u}].position_m", "must be finite")
    return packed[0], present[0]


def decide(
    config: OnlineConfig,
    slot: int,
    previous_m: FloatArray,
    users: Sequence[FloatArray],
    previous_velocity_mps: FloatArray | None = None,
    previous_accel_mps2: FloatArray | None = None,
) -> SlotDecision:
    """The decision for ``slot`` (1..N) from ``q[slot-1] = previous_m`` and the current users.

    ``users[g]`` is an ``(U_g, 2)`` array of group g's positions (may be empty).
    Raises :class:`~planner.errors.Infeasible` when no position the UAV may
    fly to serves every group's minimum rate.

    Issue 21: with kinematics the previous decided state also holds the velocity
    ``previous_velocity_mps`` (default: the start velocity at slot 1) and, with a jerk
    limit, the acceleration ``previous_accel_mps2`` (default 0 at slot 1); the decision
    is a pure function of them too (:func:`_kinematic_decision`).
    """
    if config.kinematics is not None:
        return _kinematic_decision(
            config, slot, previous_m, users, previous_velocity_mps, previous_accel_mps2
        )
    n, total = slot, config.slots
    if not 1 <= n <= total:
        raise InvalidProblem("slot", f"must be between 1 and {total}, got {n}")
    users_m, present = _slot_users(config, users)
    previous_m = np.asarray(previous_m, dtype=np.float64)
    step = config.max_step_m
    if n == total and config.airspace is not None:
        point, miss = _airspace_last_point(config, previous_m)
    elif n == total:
        gap = float(np.linalg.norm(config.end_m - previous_m))
        if gap <= step * (1 + 1e-9):
            point, miss = config.end_m.copy(), 0.0
        else:
            point = previous_m + (config.end_m - previous_m) * (step / gap) * (1 - 1e-12)
            miss = float(np.linalg.norm(config.end_m - point))
    elif config.policy == "greedy":
        point, miss = _greedy_point(config, n, previous_m, users_m, present), 0.0
    else:
        point, miss = _receding_point(config, n, previous_m, users_m, present), 0.0
    gains = normalised_gains(
        point, users_m, present, config.altitude_m, config.gamma0, config.channel_model
    )
    power_w, feasible = point_power(gains, config.min_rate_bps_hz, config.max_power_w)
    if not feasible:
        raise _slot_infeasible(config, n, gains)
    clearance = None
    if config.airspace is not None:  # the airspace stack loads lazily (issue 22)
        from planner.airspace.zones import path_clearance_m

        clearance = path_clearance_m(config.airspace, np.stack([previous_m, point]))
    energy = slot_energy_j(config.propulsion, previous_m, point, config.slot_duration_s)
    return SlotDecision(
        slot=n,
        breaking_point_m=point,
        power_w=power_w,
        rates_bps_hz=rates_bps_hz(gains, power_w),
        end_miss_m=miss,
        airspace_clearance_m=clearance,
        propulsion_power_w=energy / config.slot_duration_s,
        propulsion_energy_j=energy,
    )


#: Weight of the rest of the horizon (towards the straight line to the end) against the
#: decided point in the online kinematic fit.
TAIL_WEIGHT = 1e-3
#: The online fit plans slot j of its tail with the limits (1 - TAIL_MARGIN (j - n) / N),
#: slot n the decided one: a slot's limits loosen as it comes closer, so the rest of the
#: previous decision's trajectory lies strictly inside the next decision's programme
#: (recursive feasibility with room for the solver), at most 1 % conservative.
TAIL_MARGIN = 1e-2


def _kinematic_decision(
    config: OnlineConfig,
    slot: int,
    previous_m: FloatArray,
    users: Sequence[FloatArray],
    previous_velocity_mps: FloatArray | None,
    previous_accel_mps2: FloatArray | None,
) -> SlotDecision:
    """Issue 21: today's decision, then the kinematically feasible point nearest to it.

    The fit runs over the whole remaining horizon, from the previous decided state
    (q, v and, with J, a) to the end state: the decided slot is the first piece of a
    trajectory that reaches the end on time under V, A and J (stopping included when
    the end velocity is zero), so the next decision always has a feasible answer
    (the rest of this one's).
    """
    previous_m = np.asarray(previous_m, dtype=np.float64)
    velocity, accel = previous_state(config, slot, previous_velocity_mps, previous_accel_mps2)
    plain = decide(replace(config, kinematics=None), slot, previous_m, users)
    point = plain.breaking_point_m
    return kinematic_plan(config, slot, previous_m, users, velocity, accel, point)[0]


def previous_state(
    config: OnlineConfig,
    slot: int,
    previous_velocity_mps: FloatArray | None,
    previous_accel_mps2: FloatArray | None,
) -> tuple[FloatArray, FloatArray | None]:
    """The previous decided state's velocity and (with J) acceleration, the start's at slot 1."""
    kin = config.kinematics
    assert kin is not None
    if previous_velocity_mps is None:
        if slot != 1:
            raise InvalidProblem("previous_velocity_mps", "is required after slot 1")
        previous_velocity_mps = kin.start_velocity_mps
    velocity = np.asarray(previous_velocity_mps, dtype=np.float64)
    accel = None
    if kin.max_jerk_mps3 is not None:
        accel = np.zeros(2) if previous_accel_mps2 is None else np.asarray(previous_accel_mps2)
    return velocity, accel


def kinematic_plan(
    config: OnlineConfig,
    slot: int,
    previous_m: FloatArray,
    users: Sequence[FloatArray],
    velocity: FloatArray,
    accel: FloatArray | None,
    point_m: FloatArray,
) -> tuple[SlotDecision, Spline]:
    """Issue 21's kinematic decision towards a given velocity-limited point ``point_m`` (today's
    decision in :func:`_kinematic_decision`; a fleet's separated point in
    :func:`planner.fleet.online.decide_fleet`) from the previous decided state (q, v, a), and
    the fitted trajectory of the whole remaining horizon (its first piece the decided slot's;
    the rest what the next decisions can still fly)."""
    from planner.kinematics.fit import fit  # scipy.sparse and clarabel: kinematics only

    kin = config.kinematics
    assert kin is not None
    n, total = slot, config.slots
    previous_m = np.asarray(previous_m, dtype=np.float64)
    users_m, present = _slot_users(config, users)
    remaining = total - n + 1
    t = np.linspace(0.0, 1.0, remaining)[:, None]
    target = np.vstack([previous_m, point_m + t * (config.end_m - point_m)])
    weights = np.full(remaining + 1, TAIL_WEIGHT)
    weights[1] = 1.0
    boundary = Boundary(previous_m, velocity, accel, config.end_m, kin.end_velocity_mps, True)
    shrink = 1.0 - TAIL_MARGIN * np.arange(remaining) / total
    m = samples_per_slot(config.slot_duration_s)
    known: float | None = None  # the decided piece's clearance, when the fit checked it
    if config.airspace is not None:
        fitted = _airspace_fit(config, target, weights, boundary, shrink, m)
        spline, known = (None, None) if fitted is None else fitted
    else:
        spline = fit(target, weights, config.kinematic_limits(), boundary, shrink)
    if spline is None:
        raise KinematicsInfeasible(
            "slot",
            f"{n}: the end state cannot be reached from the previous decided state "
            f"(q {previous_m.tolist()}, v {velocity.tolist()}) under the kinematic limits",
        )
    point = spline.q[1]
    gains = normalised_gains(
        point, users_m, present, config.altitude_m, config.gamma0, config.channel_model
    )
    power_w, feasible = point_power(gains, config.min_rate_bps_hz, config.max_power_w)
    if not feasible:
        raise _slot_infeasible(config, n, gains)
    piece = Spline(spline.q[:2], spline.v[:2], spline.tau)
    segment = piece.sample_slot(1, m)
    clearance = known
    if config.airspace is not None and known is None:
        clearance = _piece_clearance(config, n, segment)
    power = float(
        path_propulsion_power_w(
            SlotSamples(segment.position_m[None], segment.velocity_mps[None]), config.propulsion
        )[0]
    )
    return SlotDecision(
        slot=n,
        breaking_point_m=point,
        power_w=power_w,
        rates_bps_hz=rates_bps_hz(gains, power_w),
        end_miss_m=float(np.linalg.norm(config.end_m - point)) if n == total else 0.0,
        airspace_clearance_m=clearance,
        propulsion_power_w=power,
        propulsion_energy_j=power * config.slot_duration_s,
        velocity_mps=spline.v[1],
        trajectory=segment,
    ), spline


def _airspace_fit(
    config: OnlineConfig,
    target: FloatArray,
    weights: FloatArray,
    boundary: Boundary,
    shrink: FloatArray,
    m: int,
) -> tuple[Spline, float | None] | None:
    r"""The online fit with an airspace and its decided piece's certified clearance (None when
    not checked clear: the caller checks it); None when no fit exists.

    Targets, in order: today's decision then the shortest allowed path from it to the
    end; and, when no trajectory near that keeps clear (a greedy point that lingered
    where the detour round a zone no longer fits the kinematics), the shortest allowed
    path from the previous decided point itself, i.e. heading for the end.  For each,
    every piece of the remaining horizon keeps its Bezier hull on the free side of the
    target polyline's separating lines
    (:func:`planner.kinematics.clearance.separating_halfplanes`), and the decided piece's
    samples are checked (:func:`_piece_clearance`); a fit without the lines, checked the
    same way, is the last resort.  A line that the fixed start of the piece (``q[n-1]``
    and ``q[n-1] + tau v[n-1] / 3``) already breaks is dropped.
    """
    from planner.airspace.zones import geometry, resample_path
    from planner.kinematics.fit import fit

    assert config.airspace is not None and config.kinematics is not None
    limits = config.kinematic_limits()
    step = config.max_step_m
    geom = geometry(config.airspace, step)

    def along_shortest(first: int) -> FloatArray | None:
        """target[:first + 1] then the shortest allowed path from target[first] to the end."""
        slots = len(target) - 1 - first
        if slots <= 0:
            return target
        _, polyline = geom.shortest_path(target[first], config.end_m)
        if polyline is None:
            return None
        tail = resample_path(polyline, slots, step)
        return None if tail is None else np.vstack([target[:first], tail])

    targets: list[FloatArray] = []
    for first in (1, 0):  # the fallback's shortest path only when the first fails
        candidate = along_shortest(first)
        if candidate is None:
            continue
        targets.append(candidate)
        halfplanes = _start_halfplanes(config, candidate, boundary, m)
        spline = fit(candidate, weights, limits, boundary, shrink, halfplanes=halfplanes)
        if spline is not None:
            clear, clearance = _piece_clear(config, spline, m)
            if clear:
                return spline, clearance
    fits: list[Spline] = []
    for candidate in targets or [target]:
        spline = fit(candidate, weights, limits, boundary, shrink)
        if spline is not None:
            clear, clearance = _piece_clear(config, spline, m)
            if clear:
                return spline, clearance
            fits.append(spline)
    # not clear: the decision's _piece_clearance names the airspace
    return (fits[0], None) if fits else None


def _start_halfplanes(
    config: OnlineConfig, target: FloatArray, boundary: Boundary, m: int
) -> tuple[np.ndarray, FloatArray, FloatArray]:
    """The separating lines of ``target``'s segments, less those the fixed start breaks."""
    from planner.kinematics.clearance import separating_halfplanes

    assert config.airspace is not None and config.kinematics is not None
    d = config.slot_duration_s / m
    seg, normal, offset = separating_halfplanes(
        config.airspace, config.max_step_m, config.kinematics.max_accel_mps2, d, target
    )
    start = boundary.start_m
    handle = start + config.slot_duration_s * np.asarray(boundary.start_velocity_mps) / 3.0
    broken = (seg == 0) & (
        (normal @ start < offset - 1e-9) | (normal @ handle < offset - 1e-9)
    )
    keep = ~broken
    return seg[keep], normal[keep], offset[keep]


def _piece_clear(config: OnlineConfig, spline: Spline, m: int) -> tuple[bool, float | None]:
    """Whether the first piece of ``spline`` keeps every point clear (sampled check), and
    its certified clearance when it does (:func:`_piece_clearance` of the same samples,
    kept so that the decision does not compute it again)."""
    try:
        piece = Spline(spline.q[:2], spline.v[:2], spline.tau)
        clearance = _piece_clearance(config, 0, piece.sample_slot(1, m))
    except KinematicsInfeasible:
        return False, None
    return True, clearance


def _piece_clearance(config: OnlineConfig, slot: int, segment: Samples) -> float | None:
    """The decided piece's certified clearance (every point of p(t), the chord sag taken off);
    a piece that cannot keep the margin is ``infeasible`` naming ``airspace``."""
    from planner.kinematics.clearance import chord_sag_m, sampled_clearance_m

    assert config.airspace is not None and config.kinematics is not None
    accel = config.kinematics.max_accel_mps2
    checked = sampled_clearance_m(config.airspace, segment.position_m, accel, segment.dt_s)
    if checked is None:
        return None
    clearance, needed = checked
    if clearance < needed:
        raise KinematicsInfeasible(
            "airspace",
            f"slot {slot}: no trajectory piece from the previous decided state keeps every "
            f"point clear (the nearest passes {clearance:.4g} m from a zone or the boundary, "
            f"it needs {needed:.4g} m)",
        )
    return clearance - chord_sag_m(accel, segment.dt_s)


def _slot_infeasible(config: OnlineConfig, slot: int, gains: FloatArray) -> Infeasible:
    short = groups_short_of_power(gains, config.min_rate_bps_hz, config.max_power_w)
    names = tuple(g for g, s in zip(config.group_names, short, strict=True) if s)
    if not names:  # rounding at the budget's edge: name every group that has a requirement
        names = tuple(
            g for g, c in zip(config.group_names, config.min_rate_bps_hz, strict=True) if c > 0
        )
    info = SlotInfeasibility(
        slot=slot,
        groups=names,
        required_power_w=float(min_total_power(gains, config.min_rate_bps_hz)),
    )
    return Infeasible(
        slots=[info], max_common_min_rate_bps_hz=float(max_common_rate(gains, config.max_power_w))
    )


def _greedy_point(
    config: OnlineConfig, n: int, previous_m: FloatArray, users_m: FloatArray, present: np.ndarray
) -> FloatArray:
    step = config.max_step_m
    centres = [previous_m]
    radii = [step]
    if config.reachability:
        centres.append(config.end_m)
        radii.append(step * (config.slots - n))
    if (forced := _touching_point(centres, radii)) is not None:
        # With an airspace, reachability keeps this straight move allowed (the end is seen).
        gains = normalised_gains(
            forced, users_m, present, config.altitude_m, config.gamma0, config.channel_model
        )
        if not np.isfinite(slot_scorer(config.min_rate_bps_hz, config.max_power_w)(gains)):
            raise _slot_infeasible(config, n, gains)
        return forced
    # A hair of slack (1e-9 m) so that rounding never empties a thin region.
    slack = np.array(radii) * (1 + 1e-12) + 1e-9
    pts = users_m[np.broadcast_to(present[:, None], users_m.shape[:-1])].reshape(-1, 2)
    pts = np.vstack([pts, np.array(centres)])
    lo, hi = pts.min(0), pts.max(0)
    for centre, radius in zip(centres, slack, strict=True):
        lo, hi = np.maximum(lo, centre - radius), np.minimum(hi, centre + radius)
    box = np.concatenate([lo, np.maximum(hi, lo)])
    region = SlotRegion(
        users_m,
        present,
        config.altitude_m,
        config.gamma0,
        np.array(centres),
        slack,
        box,
        channel=config.channel_model,
    )
    rates, budget = config.min_rate_bps_hz, config.max_power_w
    score = _columns_scorer(rates.tobytes(), budget)
    found = maximise_one(region, score, rel_gap=1e-4, max_depth=16, initial_grid=8, split=4)
    if not np.isfinite(found.value):
        # No position within reach meets the minimum rates: report the best one could do.
        margin = maximise_one(region, lambda a: budget - min_total_power(a.T, rates), max_depth=24)
        start = margin.point_m if np.all(np.isfinite(margin.point_m)) else previous_m
        gains = normalised_gains(
            start, users_m, present, config.altitude_m, config.gamma0, config.channel_model
        )
        raise _slot_infeasible(config, n, gains)
    # The branch and bound leaves the maximiser within a few final cells; zoom in from there.
    zoom = 2e-3 * float(np.max(box[2:] - box[:2]))
    # A 9 x 9 stencil quartered 3 times: the resolution of 6 halvings of 5 x 5, in half the
    # calls.  It never worsens the certified point (value within ``rel_gap`` of the bound).
    point, _ = polish_one(
        region,
        score,
        found.point_m,
        max(zoom, 1e-6),
        iterations=3,
        ticks=FINE_POLISH_TICKS,
        shrink=0.25,
    )
    point = _into_disks(np.asarray(point), centres, radii)
    if config.airspace is not None:
        # The search above ignores the zones (it bounds them); keep its point if allowed.
        return _airspace_point(config, n, previous_m, users_m, present, point)
    return point


@functools.lru_cache(maxsize=64)
def _columns_scorer(rates: bytes, budget_w: float) -> Callable[[FloatArray], FloatArray]:
    """:func:`planner.power.slot_scorer_columns`, built once per session's rates and budget."""
    return slot_scorer_columns(np.frombuffer(rates, dtype=np.float64), budget_w)


def _touching_point(centres: list[FloatArray], radii: list[float]) -> FloatArray | None:
    """The one admissible point when two disks only touch (the UAV must fly at full speed).

    A search over such a region cannot prune: cells along the two circles'
    tangent keep meeting both disks, ever more of them as they shrink.
    """
    if len(centres) != 2:
        return None
    apart = float(np.linalg.norm(centres[1] - centres[0]))
    if apart < (radii[0] + radii[1]) * (1 - 1e-9):
        return None
    return centres[0] + (centres[1] - centres[0]) * (radii[0] / max(apart, 1e-300))


def _into_disks(point: FloatArray, centres: list[FloatArray], radii: list[float]) -> FloatArray:
    """Remove the search's 1e-9 m slack: the point meets every disk constraint exactly."""
    for _ in range(3):
        moved = False
        for centre, radius in zip(centres, radii, strict=True):
            off = point - centre
            dist = float(np.linalg.norm(off))
            if dist > radius:
                point = centre + off * (radius / dist) * (1 - 1e-15)
                moved = True
        if not moved:  # a pass that moves nothing is followed by ones that move nothing
            break
    return point


def _receding_point(
    config: OnlineConfig, n: int, previous_m: FloatArray, users_m: FloatArray, present: np.ndarray
) -> FloatArray:
    plan = None
    if config.airspace is not None:
        plan = lattice_receding_plan(config, n, previous_m, users_m, present)
    elif config.slots - n + 1 > 2:  # one slot before the end: the greedy point (certified)
        plan = receding_plan_free(config, n, previous_m, users_m, present)
    if plan is None or not _end_still_reachable(config, n, plan[1]):
        # Nothing feasible over the whole remaining horizon: fall back to the best next slot.
        return _greedy_point(replace(config, policy="greedy"), n, previous_m, users_m, present)
    return np.asarray(plan[1])


def _end_still_reachable(config: OnlineConfig, n: int, point_m: FloatArray) -> bool:
    """Keep the invariant every later slot relies on: with zones, the end stays reachable by
    the slot count of the zones' graph (a lattice path may round a zone more tightly)."""
    if config.airspace is None or not config.reachability:
        return True
    from planner.airspace.zones import geometry

    geom = geometry(config.airspace, config.max_step_m)
    reach = geom.end_reach(config.end_m, config.max_step_m)
    return bool(geom.slots_to_end(point_m[None], reach, config.slots - n)[0] <= config.slots - n)


#: Candidates of the airspace greedy search: rings (fractions of S_max) and angles.
AIR_RINGS = 8
AIR_ANGLES = 24
AIR_BATCH = 32
#: Graph vertices tried per candidate (cheapest first) to prove the end reachable.
AIR_ROUNDS = 3
#: The best allowed candidate is zoomed in on twice, each time over a 9 x 9 grid.
AIR_ZOOM_STEPS = 2
AIR_ZOOM_GRID = 9
#: Of a zoom grid, only the best few better points are tested (best first).
AIR_ZOOM_BEST = 12


def _airspace_point(
    config: OnlineConfig,
    n: int,
    previous_m: FloatArray,
    users_m: FloatArray,
    present: np.ndarray,
    unconstrained_m: FloatArray,
) -> FloatArray:
    r"""The greedy decision with an airspace.

    Allowed: the segment from ``q[n-1]`` stays in the airspace and, with
    reachability, the end can still be reached around the zones in the
    remaining :math:`N - n` slots (eq. ``qmobile`` with the zones:
    :meth:`planner.airspace.zones.AirspaceGeometry.slots_to_end`).  The
    unconstrained maximiser is kept when it is allowed (it is then optimal);
    otherwise the best allowed point among rings of candidates within
    :math:`S_{\max}` is zoomed in on.  When no candidate is allowed the UAV
    flies one slot along the allowed path with the fewest slots.
    """
    from planner.airspace.zones import geometry

    assert config.airspace is not None
    step = config.max_step_m
    geom = geometry(config.airspace, step)
    remaining = config.slots - n
    reach = geom.end_reach(config.end_m, step) if config.reachability else None
    score = slot_scorer(config.min_rate_bps_hz, config.max_power_w)

    def allowed(points: FloatArray) -> np.ndarray:
        return airspace_allowed(config, n, previous_m, points)

    def values(points: FloatArray) -> FloatArray:
        gains = normalised_gains(
            points, users_m, present, config.altitude_m, config.gamma0, config.channel_model
        )
        out = np.asarray(score(gains), dtype=np.float64)
        inside = np.linalg.norm(points - previous_m, axis=1) <= step
        if reach is not None:
            inside &= np.linalg.norm(points - config.end_m, axis=1) <= remaining * step
        return np.where(inside, out, -np.inf)

    if allowed(unconstrained_m[None])[0]:
        return unconstrained_m
    rings = step * (1.0 - 1e-9) * np.arange(1, AIR_RINGS + 1) / AIR_RINGS
    angles = 2.0 * np.pi * np.arange(AIR_ANGLES) / AIR_ANGLES
    ring_pts = previous_m + (
        rings[:, None, None] * np.stack([np.cos(angles), np.sin(angles)], axis=1)[None]
    ).reshape(-1, 2)
    cands = np.vstack([previous_m[None], ring_pts, unconstrained_m[None]])
    vals = values(cands)
    order = np.argsort(-vals, kind="stable")
    order = order[np.isfinite(vals[order])]
    best: FloatArray | None = None
    best_val = -np.inf
    for lo in range(0, len(order), AIR_BATCH):
        batch = order[lo : lo + AIR_BATCH]
        ok = allowed(cands[batch])
        if ok.any():
            k = batch[int(np.argmax(ok))]
            best, best_val = cands[k], float(vals[k])
            break
    if best is None:
        return _airspace_fallback(config, n, previous_m, users_m, present)
    ticks = np.linspace(-1.0, 1.0, AIR_ZOOM_GRID)
    local = np.stack(np.meshgrid(ticks, ticks, indexing="ij"), axis=-1).reshape(-1, 2)
    radius = step / AIR_RINGS
    for _ in range(AIR_ZOOM_STEPS):
        trial = best + radius * local
        trial_vals = values(trial)
        better = np.flatnonzero(trial_vals > best_val)
        if len(better):
            better = better[np.argsort(-trial_vals[better], kind="stable")][:AIR_ZOOM_BEST]
            ok = allowed(trial[better])
            if ok.any():
                k = better[int(np.argmax(ok))]
                best, best_val = trial[k], float(trial_vals[k])
        radius /= AIR_ZOOM_GRID - 1
    return best


def airspace_allowed(
    config: OnlineConfig, n: int, previous_m: FloatArray, points: FloatArray
) -> np.ndarray:
    """``(C,)``: the segments ``q[n-1] -> points`` stay in the airspace and, with
    reachability, the end can still be reached around the zones in the remaining slots."""
    from planner.airspace.zones import geometry

    assert config.airspace is not None
    step = config.max_step_m
    geom = geometry(config.airspace, step)
    remaining = config.slots - n
    # A segment is allowed only if its end point is: one test covers both.
    ok = geom.segments_allowed(np.broadcast_to(previous_m, points.shape), points)
    if config.reachability:
        reach = geom.end_reach(config.end_m, step)
        idx = np.flatnonzero(ok)
        counts = geom.slots_to_end(points[idx], reach, remaining, max_rounds=AIR_ROUNDS)
        ok[idx] = counts <= remaining
    return np.asarray(ok)


def _airspace_fallback(
    config: OnlineConfig, n: int, previous_m: FloatArray, users_m: FloatArray, present: np.ndarray
) -> FloatArray:
    """One slot along the allowed path with the fewest slots (QoS checked by the caller)."""
    from planner.airspace.zones import geometry, resample_path

    assert config.airspace is not None
    step = config.max_step_m
    geom = geometry(config.airspace, step)
    _, polyline = geom.shortest_path(previous_m, config.end_m, step)
    path = None if polyline is None else resample_path(polyline, config.slots - n + 1, step)
    if path is None:
        gains = normalised_gains(
            previous_m, users_m, present, config.altitude_m, config.gamma0, config.channel_model
        )
        raise _slot_infeasible(config, n, gains)
    return np.asarray(path[1])


def _airspace_last_point(config: OnlineConfig, previous_m: FloatArray) -> tuple[FloatArray, float]:
    """Slot N with an airspace: the end if it can be flown to, else as far along the
    allowed path to it as one move goes (without reachability); and the miss."""
    from planner.airspace.zones import geometry

    assert config.airspace is not None
    step = config.max_step_m
    geom = geometry(config.airspace, step)
    gap = float(np.linalg.norm(config.end_m - previous_m))
    if gap <= step * (1 + 1e-9) and geom.segments_allowed(previous_m[None], config.end_m[None])[0]:
        return config.end_m.copy(), 0.0
    _, polyline = geom.shortest_path(previous_m, config.end_m)
    if polyline is None:
        return previous_m.copy(), gap
    piece = polyline[1] - polyline[0]
    length = float(np.linalg.norm(piece))
    point = polyline[0] + piece * min(1.0, step * (1 - 1e-12) / max(length, 1e-300))
    return point, float(np.linalg.norm(config.end_m - point))


def greedy_path(problem: Problem) -> FloatArray | None:
    """The greedy policy flown on known positions: ``q[0..N]``, or None if a slot is infeasible.

    Slot n's greedy decision sees exactly slot n's users, so this is the path
    the online greedy policy would fly; the ``global`` method uses it as a
    second seed of its search.
    """
    config = OnlineConfig.from_problem(problem)
    q = np.empty((problem.slots + 1, 2))
    q[0], q[-1] = problem.start_m, problem.end_m
    for n in range(1, problem.slots):
        try:
            q[n] = _greedy_point(
                config, n, q[n - 1], problem.users_m[n - 1], problem.present[n - 1]
            )
        except Infeasible:
            return None
    return q


class OnlinePlanner:
    """A stateful wrapper of :func:`decide` that keeps the history of one flight."""

    def __init__(self, config: OnlineConfig) -> None:
        self.config = config
        self.decisions: list[SlotDecision] = []

    @property
    def slot(self) -> int:
        """The last decided slot (0 before the first)."""
        return len(self.decisions)

    @property
    def position_m(self) -> FloatArray:
        return self.decisions[-1].breaking_point_m if self.decisions else self.config.start_m

    def step(self, users: Sequence[FloatArray]) -> SlotDecision:
        """Decide the next slot from the users' current positions (one array per group)."""
        if self.slot >= self.config.slots:
            raise InvalidProblem("slot", f"all {self.config.slots} slots are decided")
        last = self.decisions[-1] if self.decisions else None
        decision = decide(
            self.config,
            self.slot + 1,
            self.position_m,
            users,
            None if last is None else last.velocity_mps,
            None if last is None else last.acceleration_mps2,
        )
        self.decisions.append(decision)
        return decision

    @property
    def breaking_points_m(self) -> FloatArray:
        return np.vstack([self.config.start_m, *[d.breaking_point_m for d in self.decisions]])

    @property
    def total_rate_bps_hz(self) -> float:
        return float(sum(d.total_rate_bps_hz for d in self.decisions))

    @property
    def propulsion_energy_j(self) -> float:
        return float(sum(d.propulsion_energy_j for d in self.decisions))
