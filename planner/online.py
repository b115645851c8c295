r"""Online mode (Section IV-B): decide ``q[n]`` and ``p[n]`` slot by slot.

At slot ``n = 1..N-1`` the UAV is at ``q[n-1]`` and learns the users'
current positions (groups may change size or be empty).  Policies:

``greedy`` (the paper's)
    solve eq. ``optimizationproblemmainMULUUL``: maximise the slot's sum rate
    over :math:`\lVert q - q[n-1] \rVert \le S_{\max}` and the reachability
    constraint :math:`\lVert q - q[N] \rVert \le S_{\max}(N - n)` (eq.
    ``qmobile``).  With the exact power the slot value is a function of ``q``
    alone; it is maximised globally by branch and bound (:mod:`planner.bnb`)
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

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from planner.bnb import Disks, Trees, maximise, polish
from planner.energy import slot_energy_j
from planner.errors import Infeasible, InvalidProblem, SlotInfeasibility
from planner.lattice import lattice_search, plan_lattice, search_box, tube_refine
from planner.model import FloatArray, normalised_gains, rates_bps_hz
from planner.power import (
    groups_short_of_power,
    max_common_rate,
    min_total_power,
    optimal_power,
    slot_scorer,
)
from planner.problem import PLATFORM_KEYS, Platform, Problem, pack_users, parse_platform

POLICIES = ("greedy", "receding")
#: Top-level keys of an online session request (planner.strict: anything else is an error).
SESSION_KEYS = PLATFORM_KEYS | {"policy", "reachability"}


@dataclass(frozen=True)
class OnlineConfig(Platform):
    """Everything an online session fixes at creation (no users)."""

    policy: str = "greedy"
    reachability: bool = True

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise InvalidProblem(
                "policy", f"must be one of {', '.join(POLICIES)}, got {self.policy!r}"
            )
        if not self.reachability and self.policy != "greedy":
            raise InvalidProblem("reachability", "can only be dropped with the greedy policy")

    @classmethod
    def from_request(cls, request: Any) -> OnlineConfig:
        """Build from a session request: ``uav``, ``horizon``, ``channel``, ``groups``
        (``name``, ``min_rate_bps_hz``, optional ``users``), optional ``policy``
        (``"greedy"`` default, ``"receding"``) and ``reachability`` (default true).
        """
        platform, _ = parse_platform(request, users_required=False, top_keys=SESSION_KEYS)
        if platform.energy_budget_j is not None:
            raise InvalidProblem(
                "uav.energy_budget_j", "is not supported by online sessions (offline plans only)"
            )
        policy = request.get("policy", "greedy")
        reachability = request.get("reachability", True)
        if not isinstance(reachability, bool):
            raise InvalidProblem("reachability", "must be true or false")
        return cls(**platform.fields(), policy=policy, reachability=reachability)

    @classmethod
    def from_problem(
        cls, problem: Problem, policy: str = "greedy", reachability: bool = True
    ) -> OnlineConfig:
        return cls(**problem.fields(), policy=policy, reachability=reachability)


@dataclass(frozen=True)
class SlotDecision:
    """What the UAV does in slot ``slot``: fly to ``breaking_point_m``, transmit ``power_w``."""

    slot: int
    breaking_point_m: FloatArray  # (2,)
    power_w: FloatArray  # (G,)
    rates_bps_hz: FloatArray  # (G,)
    end_miss_m: float = 0.0  # at slot N: distance left to the end point (0 when reached)
    # issue 12: propulsion of this slot's flight from the previous breaking point
    propulsion_power_w: float = 0.0
    propulsion_energy_j: float = 0.0

    @property
    def total_rate_bps_hz(self) -> float:
        return float(self.rates_bps_hz.sum())


def _slot_users(config: OnlineConfig, users: Sequence[FloatArray]) -> tuple[FloatArray, np.ndarray]:
    if len(users) != len(config.group_names):
        raise InvalidProblem(
            "groups", f"expected {len(config.group_names)} groups, got {len(users)}"
        )
    packed, present = pack_users([[np.asarray(u, dtype=np.float64).reshape(-1, 2) for u in users]])
    return packed[0], present[0]


def decide(
    config: OnlineConfig, slot: int, previous_m: FloatArray, users: Sequence[FloatArray]
) -> SlotDecision:
    """The decision for ``slot`` (1..N) from ``q[slot-1] = previous_m`` and the current users.

    ``users[g]`` is an ``(U_g, 2)`` array of group g's positions (may be empty).
    Raises :class:`~planner.errors.Infeasible` when no position the UAV may
    fly to serves every group's minimum rate.
    """
    n, total = slot, config.slots
    if not 1 <= n <= total:
        raise InvalidProblem("slot", f"must be between 1 and {total}, got {n}")
    users_m, present = _slot_users(config, users)
    previous_m = np.asarray(previous_m, dtype=np.float64)
    step = config.max_step_m
    if n == total:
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
    gains = normalised_gains(point, users_m, present, config.altitude_m, config.gamma0)
    allocation = optimal_power(gains, config.min_rate_bps_hz, config.max_power_w)
    if not allocation.feasible:
        raise _slot_infeasible(config, n, gains)
    energy = slot_energy_j(config.propulsion, previous_m, point, config.slot_duration_s)
    return SlotDecision(
        slot=n,
        breaking_point_m=point,
        power_w=allocation.power_w,
        rates_bps_hz=rates_bps_hz(gains, allocation.power_w),
        end_miss_m=miss,
        propulsion_power_w=energy / config.slot_duration_s,
        propulsion_energy_j=energy,
    )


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
        gains = normalised_gains(forced, users_m, present, config.altitude_m, config.gamma0)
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
    trees = Trees(users_m[None], present[None], box[None], config.altitude_m, config.gamma0)
    disks = Disks(tree=np.zeros(1, dtype=np.intp), centres=np.array([centres]), radii=slack[None])
    rates, budget = config.min_rate_bps_hz, config.max_power_w
    score = slot_scorer(rates, budget)
    found = maximise(trees, disks, score, rel_gap=1e-4, max_depth=16, initial_grid=8, split=4)
    if not np.isfinite(found.value[0]):
        # No position within reach meets the minimum rates: report the best one could do.
        margin = maximise(trees, disks, lambda a: budget - min_total_power(a, rates), max_depth=24)
        start = margin.point_m[0] if np.all(np.isfinite(margin.point_m[0])) else previous_m
        gains = normalised_gains(start, users_m, present, config.altitude_m, config.gamma0)
        raise _slot_infeasible(config, n, gains)
    # The branch and bound leaves the maximiser within a few final cells; zoom in from there.
    zoom = 2e-3 * float(np.max(box[2:] - box[:2]))
    point, _ = polish(trees, disks, score, found.point_m, np.array([max(zoom, 1e-6)]), iterations=6)
    return _into_disks(np.asarray(point[0]), centres, radii)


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
        for centre, radius in zip(centres, radii, strict=True):
            off = point - centre
            dist = float(np.linalg.norm(off))
            if dist > radius:
                point = centre + off * (radius / dist) * (1 - 1e-15)
    return point


def _receding_point(
    config: OnlineConfig, n: int, previous_m: FloatArray, users_m: FloatArray, present: np.ndarray
) -> FloatArray:
    remaining = config.slots - n + 1
    sub = Problem(
        start_m=previous_m,
        end_m=config.end_m,
        altitude_m=config.altitude_m,
        max_speed_mps=config.max_speed_mps,
        max_power_w=config.max_power_w,
        duration_s=config.duration_s * remaining / config.slots,
        slots=remaining,
        ref_gain_db=config.ref_gain_db,
        noise_power_dbw=config.noise_power_dbw,
        group_names=config.group_names,
        min_rate_bps_hz=config.min_rate_bps_hz,
        users_m=np.repeat(users_m[None], remaining, axis=0),
        present=np.repeat(present[None], remaining, axis=0),
    )
    path = lattice_search(sub)
    if path is None:
        # Nothing feasible over the whole remaining horizon: fall back to the best next slot.
        return _greedy_point(replace(config, policy="greedy"), n, previous_m, users_m, present)
    path = tube_refine(sub, path, 4.0 * plan_lattice(sub, search_box(sub)).spacing_m, rounds=5)
    return np.asarray(path[1])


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
        decision = decide(self.config, self.slot + 1, self.position_m, users)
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
