r"""A fleet session's slot decision (issue 25, "Online"): every UAV's next breaking point,
the association and the powers, each reachable and separated from the others.

At slot ``n`` UAV ``k`` is at :math:`q_k[n-1]` and serves the groups
:math:`\mathcal G_k = \{g : a[g] = k\}`.  With orthogonal bands the slot's total is the
sum of the UAVs' own NOMA totals, so for a fixed association it separates: UAV ``k``'s
best point is today's single-UAV decision (:func:`planner.online.decision.decide`, policy
``greedy`` or ``receding``) over its own groups, the other groups left empty.  Then

* **separation**: every pair of UAVs must stay :math:`d` apart along the slot's
  constant-speed chords :math:`q_k[n-1] \to q_k[n]` (:func:`chord_min_distance_m`, closed
  form).  When the UAVs' own points keep it, they are the decision (optimal for the
  association).  Otherwise each UAV gets a set of candidates (its own point, rings around
  its previous point and around its own point, all inside its reachable region
  :math:`\lVert q - q_k[n-1] \rVert \le S_{\max}`, :math:`\lVert q - q_k[N] \rVert \le
  S_{\max}(N - n)`, eq. ``qmobile``) valued by the slot's rate over its groups, and a
  search over the pairwise separation tables picks the separated combination of largest
  total (:func:`_joint_choice`; exact up to :data:`MAX_PARTIAL` partial combinations, so
  always for 3 UAVs).
* **lookahead**: the chosen points' *straight continuations* (each UAV flying on to its end
  at constant speed over the remaining slots) must be separated too whenever some choice
  allows it; such a choice keeps a separated choice for the next slot (the next step of
  the continuations, always a candidate), so a fleet started on separated straight lines
  never runs out of room.  At slot ``N - 1`` this is the last slot itself (required).
* **association** (``auto``): every assignment of groups to UAVs (exhaustively while there
  are at most :data:`MAX_ASSOCIATIONS`, else each group to its best UAV) is scored by the
  fleet's slot rate with the UAVs where they are; the best ones are tried in order until
  every UAV's decision is feasible.  Without ``reassociate`` it is chosen at slot 1 and kept.
* **powers**: each UAV's exact closed-form power over its groups at its point
  (:func:`planner.power.point_power`), zero for the groups it does not serve.  With a
  shared band the points and association are chosen so (interference ignored), then the
  powers come from :func:`planner.fleet.power.fleet_power` and the rates from
  :func:`planner.fleet.evaluate.fleet_rates` (:func:`_shared_band`); an association that
  misses a minimum rate there gives way to the next.

A fleet of one is today's decision by construction: its one UAV's decision over every
group, unchanged.  Every decision is a pure function of the configuration, the slot, the
previous points, the previous association and the users, so a stored session resumes in
any process.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.energy import slot_energy_j
from planner.errors import Infeasible, InvalidProblem, SeparationInfeasible
from planner.fleet.session import FleetSessionConfig, fleet_session_from_request
from planner.model import FloatArray, IntArray, normalised_gains, rates_bps_hz
from planner.online.config import OnlineConfig
from planner.online.decision import SlotDecision, decide
from planner.power import point_power, slot_scorer
from planner.problem import pack_users

#: Exhaustive association search up to this many assignments (K ** G), else nearest-best.
MAX_ASSOCIATIONS = 4096
#: Associations tried (best proxy first) before a slot is declared infeasible.
ASSOCIATION_TRIES = 4
#: Candidates per UAV in the joint choice: rings around the previous point (fractions of
#: S_max) times angles, and rings around the UAV's own point.
RING_FRACTIONS = (1.0 / 3.0, 2.0 / 3.0, 1.0)
RING_ANGLES = 12
NEAR_FRACTIONS = (0.1, 0.3)
NEAR_ANGLES = 8
MAX_CANDIDATES = 40
#: Partial combinations the joint choice carries from one UAV to the next (exact below).
MAX_PARTIAL = 1 << 16


@dataclass(frozen=True)
class FleetSlotDecision:
    """Slot ``slot`` of a fleet: each UAV's :class:`SlotDecision` (its ``power_w`` and
    ``rates_bps_hz`` zero for the groups it does not serve), the association (UAV index per
    group) and the least distance between any two UAVs along the slot's chords (None for one
    UAV)."""

    slot: int
    uavs: tuple[SlotDecision, ...]
    association: IntArray  # (G,)
    min_separation_m: float | None

    @property
    def breaking_points_m(self) -> FloatArray:
        return np.stack([d.breaking_point_m for d in self.uavs])

    @property
    def power_w(self) -> FloatArray:
        """``(K, G)``."""
        return np.stack([d.power_w for d in self.uavs])

    @property
    def rates_bps_hz(self) -> FloatArray:
        """``(G,)``: each group's rate from its server."""
        return np.asarray(np.sum([d.rates_bps_hz for d in self.uavs], axis=0), dtype=np.float64)

    @property
    def total_rate_bps_hz(self) -> float:
        return float(sum(d.total_rate_bps_hz for d in self.uavs))

    @property
    def end_miss_m(self) -> float:
        return max(d.end_miss_m for d in self.uavs)


def chord_min_distance_m(
    a0: FloatArray, a1: FloatArray, b0: FloatArray, b1: FloatArray
) -> FloatArray:
    r"""The least distance over a slot between two constant-speed chords ``a0 -> a1`` and
    ``b0 -> b1`` (arrays ``(..., 2)``, broadcast): the relative position
    :math:`r(t) = r_0 + t v`, :math:`t \in [0, 1]`, is linear, so the minimum is at
    :math:`t^* = \mathrm{clip}(-r_0 \cdot v / \lVert v \rVert^2, 0, 1)`."""
    r0 = np.asarray(a0, dtype=np.float64) - b0
    v = (np.asarray(a1, dtype=np.float64) - a0) - (np.asarray(b1, dtype=np.float64) - b0)
    vv = np.einsum("...i,...i->...", v, v)
    t = np.clip(-np.einsum("...i,...i->...", r0, v) / np.where(vv > 0.0, vv, 1.0), 0.0, 1.0)
    closest = r0 + t[..., None] * v
    return np.asarray(np.hypot(closest[..., 0], closest[..., 1]))


def _users(config: FleetSessionConfig, users: Sequence[FloatArray]) -> list[FloatArray]:
    if len(users) != len(config.group_names):
        raise InvalidProblem(
            "groups", f"expected {len(config.group_names)} groups, got {len(users)}"
        )
    return [np.asarray(u, dtype=np.float64).reshape(-1, 2) for u in users]


def _served(users: list[FloatArray], association: IntArray, k: int) -> list[FloatArray]:
    """UAV ``k``'s view of the slot: its groups' users, the other groups empty."""
    empty = np.zeros((0, 2))
    return [u if association[g] == k else empty for g, u in enumerate(users)]


@functools.lru_cache(maxsize=64)
def _scorer(rates: bytes, budget_w: float) -> Callable[[FloatArray], FloatArray]:
    return slot_scorer(np.frombuffer(rates, dtype=np.float64), budget_w)


def _score(config: OnlineConfig) -> Callable[[FloatArray], FloatArray]:
    return _scorer(config.min_rate_bps_hz.tobytes(), float(config.max_power_w))


def _gains(config: OnlineConfig, points: FloatArray, users: list[FloatArray]) -> FloatArray:
    packed, present = pack_users([users])
    return normalised_gains(
        points, packed[0], present[0], config.altitude_m, config.gamma0, config.channel_model
    )


def _associations(
    config: FleetSessionConfig, previous_m: FloatArray, users: list[FloatArray]
) -> list[IntArray]:
    """Assignments of groups to UAVs, best first by the fleet's slot rate with every UAV at its
    previous point (the feasible ones; else the best-gain assignment alone)."""
    k_uavs, n_groups = len(config.uavs), len(config.group_names)
    gains = np.stack([_gains(c, previous_m[k], users) for k, c in enumerate(config.uavs)])  # (K, G)
    best_gain = np.argmax(gains, axis=0)
    if k_uavs**n_groups > MAX_ASSOCIATIONS:
        return [best_gain]
    table = np.array(list(itertools.product(range(k_uavs), repeat=n_groups)), dtype=np.intp)
    total = np.zeros(len(table))
    for k, uav in enumerate(config.uavs):
        total += _score(uav)(np.where(table == k, gains[k], 0.0))
    order = np.argsort(-total, kind="stable")
    order = order[np.isfinite(total[order])][:ASSOCIATION_TRIES]
    return [table[i] for i in order] if len(order) else [best_gain]


def _association_for(
    config: FleetSessionConfig,
    slot: int,
    previous_m: FloatArray,
    users: list[FloatArray],
    previous_association: Sequence[int] | None,
) -> list[IntArray]:
    if config.association is not None:
        return [np.array(config.association, dtype=np.intp)]
    if len(config.uavs) == 1:
        return [np.zeros(len(config.group_names), dtype=np.intp)]
    if slot > 1 and not config.reassociate:
        if previous_association is None:
            raise InvalidProblem("previous_association", "is required after slot 1")
        return [np.asarray(previous_association, dtype=np.intp)]
    return _associations(config, previous_m, users)


def decide_fleet(
    config: FleetSessionConfig,
    slot: int,
    previous_m: FloatArray,
    users: Sequence[FloatArray],
    previous_association: Sequence[int] | None = None,
) -> FleetSlotDecision:
    """The fleet's decision for ``slot`` (1..N) from ``q_k[slot-1] = previous_m[k]`` (``(K, 2)``).

    ``users[g]`` is an ``(U_g, 2)`` array of group g's positions (may be empty);
    ``previous_association`` is the previous slot's (UAV index per group; required after
    slot 1 for ``auto`` without ``reassociate``).  Raises
    :class:`~planner.errors.Infeasible` when no association meets every group's minimum
    rate, :class:`SeparationInfeasible` when no reachable points keep the UAVs apart.
    """
    total = config.slots
    if not 1 <= slot <= total:
        raise InvalidProblem("slot", f"must be between 1 and {total}, got {slot}")
    previous_m = np.asarray(previous_m, dtype=np.float64).reshape(len(config.uavs), 2)
    groups = _users(config, users)
    tries = _association_for(config, slot, previous_m, groups, previous_association)
    failure: Infeasible | None = None
    for association in tries:
        try:
            own = tuple(
                decide(uav, slot, previous_m[k], _served(groups, association, k))
                for k, uav in enumerate(config.uavs)
            )
        except Infeasible as exc:
            failure = failure or exc
            continue
        if len(own) == 1:
            return FleetSlotDecision(slot, own, association, None)
        decision = _separated(config, slot, previous_m, groups, association, own)
        if config.bands == "shared":
            try:
                return _shared_band(config, slot, previous_m, groups, decision)
            except Infeasible as exc:
                failure = failure or exc
                continue
        return decision
    assert failure is not None
    raise failure


def _pair_distances(
    previous_m: FloatArray, points_m: FloatArray, ends_m: FloatArray | None
) -> FloatArray:
    """``(K, K)``: least distance of every pair along the slot's chords (and, with
    ``ends_m``, along the next slot's chords to the ends); the diagonal is inf."""
    a0, a1 = previous_m[:, None], points_m[:, None]
    dist = chord_min_distance_m(a0, a1, previous_m[None], points_m[None])
    if ends_m is not None:
        dist = np.minimum(
            dist, chord_min_distance_m(a1, ends_m[:, None], points_m[None], ends_m[None])
        )
    np.fill_diagonal(dist, np.inf)
    return dist


def _separated(
    config: FleetSessionConfig,
    slot: int,
    previous_m: FloatArray,
    groups: list[FloatArray],
    association: IntArray,
    own: tuple[SlotDecision, ...],
) -> FleetSlotDecision:
    d = config.min_separation_m
    last = slot == config.slots
    points = np.stack([o.breaking_point_m for o in own])
    ahead = None if last else config.ends_m
    dist = _pair_distances(previous_m, points, ahead)
    if dist.min() >= d:
        return FleetSlotDecision(slot, own, association, _least(previous_m, points))
    if last:
        i, j = np.unravel_index(int(np.argmin(dist)), dist.shape)
        raise _apart(config, slot, int(i), int(j), float(dist[i, j]))
    cands = [
        _candidates(uav, slot, previous_m[k], own[k], _served(groups, association, k))
        for k, uav in enumerate(config.uavs)
    ]
    try:
        picks = _joint_choice(config, slot, previous_m, ahead, cands)
    except SeparationInfeasible:
        if slot == config.slots - 1:
            raise  # the continuation is the last slot itself
        # No choice keeps the straight continuations apart: this slot's chords only.
        if _pair_distances(previous_m, points, None).min() >= d:
            return FleetSlotDecision(slot, own, association, _least(previous_m, points))
        picks = _joint_choice(config, slot, previous_m, None, cands)
    decisions = []
    for k, (uav, (pts, _)) in enumerate(zip(config.uavs, cands, strict=True)):
        point = pts[picks[k]]
        if picks[k] == 0:  # the UAV's own point: its decision unchanged
            decisions.append(own[k])
        else:
            decisions.append(
                _decision_at(uav, slot, previous_m[k], point, _served(groups, association, k))
            )
    final = np.stack([x.breaking_point_m for x in decisions])
    return FleetSlotDecision(slot, tuple(decisions), association, _least(previous_m, final))


def _least(previous_m: FloatArray, points_m: FloatArray) -> float:
    return float(_pair_distances(previous_m, points_m, None).min())


def _apart(
    config: FleetSessionConfig, slot: int, i: int, j: int, gap_m: float
) -> SeparationInfeasible:
    a, b = config.names[min(i, j)], config.names[max(i, j)]
    return SeparationInfeasible(
        slots=[],
        max_common_min_rate_bps_hz=0.0,
        detail=(
            f"slot {slot}: no reachable breaking points keep UAVs {a!r} and {b!r} "
            f"{config.min_separation_m:g} m apart (closest {gap_m:.6g} m)"
        ),
    )


def _candidates(
    uav: OnlineConfig,
    slot: int,
    previous_m: FloatArray,
    own: SlotDecision,
    served: list[FloatArray],
) -> tuple[FloatArray, FloatArray]:
    """UAV's candidate points ``(C, 2)`` (its own point first) and their slot values ``(C,)``,
    best first after the own point; only reachable points meeting the minimum rates."""
    step = uav.max_step_m
    angles = 2.0 * np.pi * np.arange(RING_ANGLES) / RING_ANGLES
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    near_angles = 2.0 * np.pi * (np.arange(NEAR_ANGLES) + 0.5) / NEAR_ANGLES
    near = np.stack([np.cos(near_angles), np.sin(near_angles)], axis=1)
    remaining = uav.slots - slot + 1
    onward = previous_m + (uav.end_m - previous_m) / remaining  # the straight continuation
    pts = np.vstack(
        [
            previous_m[None],
            previous_m
            + (np.array(RING_FRACTIONS)[:, None, None] * step * ring[None]).reshape(-1, 2),
            own.breaking_point_m
            + (np.array(NEAR_FRACTIONS)[:, None, None] * step * near[None]).reshape(-1, 2),
        ]
    )
    centres = [previous_m]
    radii = [step]
    if uav.reachability:
        centres.append(uav.end_m)
        radii.append(step * (uav.slots - slot))
    for _ in range(3):  # alternate radial projections onto the disks (inside afterwards)
        for centre, radius in zip(centres, radii, strict=True):
            off = pts - centre
            dist = np.hypot(off[:, 0], off[:, 1])
            scale = radius * (1.0 - 1e-12) / np.maximum(dist, 1e-300)
            pts = np.where((dist > radius)[:, None], centre + off * scale[:, None], pts)
    inside = np.ones(len(pts), dtype=bool)
    for centre, radius in zip(centres, radii, strict=True):
        inside &= np.hypot(*(pts - centre).T) <= radius
    pts = pts[inside]
    values = _score(uav)(_gains(uav, pts, served)) if len(pts) else np.zeros(0)
    keep = np.isfinite(values)
    pts, values = pts[keep], values[keep]
    order = np.argsort(-values, kind="stable")[: MAX_CANDIDATES - 2]
    own_value = float(_score(uav)(_gains(uav, own.breaking_point_m, served)))
    if uav.policy == "receding":  # the receding step first among equals: kept when it can be
        own_value = max(own_value, float(values.max()) if len(values) else own_value)
    # The straight continuation stays a candidate whatever its value: a choice whose
    # continuations are apart keeps one for the next slot too (the rest of them).
    onward_value = float(_score(uav)(_gains(uav, onward, served)))
    extra = [onward[None]] if np.isfinite(onward_value) else []
    return (
        np.vstack([own.breaking_point_m[None], *extra, pts[order]]),
        np.concatenate([[own_value], [onward_value] if extra else [], values[order]]),
    )


def _joint_choice(
    config: FleetSessionConfig,
    slot: int,
    previous_m: FloatArray,
    ends_m: FloatArray | None,
    cands: list[tuple[FloatArray, FloatArray]],
) -> list[int]:
    """The separated combination of candidates with the largest total value (ties: the
    earlier candidates, the UAVs' own points first), by pairwise separation tables."""
    d = config.min_separation_m
    k_uavs = len(cands)
    ok: dict[tuple[int, int], np.ndarray] = {}
    for i, j in itertools.combinations(range(k_uavs), 2):
        pi, pj = cands[i][0], cands[j][0]
        dist = chord_min_distance_m(
            previous_m[i][None, None], pi[:, None], previous_m[j][None, None], pj[None]
        )
        if ends_m is not None:
            dist = np.minimum(
                dist, chord_min_distance_m(pi[:, None], ends_m[i], pj[None], ends_m[j])
            )
        ok[(i, j)] = dist >= d
    values = [v for _, v in cands]
    # Combinations grown one UAV at a time, only the separated ones kept: exact while there
    # are at most MAX_PARTIAL of them (always for 3 UAVs of MAX_CANDIDATES), else the best
    # MAX_PARTIAL partial ones go on (said in the docs).
    combos = np.arange(len(values[0]))[:, None]
    total = values[0]
    for k in range(1, k_uavs):
        feasible = np.ones((len(combos), len(values[k])), dtype=bool)
        for i in range(k):
            feasible &= ok[(i, k)][combos[:, i]]
        rows, cols = np.nonzero(feasible)
        total = total[rows] + values[k][cols]
        combos = np.column_stack([combos[rows], cols])
        if len(combos) > MAX_PARTIAL:
            keep = np.sort(np.argsort(-total, kind="stable")[:MAX_PARTIAL])
            combos, total = combos[keep], total[keep]
    best_pick = [int(c) for c in combos[int(np.argmax(total))]] if len(combos) else None
    if best_pick is None:
        own = np.stack([c[0][0] for c in cands])
        dist = _pair_distances(previous_m, own, ends_m)
        a, b = np.unravel_index(int(np.argmin(dist)), dist.shape)
        raise _apart(config, slot, int(a), int(b), float(dist[a, b]))
    return best_pick


def _shared_band(
    config: FleetSessionConfig,
    slot: int,
    previous_m: FloatArray,
    groups: list[FloatArray],
    decision: FleetSlotDecision,
) -> FleetSlotDecision:
    """One shared band: the chosen points and association kept, every UAV's power by
    :func:`planner.fleet.power.fleet_power` (the other UAVs' signals are interference) and
    the rates by :func:`planner.fleet.evaluate.fleet_rates`, on a one-slot fleet problem."""
    from dataclasses import replace

    from planner.fleet.evaluate import fleet_rates
    from planner.fleet.power import fleet_power
    from planner.fleet.problem import FleetProblem
    from planner.problem import Problem

    packed, present = pack_users([groups])
    points = decision.breaking_points_m
    problems = tuple(
        Problem(
            **{
                **uav.fields(),
                "start_m": previous_m[k],
                "end_m": points[k],
                "duration_s": uav.slot_duration_s,
                "slots": 1,
            },
            users_m=packed,
            present=present,
        )
        for k, uav in enumerate(config.uavs)
    )
    fp = FleetProblem(config.names, problems, "shared", config.min_separation_m, None, False)
    q_m = np.stack([previous_m, points], axis=1)  # (K, 2, 2)
    assoc = decision.association[None]
    power, feasible = fleet_power(fp, q_m, assoc)
    rates = fleet_rates(fp, q_m, assoc, power)[0]
    if not feasible[0]:
        short = present[0] & (rates < config.uavs[0].min_rate_bps_hz - 1e-9)
        names = ", ".join(g for g, s in zip(config.group_names, short, strict=True) if s)
        raise Infeasible(
            slots=[],
            max_common_min_rate_bps_hz=0.0,
            detail=f"slot {slot}: groups {names or 'all'} miss their minimum rate in the shared "
            "band (the other UAVs' interference; not computed: the largest common rate)",
        )
    uavs = []
    for k, own in enumerate(decision.uavs):
        mine = decision.association == k
        uavs.append(
            replace(
                own,
                power_w=np.where(mine, power[k, 0], 0.0),
                rates_bps_hz=np.where(mine, rates, 0.0),
            )
        )
    return replace(decision, uavs=tuple(uavs))


def _decision_at(
    uav: OnlineConfig,
    slot: int,
    previous_m: FloatArray,
    point_m: FloatArray,
    served: list[FloatArray],
) -> SlotDecision:
    """UAV's decision at a given point: its exact power over its groups there."""
    gains = _gains(uav, point_m, served)
    power_w, feasible = point_power(gains, uav.min_rate_bps_hz, uav.max_power_w)
    assert feasible  # candidates are scored finite (feasible) only
    energy = slot_energy_j(uav.propulsion, previous_m, point_m, uav.slot_duration_s)
    return SlotDecision(
        slot=slot,
        breaking_point_m=np.asarray(point_m, dtype=np.float64),
        power_w=power_w,
        rates_bps_hz=rates_bps_hz(gains, power_w),
        propulsion_power_w=energy / uav.slot_duration_s,
        propulsion_energy_j=energy,
    )


def fleet_slot_json(
    request: Any,
    slot: int,
    previous_m: Sequence[Sequence[float]],
    users: Sequence[Sequence[Sequence[float]]],
    previous_association: Sequence[str] | None,
) -> dict[str, Any]:
    """:func:`decide_fleet` from plain data (a stored fleet session request, the previous
    points, the users per group, the previous association by UAV name): the slot answer's
    fleet fields (/work/wt/CONTRACTS.md, "Sessions")."""
    config = fleet_session_from_request(request)
    if config is None:
        raise InvalidProblem("uavs", "is not a fleet session")
    names = config.names
    previous = None
    if previous_association is not None:
        previous = [names.index(name) for name in previous_association]
    decision = decide_fleet(
        config,
        slot,
        np.asarray(previous_m, dtype=np.float64),
        [np.asarray(u, dtype=np.float64).reshape(-1, 2) for u in users],
        previous,
    )
    return {
        "slot": decision.slot,
        "uavs": [
            {
                "name": name,
                "breaking_point_m": [float(v) for v in d.breaking_point_m],
                "power_w": [float(v) for v in d.power_w],
                "rates_bps_hz": [float(v) for v in d.rates_bps_hz],
                "propulsion_power_w": float(d.propulsion_power_w),
            }
            for name, d in zip(names, decision.uavs, strict=True)
        ],
        "association": [names[k] for k in decision.association],
        "rates_bps_hz": [float(v) for v in decision.rates_bps_hz],
        "slot_rate_bps_hz": decision.total_rate_bps_hz,
        "min_separation_m": decision.min_separation_m,
        "end_miss_m": float(decision.end_miss_m),
    }
