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
  total (:func:`planner.fleet._separation_choice.joint_choice`; exact up to 65,536 partial
  combinations, so always for 3 UAVs).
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

* **kinematics and an airspace** (issue 21, issue 9): with an airspace every UAV's own point
  and every candidate obey the single session's airspace rule
  (:func:`planner.online.decision.airspace_allowed`); with kinematics the separated points
  are the targets of each UAV's kinematic step (:func:`planner.online.decision.kinematic_plan`)
  and separation is required along the fitted cubic pieces (:func:`_kinematic`).

A fleet of one is today's decision by construction: its one UAV's decision over every
group, unchanged.  Every decision is a pure function of the configuration, the slot, the
previous points, the previous association and the users, so a stored session resumes in
any process.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from planner.energy import slot_energy_j
from planner.errors import Infeasible, InvalidProblem, SeparationInfeasible
from planner.fleet._separation_choice import apart, joint_choice, pair_distances
from planner.fleet.session import FleetSessionConfig, fleet_session_from_request
from planner.kinematics.spline import Spline
from planner.model import FloatArray, IntArray, normalised_gains, rates_bps_hz
from planner.online.config import OnlineConfig
from planner.online.decision import (
    SlotDecision,
    airspace_allowed,
    decide,
    kinematic_plan,
    previous_state,
)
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


#: The slot's users packed once (``(G, U, 2)`` and the present mask ``(G,)``) with the groups
#: a UAV does not serve masked out: :func:`_served_packed`.
Packed = tuple[FloatArray, np.ndarray]


def _pack(groups: list[FloatArray]) -> Packed:
    packed, present = pack_users([groups])
    return packed[0], present[0]


def _served_packed(packed: Packed, association: IntArray, k: int) -> Packed:
    """UAV ``k``'s view of the slot (:func:`_pack`): every group's users, only its own
    present.  The gains are those of packing :func:`_served` (padding repeats a group's
    first user, so the widest group's width changes no worst-user gain; the groups it does
    not serve have gain 0)."""
    return packed[0], packed[1] & (association == k)


def _gains(config: OnlineConfig, points: FloatArray, served: Packed) -> FloatArray:
    return normalised_gains(
        points, served[0], served[1], config.altitude_m, config.gamma0, config.channel_model
    )


@functools.lru_cache(maxsize=16)
def _association_table(k_uavs: int, n_groups: int) -> tuple[IntArray, IntArray, FloatArray]:
    """Every assignment of ``n_groups`` groups to ``k_uavs`` UAVs ``(K^G, G)``; per UAV and
    assignment the subset of groups the UAV serves, as an index into the ``2^G`` subsets
    ``(K, K^G)``; and the subsets' masks ``(2^G, G)`` (built once per fleet shape)."""
    table = np.array(list(itertools.product(range(k_uavs), repeat=n_groups)), dtype=np.intp)
    bits = 1 << np.arange(n_groups)
    subset = np.stack([(table == k) @ bits for k in range(k_uavs)])
    masks = (np.arange(1 << n_groups)[:, None] & bits) != 0
    for array in (table, subset, masks):
        array.flags.writeable = False
    return table, subset, masks


def _associations(
    config: FleetSessionConfig, previous_m: FloatArray, users: list[FloatArray]
) -> list[IntArray]:
    """Assignments of groups to UAVs, best first by the fleet's slot rate with every UAV at its
    previous point (the feasible ones; else the best-gain assignment alone).

    A UAV's value depends only on the subset of groups it serves, so each UAV is scored on
    the ``2^G`` subsets once and every assignment sums its UAVs' values (row by row the same
    arithmetic as scoring every assignment)."""
    k_uavs, n_groups = len(config.uavs), len(config.group_names)
    packed, present = pack_users([users])
    gains = np.stack(
        [
            normalised_gains(
                previous_m[k], packed[0], present[0], c.altitude_m, c.gamma0, c.channel_model
            )
            for k, c in enumerate(config.uavs)
        ]
    )  # (K, G)
    best_gain = np.argmax(gains, axis=0)
    if k_uavs**n_groups > MAX_ASSOCIATIONS:
        return [best_gain]
    table, subset, masks = _association_table(k_uavs, n_groups)
    total = np.zeros(len(table))
    for k, uav in enumerate(config.uavs):
        total += _score(uav)(np.where(masks, gains[k], 0.0))[subset[k]]
    order = np.argsort(-total, kind="stable")
    order = order[np.isfinite(total[order])][:ASSOCIATION_TRIES]
    return [np.array(table[i]) for i in order] if len(order) else [best_gain]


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
    previous_velocity_mps: FloatArray | None = None,
    previous_accel_mps2: FloatArray | None = None,
) -> FleetSlotDecision:
    """The fleet's decision for ``slot`` (1..N) from ``q_k[slot-1] = previous_m[k]`` (``(K, 2)``).

    ``users[g]`` is an ``(U_g, 2)`` array of group g's positions (may be empty);
    ``previous_association`` is the previous slot's (UAV index per group; required after
    slot 1 for ``auto`` without ``reassociate``).  Raises
    :class:`~planner.errors.Infeasible` when no association meets every group's minimum
    rate, :class:`SeparationInfeasible` when no reachable points keep the UAVs apart.

    Issue 21 (UAVs with kinematics): ``previous_velocity_mps`` and, with a jerk limit,
    ``previous_accel_mps2`` (``(K, 2)``, rows of UAVs without kinematics ignored; default
    the start state at slot 1) are the previous decided state; see :func:`_kinematic`.
    """
    total = config.slots
    if not 1 <= slot <= total:
        raise InvalidProblem("slot", f"must be between 1 and {total}, got {slot}")
    previous_m = np.asarray(previous_m, dtype=np.float64).reshape(len(config.uavs), 2)
    groups = _users(config, users)
    states = _states(config, slot, previous_velocity_mps, previous_accel_mps2)
    plain = _plain(config)
    tries = _association_for(config, slot, previous_m, groups, previous_association)
    failure: Infeasible | None = None
    for association in tries:
        try:
            own = tuple(
                decide(uav, slot, previous_m[k], _served(groups, association, k))
                for k, uav in enumerate(plain.uavs)
            )
        except Infeasible as exc:
            failure = failure or exc
            continue
        if len(own) == 1:
            if states is not None:  # a fleet of one: today's kinematic decision
                own = (
                    _piece(config, slot, 0, previous_m, groups, association, states[0], own[0])
                    .decision,
                )
            return FleetSlotDecision(slot, own, association, None)
        try:  # the next association when this one cannot keep apart or (shared) serve
            decision = _separated(plain, slot, previous_m, groups, association, own)
            if states is not None:
                decision = _kinematic(config, slot, previous_m, groups, decision, states)
            if config.bands == "shared":
                decision = _shared_band(config, slot, previous_m, groups, decision)
        except Infeasible as exc:
            failure = failure or exc
            continue
        return decision
    assert failure is not None
    raise failure


def _plain(config: FleetSessionConfig) -> FleetSessionConfig:
    """The fleet as velocity-limited point masses (the kinematics dropped): its separated
    points are what each kinematic UAV's fit aims at."""
    if all(u.kinematics is None for u in config.uavs):
        return config
    return replace(config, uavs=tuple(replace(u, kinematics=None) for u in config.uavs))


State = tuple[FloatArray, FloatArray | None] | None


def _states(
    config: FleetSessionConfig,
    slot: int,
    velocity_mps: FloatArray | None,
    accel_mps2: FloatArray | None,
) -> list[State] | None:
    """Every kinematic UAV's previous decided (v, a) (None for a UAV without kinematics);
    None for a fleet without kinematics."""
    if all(u.kinematics is None for u in config.uavs):
        return None
    states: list[State] = []
    for k, uav in enumerate(config.uavs):
        if uav.kinematics is None:
            states.append(None)
            continue
        v = None if velocity_mps is None or velocity_mps[k] is None else velocity_mps[k]
        a = None if accel_mps2 is None or accel_mps2[k] is None else accel_mps2[k]
        try:
            states.append(
                previous_state(
                    uav,
                    slot,
                    None if v is None else np.asarray(v, dtype=np.float64).reshape(2),
                    None if a is None else np.asarray(a, dtype=np.float64).reshape(2),
                )
            )
        except InvalidProblem as exc:
            raise InvalidProblem(f"{exc.field}[{k}]", exc.message) from exc
    return states


def _cubic(previous_m: FloatArray, decision: SlotDecision, tau_s: float) -> FloatArray:
    """``(4, 2)``: the slot's planned position as a cubic in :math:`s = t / \\tau \\in [0, 1]`
    (coefficients of :math:`1, s, s^2, s^3`): the Hermite piece of the kinematic fit
    (:class:`planner.kinematics.spline.Spline`, its samples' curve), else the constant-speed
    chord."""
    q1 = decision.breaking_point_m
    if decision.trajectory is None or decision.velocity_mps is None:
        return np.stack([previous_m, q1 - previous_m, np.zeros(2), np.zeros(2)])
    q0 = decision.trajectory.position_m[0]
    v0, v1 = tau_s * decision.trajectory.velocity_mps[0], tau_s * decision.velocity_mps
    return np.stack([q0, v0, 3.0 * (q1 - q0) - 2.0 * v0 - v1, 2.0 * (q0 - q1) + v0 + v1])


def piece_distance_m(a: FloatArray, b: FloatArray) -> float:
    r"""The least distance over the slot between two cubic pieces (:func:`_cubic`), exact:
    :math:`\lVert r(s) \rVert^2` of the relative position is a polynomial of degree 6,
    minimised over its stationary points in [0, 1] and the ends."""
    return _closest(a, b)[0]


def _closest(a: FloatArray, b: FloatArray) -> tuple[float, FloatArray]:
    """:func:`piece_distance_m` and the relative position ``a - b`` where it is reached."""
    r = a - b  # (4, 2), coefficients of 1 .. s^3
    sq = np.convolve(r[:, 0], r[:, 0]) + np.convolve(r[:, 1], r[:, 1])  # degree 6, low first
    deriv = sq[1:] * np.arange(1, 7)
    s = np.array([0.0, 1.0])
    if np.any(deriv[1:] != 0.0):
        roots = np.roots(deriv[::-1])  # highest first; leading zeros stripped
        real = roots.real[np.abs(roots.imag) <= 1e-9 * np.maximum(1.0, np.abs(roots))]
        s = np.concatenate([s, np.clip(real, 0.0, 1.0)])
    value = np.polyval(sq[::-1], s)
    best = int(np.argmin(value))
    at = s[best] ** np.arange(4) @ r
    return float(np.sqrt(max(float(value[best]), 0.0))), np.asarray(at)


def _tail_cubics(
    uav: OnlineConfig, slot: int, decision: SlotDecision, spline: Spline | None
) -> FloatArray | None:
    """``(N - n, 4, 2)``: the rest of the horizon's planned pieces as cubics (the kinematic
    fit's later pieces, else the straight continuation to the end at constant speed); None
    at the last slot."""
    rest = uav.slots - slot
    if rest <= 0:
        return None
    q1 = decision.breaking_point_m
    if spline is None:
        step = (uav.end_m - q1) / rest
        starts = q1 + np.arange(rest)[:, None] * step
        zeros = np.zeros((rest, 2))
        return np.stack([starts, np.broadcast_to(step, (rest, 2)), zeros, zeros], axis=1)
    tau = spline.tau
    q0, q2 = spline.q[1:-1], spline.q[2:]
    v0, v1 = tau * spline.v[1:-1], tau * spline.v[2:]
    return np.stack([q0, v0, 3.0 * (q2 - q0) - 2.0 * v0 - v1, 2.0 * (q0 - q2) + v0 + v1], axis=1)


#: Kinematic targets per UAV when pushing apart fails: the separated point's fit and the best
#: of its candidates (:func:`_candidates`).
REPAIR_TARGETS = 8
#: Rounds of pushing the targets of pieces that come too close apart, and the extra room
#: (a fraction of d) each push asks for beyond the shortfall.
PUSH_ROUNDS = 6
PUSH_ROOM = 0.1
#: Each UAV's target moves by this times the shortfall (a fit follows its target only in
#: part: its weight against the kinematic limits).
PUSH_GAIN = 3.0


@dataclass(frozen=True)
class _Piece:
    """One UAV's option for the slot: its decision, this slot's cubic and the rest's."""

    decision: SlotDecision
    cubic: FloatArray
    ahead: FloatArray | None  # (N - n, 4, 2)


def _piece(
    config: FleetSessionConfig,
    slot: int,
    k: int,
    previous_m: FloatArray,
    groups: list[FloatArray],
    association: IntArray,
    state: State,
    plain: SlotDecision,
    target_m: FloatArray | None = None,
) -> _Piece:
    """UAV ``k``'s piece: the single UAV's kinematic step towards ``target_m`` (default its
    separated point; :func:`planner.online.decision.kinematic_plan`), or its plain decision
    without kinematics."""
    uav = config.uavs[k]
    tau = config.slot_duration_s
    if state is None:
        cubic = _cubic(previous_m[k], plain, tau)
        return _Piece(plain, cubic, _tail_cubics(uav, slot, plain, None))
    target = plain.breaking_point_m if target_m is None else target_m
    served = _served(groups, association, k)
    decision, spline = kinematic_plan(uav, slot, previous_m[k], served, *state, target)
    return _Piece(
        decision, _cubic(previous_m[k], decision, tau), _tail_cubics(uav, slot, decision, spline)
    )


def _conflicts(
    pieces: Sequence[_Piece], d: float, room: float
) -> tuple[float, float, list[tuple[int, int, float, FloatArray]]]:
    """The least distance of any pair this slot and in the rest of their planned
    trajectories, and every pair closer than ``room`` this slot or later (its least gap
    and the relative position where it is reached, from the second to the first)."""
    least, ahead, out = np.inf, np.inf, []
    for i, j in itertools.combinations(range(len(pieces)), 2):
        gap, at = _closest(pieces[i].cubic, pieces[j].cubic)
        least = min(least, gap)
        worst = (gap, at)
        a, b = pieces[i].ahead, pieces[j].ahead
        if a is not None and b is not None:
            for x, y in zip(a, b, strict=True):
                later, where = _closest(x, y)
                ahead = min(ahead, later)
                if later < worst[0]:
                    worst = (later, where)
        if worst[0] < room:
            out.append((i, j, *worst))
    return least, ahead, out


def _kinematic(
    config: FleetSessionConfig,
    slot: int,
    previous_m: FloatArray,
    groups: list[FloatArray],
    decision: FleetSlotDecision,
    states: list[State],
) -> FleetSlotDecision:
    """Issue 21 for a fleet: each kinematic UAV's fit towards its separated point (reachable
    from its previous decided state, the end reachable, stopping included, and clear of the
    airspace: the single UAV's step, :func:`planner.online.decision.kinematic_plan`), then
    separation along the slot's pieces (:func:`piece_distance_m`, exact for the cubic
    pieces the samples are taken from: required) and along the rest of the planned
    trajectories to the ends (the lookahead: kept whenever it can be).

    Pieces too close are pushed apart: the targets of the two UAVs move away from each
    other along their relative position at their closest instant (this slot's or a later
    one's, when closer than :math:`(1 + \\mathrm{room}) d`), each
    by :data:`PUSH_GAIN` times the shortfall to that (a UAV without kinematics stays), and
    are fitted again, for :data:`PUSH_ROUNDS` rounds; without a lookahead kept, the round
    separated now whose rest comes least close is taken.  When the slot itself is still not
    separated, every kinematic UAV fits up to :data:`REPAIR_TARGETS` candidates and the
    separated combination of largest slot total is chosen (ties: the earlier).
    """
    d = config.min_separation_m
    association = decision.association
    k_uavs = len(config.uavs)

    def fit(k: int, target: FloatArray | None = None) -> _Piece:
        return _piece(
            config, slot, k, previous_m, groups, association, states[k], decision.uavs[k], target
        )

    pieces = [fit(k) for k in range(k_uavs)]
    targets = [p.breaking_point_m for p in decision.uavs]
    room = d * (1.0 + PUSH_ROOM)
    last_but_one = slot == config.slots - 1
    fallback: tuple[list[_Piece], float, float] | None = None
    for round_ in range(PUSH_ROUNDS + 1):
        least, ahead, close = _conflicts(pieces, d, room)
        if least >= d and ahead >= d:
            return _fleet_decision(slot, pieces, association, least)
        if least >= d and last_but_one:
            pass  # the rest is the last slot itself, fixed then: required
        elif least >= d and (fallback is None or ahead > fallback[2]):
            fallback = (list(pieces), least, ahead)  # separated now, the lookahead not kept
        if round_ == PUSH_ROUNDS:
            break
        moves = [np.zeros(2) for _ in range(k_uavs)]
        for i, j, gap, at in close:
            away = at / max(float(np.linalg.norm(at)), 1e-9)
            need = PUSH_GAIN * (room - gap)
            if states[i] is not None:
                moves[i] = moves[i] + need * away
            if states[j] is not None:
                moves[j] = moves[j] - need * away
        for k in range(k_uavs):
            if not moves[k].any():
                continue
            try:
                moved = fit(k, targets[k] + moves[k])
            except Infeasible:  # the moved target misses a minimum rate: keep the piece
                continue
            pieces[k], targets[k] = moved, targets[k] + moves[k]
    if fallback is not None:
        return _fleet_decision(slot, fallback[0], association, fallback[1])
    return _repair(config, slot, previous_m, groups, decision, states, pieces)


def _fleet_decision(
    slot: int, pieces: Sequence[_Piece], association: IntArray, least: float
) -> FleetSlotDecision:
    return FleetSlotDecision(slot, tuple(p.decision for p in pieces), association, float(least))


def _repair(
    config: FleetSessionConfig,
    slot: int,
    previous_m: FloatArray,
    groups: list[FloatArray],
    decision: FleetSlotDecision,
    states: list[State],
    pushed: list[_Piece],
) -> FleetSlotDecision:
    """The last resort of :func:`_kinematic`: candidates' fits, the separated combination of
    largest total (this slot's separation only)."""
    d = config.min_separation_m
    association = decision.association
    plain = _plain(config)
    options: list[list[_Piece]] = [[p] for p in pushed]
    for k, state in enumerate(states):
        if state is None or slot == config.slots:  # the last slot's fit ends at the end
            continue
        view = _served_packed(_pack(groups), association, k)
        pts, _ = _candidates(plain.uavs[k], slot, previous_m[k], decision.uavs[k], view)
        for point in pts[:REPAIR_TARGETS]:
            try:
                option = _piece(
                    config, slot, k, previous_m, groups, association, state, decision.uavs[k], point
                )
            except Infeasible:
                continue
            options[k].append(option)
    least = _pieces_least(options, slot == config.slots - 1)
    values = [np.array([x.decision.total_rate_bps_hz for x in opts]) for opts in options]
    total = functools.reduce(np.add.outer, values)
    total = np.where(least >= d, total, -np.inf)
    if not np.isfinite(total).any():
        i, j, gap = _closest_pair(pushed, slot == config.slots - 1)
        raise apart(config, slot, i, j, gap)
    pick = np.unravel_index(int(np.argmax(total)), total.shape)  # first of the largest
    chosen = [options[k][int(c)] for k, c in enumerate(pick)]
    return _fleet_decision(slot, chosen, association, float(least[pick]))


def _pieces_least(options: list[list[_Piece]], with_rest: bool = False) -> FloatArray:
    """``(C_0, ..., C_K-1)``: the least distance of any pair over the slot (and, with
    ``with_rest``, the rest of their planned trajectories) for every combination of the
    UAVs' options (:func:`piece_distance_m`)."""

    def gap(a: _Piece, b: _Piece) -> float:
        out = piece_distance_m(a.cubic, b.cubic)
        if with_rest and a.ahead is not None and b.ahead is not None:
            for x, y in zip(a.ahead, b.ahead, strict=True):
                out = min(out, piece_distance_m(x, y))
        return out

    k_uavs = len(options)
    least = np.full(tuple(len(o) for o in options), np.inf)
    for i, j in itertools.combinations(range(k_uavs), 2):
        table = np.array([[gap(a, b) for b in options[j]] for a in options[i]])
        shape = [1] * k_uavs
        shape[i], shape[j] = table.shape
        least = np.minimum(least, table.reshape(shape))
    return least


def _closest_pair(pieces: Sequence[_Piece], with_rest: bool) -> tuple[int, int, float]:
    """The closest pair of the pieces (and their rests) and their distance."""
    best = (0, 1, np.inf)
    for i, j in itertools.combinations(range(len(pieces)), 2):
        gap = float(_pieces_least([[pieces[i]], [pieces[j]]], with_rest).min())
        if gap < best[2]:
            best = (i, j, gap)
    return best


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
    dist = pair_distances(previous_m, points, ahead)
    if dist.min() >= d:
        return FleetSlotDecision(slot, own, association, _least(previous_m, points))
    if last:
        i, j = np.unravel_index(int(np.argmin(dist)), dist.shape)
        raise apart(config, slot, int(i), int(j), float(dist[i, j]))
    packed = _pack(groups)  # once for every UAV's candidates and decisions
    cands = [
        _candidates(uav, slot, previous_m[k], own[k], _served_packed(packed, association, k))
        for k, uav in enumerate(config.uavs)
    ]
    try:
        picks = joint_choice(config, slot, previous_m, ahead, cands)
    except SeparationInfeasible:
        if slot == config.slots - 1:
            raise  # the continuation is the last slot itself
        # No choice keeps the straight continuations apart: this slot's chords only.
        if pair_distances(previous_m, points, None).min() >= d:
            return FleetSlotDecision(slot, own, association, _least(previous_m, points))
        picks = joint_choice(config, slot, previous_m, None, cands)
    decisions = []
    for k, (uav, (pts, _)) in enumerate(zip(config.uavs, cands, strict=True)):
        point = pts[picks[k]]
        if picks[k] == 0:  # the UAV's own point: its decision unchanged
            decisions.append(own[k])
        else:
            decisions.append(
                _decision_at(
                    uav, slot, previous_m[k], point, _served_packed(packed, association, k)
                )
            )
    final = np.stack([x.breaking_point_m for x in decisions])
    return FleetSlotDecision(slot, tuple(decisions), association, _least(previous_m, final))


def _least(previous_m: FloatArray, points_m: FloatArray) -> float:
    return float(pair_distances(previous_m, points_m, None).min())


def _unit_circle(count: int, offset: float) -> FloatArray:
    angles = 2.0 * np.pi * (np.arange(count) + offset) / count
    return np.stack([np.cos(angles), np.sin(angles)], axis=1)


#: The candidates' rings (constants, built once): fractions of S_max and unit directions,
#: round the previous point and round the UAV's own point.
_RING_FRACTIONS = np.array(RING_FRACTIONS)[:, None, None]
_RING = _unit_circle(RING_ANGLES, 0.0)[None]
_NEAR_FRACTIONS = np.array(NEAR_FRACTIONS)[:, None, None]
_NEAR = _unit_circle(NEAR_ANGLES, 0.5)[None]


def _candidates(
    uav: OnlineConfig,
    slot: int,
    previous_m: FloatArray,
    own: SlotDecision,
    served: Packed,
) -> tuple[FloatArray, FloatArray]:
    """UAV's candidate points ``(C, 2)`` (its own point first) and their slot values ``(C,)``,
    best first after the own point; only reachable points meeting the minimum rates."""
    step = uav.max_step_m
    remaining = uav.slots - slot + 1
    onward = previous_m + (uav.end_m - previous_m) / remaining  # the straight continuation
    pts = np.vstack(
        [
            previous_m[None],
            previous_m + (_RING_FRACTIONS * step * _RING).reshape(-1, 2),
            own.breaking_point_m + (_NEAR_FRACTIONS * step * _NEAR).reshape(-1, 2),
        ]
    )
    centres = [previous_m]
    radii = [step]
    if uav.reachability:
        centres.append(uav.end_m)
        radii.append(step * (uav.slots - slot))
    for _ in range(3):  # alternate radial projections onto the disks (inside afterwards)
        moved = False
        for centre, radius in zip(centres, radii, strict=True):
            off = pts - centre
            dist = np.hypot(off[:, 0], off[:, 1])
            outside = dist > radius
            if outside.any():  # else the projection leaves every point where it is
                scale = radius * (1.0 - 1e-12) / np.maximum(dist, 1e-300)
                pts = np.where(outside[:, None], centre + off * scale[:, None], pts)
                moved = True
        if not moved:  # a pass that moves nothing is followed by ones that move nothing
            break
    inside = np.ones(len(pts), dtype=bool)
    for centre, radius in zip(centres, radii, strict=True):
        inside &= np.hypot(*(pts - centre).T) <= radius
    pts = pts[inside]
    if uav.airspace is not None and len(pts):  # the single UAV's rule: allowed, end reachable
        pts = pts[airspace_allowed(uav, slot, previous_m, pts)]
    # One evaluation of the candidates, the own point and the continuation (row by row).
    scored = _score(uav)(_gains(uav, np.vstack([pts, own.breaking_point_m, onward]), served))
    values, own_value, onward_value = scored[:-2], float(scored[-2]), float(scored[-1])
    keep = np.isfinite(values)
    pts, values = pts[keep], values[keep]
    order = np.argsort(-values, kind="stable")[: MAX_CANDIDATES - 2]
    if uav.policy == "receding":  # the receding step first among equals: kept when it can be
        own_value = max(own_value, float(values.max()) if len(values) else own_value)
    # The straight continuation stays a candidate whatever its value: a choice whose
    # continuations are apart keeps one for the next slot too (the rest of them).
    if uav.airspace is not None and not airspace_allowed(uav, slot, previous_m, onward[None])[0]:
        onward_value = -np.inf
    extra = [onward[None]] if np.isfinite(onward_value) else []
    return (
        np.vstack([own.breaking_point_m[None], *extra, pts[order]]),
        np.concatenate([[own_value], [onward_value] if extra else [], values[order]]),
    )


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
    served: Packed,
) -> SlotDecision:
    """UAV's decision at a given point: its exact power over its groups there."""
    gains = _gains(uav, point_m, served)
    power_w, feasible = point_power(gains, uav.min_rate_bps_hz, uav.max_power_w)
    assert feasible  # candidates are scored finite (feasible) only
    energy = slot_energy_j(uav.propulsion, previous_m, point_m, uav.slot_duration_s)
    clearance = None
    if uav.airspace is not None:
        from planner.airspace.zones import path_clearance_m

        clearance = path_clearance_m(uav.airspace, np.stack([previous_m, point_m]))
    return SlotDecision(
        slot=slot,
        breaking_point_m=np.asarray(point_m, dtype=np.float64),
        power_w=power_w,
        rates_bps_hz=rates_bps_hz(gains, power_w),
        airspace_clearance_m=clearance,
        propulsion_power_w=energy / uav.slot_duration_s,
        propulsion_energy_j=energy,
    )


def fleet_slot_json(
    request: Any,
    slot: int,
    previous_m: Sequence[Sequence[float]],
    users: Sequence[Sequence[Sequence[float]]],
    previous_association: Sequence[str] | None,
    previous_velocity_mps: Sequence[Sequence[float] | None] | None = None,
    previous_accel_mps2: Sequence[Sequence[float] | None] | None = None,
) -> dict[str, Any]:
    """:func:`decide_fleet` from plain data (a stored fleet session request, the previous
    points, the users per group, the previous association by UAV name and, with kinematics,
    the previous velocities and accelerations per UAV): the slot answer's fleet fields
    (/work/wt/CONTRACTS.md, "Sessions"); with kinematics each UAV's ``velocity_mps`` and
    ``trajectory`` (issue 21), with an airspace its ``airspace_clearance_m``."""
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
        previous_velocity_mps,  # type: ignore[arg-type]
        previous_accel_mps2,  # type: ignore[arg-type]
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
                **_uav_extras(d),
            }
            for name, d in zip(names, decision.uavs, strict=True)
        ],
        "association": [names[k] for k in decision.association],
        "rates_bps_hz": [float(v) for v in decision.rates_bps_hz],
        "slot_rate_bps_hz": decision.total_rate_bps_hz,
        "min_separation_m": decision.min_separation_m,
        "end_miss_m": float(decision.end_miss_m),
    }


def _uav_extras(decision: SlotDecision) -> dict[str, Any]:
    """A UAV's issue 21 and issue 9 fields, only where it has kinematics or an airspace."""
    out: dict[str, Any] = {}
    if decision.velocity_mps is not None and decision.trajectory is not None:
        out["velocity_mps"] = [float(v) for v in decision.velocity_mps]
        out["trajectory"] = decision.trajectory.to_dict()
    if decision.airspace_clearance_m is not None:
        out["airspace_clearance_m"] = float(decision.airspace_clearance_m)
    return out
