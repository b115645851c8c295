"""A fleet flight's coordinator: K single-vehicle flights released slot by slot, or held.

Each UAV of a fleet is flown by its own :class:`~mavlink_bridge.flight.FlightController`
(through :class:`~mavlink_bridge.flight.GuidedFlight`), unchanged.  This sans-IO state
machine sits in front of them: events in (a UAV's decision for a slot, a member's state
change), commands out (:class:`SendTarget`: hand the decision to that UAV's flight;
:class:`HoldVehicle`: hold that vehicle where it is), the clock passed in.  Every
transition is here.

* A slot is released only when every UAV's decision for it is in, and only after every
  pair of the UAVs' next segments (previous target -> next target, both flown at constant
  speed over the slot) keeps at least ``min_separation_m`` apart
  (:func:`segment_min_distance_m`, closed form).  A violation releases none of them and
  holds every vehicle; the reason names the pair.
* A failsafe of one member (``link_lost``, ``overridden``, ``stalled``, ``failed``, or an
  abort that is not the fleet's own) holds every other vehicle where it is; nothing more
  is released.
* No slot is released before every member has left ``preparing`` (every vehicle at its
  q[0]): a vehicle still on its hop is never flown past by one that already flies slots.
* The transits no slot check sees, the hops from where each vehicle is to its q[0] and the
  finish legs (``rtl``: the way home), are checked before anything is armed
  (:func:`transit_conflict`): their start times differ (each climb takes its own time, each
  vehicle reaches its end at its own moment), so no timing is assumed: any two paths
  (polylines) must keep ``min_separation_m`` *as sets of points*, which holds whenever
  each vehicle flies along its own path, at any speed, lagging or holding on it.
* The vehicles' real positions (:meth:`FleetCoordinator.observe`, every look of the
  driver): two vehicles closer than ``min_separation_m``, or predicted to come closer on
  their way to their current targets (each straight from where it is at its commanded
  speed, then holding there: :class:`MemberMotion`, :func:`motion_min_distance_m`), hold
  every vehicle; the reason names the pair and the distance.

States (:class:`FleetState`): ``flying`` (releasing), ``holding`` (held: terminal for the
coordinator, the reason says why), ``done`` (every slot released), ``aborted`` (the
operator took the fleet back: nothing more is released, nothing held by the coordinator).
"""

from __future__ import annotations

import enum
import itertools
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from mavlink_bridge.errors import BridgeInputError

__all__ = [
    "FAILSAFE_STATES",
    "FleetCommand",
    "FleetCoordinator",
    "FleetState",
    "HoldVehicle",
    "MemberMotion",
    "SendTarget",
    "aggregate_state",
    "motion_min_distance_m",
    "polyline_min_distance_m",
    "segment_min_distance_m",
    "transit_conflict",
]

Point = tuple[float, float]
Knot = tuple[float, Point]  # (time, [east, north] m)

#: Member states that hold the rest of the fleet.
FAILSAFE_STATES = frozenset({"link_lost", "overridden", "stalled", "failed", "aborted"})
_TERMINAL = frozenset({"done", "aborted", "failed", "overridden"})
#: Best to worst: the fleet's state is the worst of its members' (``holding`` above all
#: but a failure the pilot or the vehicle caused).
_RANK = ("done", "finishing", "flying", "ready", "waiting", "preparing", "aborted",
         "holding", "stalled", "link_lost", "overridden", "failed")  # fmt: skip


class FleetState(enum.StrEnum):
    """Where the coordinator is."""

    FLYING = "flying"
    HOLDING = "holding"
    DONE = "done"
    ABORTED = "aborted"


@dataclass(frozen=True)
class SendTarget:
    """Hand slot ``slot``'s decision (``payload``: whatever came with it) to ``uav``'s flight."""

    uav: str
    slot: int
    target_m: Point
    payload: Any = None


@dataclass(frozen=True)
class HoldVehicle:
    """Hold ``uav``'s vehicle where it is (``reason``: why, naming the cause)."""

    uav: str
    reason: str


FleetCommand = SendTarget | HoldVehicle


def segment_min_distance_m(a0: Point, a1: Point, b0: Point, b1: Point) -> float:
    r"""Least distance between two vehicles flying ``a0 -> a1`` and ``b0 -> b1`` in one slot.

    Both at constant speed over the same interval: the relative position is linear in
    the slot's fraction :math:`t \in [0, 1]`,

    .. math:: d(t) = \lVert r_0 + t\,(r_1 - r_0) \rVert,\quad r_0 = a_0 - b_0,\ r_1 = a_1 - b_1,

    least at :math:`t^* = \mathrm{clip}(-r_0 \cdot w / \lVert w \rVert^2, 0, 1)`,
    :math:`w = r_1 - r_0`.
    """
    r0x, r0y = a0[0] - b0[0], a0[1] - b0[1]
    wx, wy = (a1[0] - b1[0]) - r0x, (a1[1] - b1[1]) - r0y
    ww = wx * wx + wy * wy
    t = 0.0 if ww == 0.0 else min(max(-(r0x * wx + r0y * wy) / ww, 0.0), 1.0)
    return math.hypot(r0x + t * wx, r0y + t * wy)


def _point_segment_m(p: Point, a: Point, b: Point) -> float:
    """Least distance from ``p`` to the segment ``a``-``b``."""
    wx, wy = b[0] - a[0], b[1] - a[1]
    ww = wx * wx + wy * wy
    t = 0.0 if ww == 0.0 else min(max(((p[0] - a[0]) * wx + (p[1] - a[1]) * wy) / ww, 0.0), 1.0)
    return math.hypot(p[0] - a[0] - t * wx, p[1] - a[1] - t * wy)


def _segments_m(a0: Point, a1: Point, b0: Point, b1: Point) -> float:
    """Least distance between the point sets of two segments (no timing)."""
    def cross(o: Point, p: Point, q: Point) -> float:
        return (p[0] - o[0]) * (q[1] - o[1]) - (p[1] - o[1]) * (q[0] - o[0])

    d1, d2 = cross(b0, b1, a0), cross(b0, b1, a1)
    d3, d4 = cross(a0, a1, b0), cross(a0, a1, b1)
    if ((d1 > 0 > d2) or (d1 < 0 < d2)) and ((d3 > 0 > d4) or (d3 < 0 < d4)):
        return 0.0  # they cross
    return min(
        _point_segment_m(a0, b0, b1), _point_segment_m(a1, b0, b1),
        _point_segment_m(b0, a0, a1), _point_segment_m(b1, a0, a1),
    )  # fmt: skip


def polyline_min_distance_m(a: Sequence[Point], b: Sequence[Point]) -> float:
    """Least distance between two paths as point sets (a path of one point is that point)."""
    if not a or not b:
        raise BridgeInputError("path", "a path has at least one point")
    sa = list(itertools.pairwise(a)) or [(a[0], a[0])]
    sb = list(itertools.pairwise(b)) or [(b[0], b[0])]
    return min(_segments_m(p0, p1, q0, q1) for p0, p1 in sa for q0, q1 in sb)


def transit_conflict(
    paths: Mapping[str, Sequence[Point]], min_separation_m: float
) -> tuple[float, str, str] | None:
    """The closest pair of paths closer than ``min_separation_m`` (distance, a, b), or None.

    Timing-free (see the module): the hops to q[0], or the finish legs, of a fleet.
    """
    worst: tuple[float, str, str] | None = None
    names = list(paths)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            d = polyline_min_distance_m(paths[a], paths[b])
            if d < min_separation_m * (1 - 1e-9) and (worst is None or d < worst[0]):
                worst = (d, a, b)
    return worst


def _at(knots: Sequence[Knot], t: float) -> Point:
    """Where a piecewise-linear motion is at ``t`` (held before its first and after its last)."""
    if t <= knots[0][0]:
        return knots[0][1]
    for (t0, p0), (t1, p1) in itertools.pairwise(knots):
        if t <= t1:
            s = 0.0 if t1 <= t0 else (t - t0) / (t1 - t0)
            return (p0[0] + s * (p1[0] - p0[0]), p0[1] + s * (p1[1] - p0[1]))
    return knots[-1][1]


def motion_min_distance_m(a: Sequence[Knot], b: Sequence[Knot]) -> float:
    """Least distance between two timed piecewise-linear motions (exact, closed form).

    Each is ``[(t, point), ...]`` in increasing time, standing at its first point before
    and at its last point after; between two consecutive knots of either, both move
    linearly, so each interval is :func:`segment_min_distance_m`.
    """
    if not a or not b:
        raise BridgeInputError("motion", "a motion has at least one knot")
    times = sorted({t for t, _ in a} | {t for t, _ in b})
    if len(times) == 1:
        return math.dist(_at(a, times[0]), _at(b, times[0]))
    return min(
        segment_min_distance_m(_at(a, t0), _at(a, t1), _at(b, t0), _at(b, t1))
        for t0, t1 in itertools.pairwise(times)
    )


@dataclass(frozen=True)
class MemberMotion:
    """A vehicle as its telemetry shows it, and where it is going.

    ``position_m`` its last reported position, ``target_m`` the target it was last sent
    (None: none), ``speed_mps`` the speed it was sent with (any unit shared by the fleet:
    only the ratios matter).  Predicted: straight from the position to the target at that
    speed, then holding there (:meth:`knots`).
    """

    position_m: Point
    target_m: Point | None = None
    speed_mps: float | None = None

    def knots(self) -> list[Knot]:
        """The predicted motion, from now (t = 0)."""
        here = (float(self.position_m[0]), float(self.position_m[1]))
        if self.target_m is None or not self.speed_mps or self.speed_mps <= 0:
            return [(0.0, here)]
        there = (float(self.target_m[0]), float(self.target_m[1]))
        return [(0.0, here), (math.dist(here, there) / self.speed_mps, there)]


def aggregate_state(states: Iterable[str], holding: bool = False) -> str:
    """The fleet's ``state``: the worst of its members' (``holding`` when the fleet holds
    and no member is worse)."""
    ranked = [*states, *(["holding"] if holding else [])]
    known = [s for s in ranked if s in _RANK]
    if not known:
        return "preparing"
    return max(known, key=_RANK.index)


@dataclass
class FleetCoordinator:
    """Separation and failsafes of one fleet flight (sans-IO).

    Parameters
    ----------
    starts_m : mapping of str to (float, float)
        Each UAV's q[0], [east, north] m, in the fleet's order.
    min_separation_m : float
        The fleet's d: no two next segments may come closer.
    slots : int
        N: the slot of the last decision.
    """

    starts_m: Mapping[str, Point]
    min_separation_m: float
    slots: int
    state: FleetState = FleetState.FLYING
    reason: str | None = None
    held_at: float | None = None
    released: int = 0  # the last slot released to every UAV
    min_distance_m: float | None = None  # least checked segment distance so far
    min_flown_m: float | None = None  # least distance between two reported positions
    _last: dict[str, Point] = field(default_factory=dict)
    _pending: dict[int, dict[str, tuple[Point, Any]]] = field(default_factory=dict)
    _states: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.starts_m) < 1:
            raise BridgeInputError("starts_m", "a fleet has at least one UAV")
        if not self.min_separation_m > 0:
            raise BridgeInputError(
                "min_separation_m", f"must be > 0, got {self.min_separation_m!r}"
            )
        self.names = tuple(self.starts_m)
        self._last = {k: (float(v[0]), float(v[1])) for k, v in self.starts_m.items()}

    # -- events ------------------------------------------------------------------
    def decide(
        self, uav: str, slot: int, target_m: Point, now: float, payload: Any = None
    ) -> list[FleetCommand]:
        """UAV ``uav``'s decision for slot ``slot``; the commands it releases (maybe none).

        Idempotent per (uav, slot); a slot is released once all UAVs' decisions are in
        and in slot order.
        """
        if uav not in self._last:
            raise BridgeInputError("uav", f"not in the fleet: {uav!r}")
        if not 1 <= slot <= self.slots:
            raise BridgeInputError("slot", f"must be in 1..{self.slots}, got {slot!r}")
        if self.state is not FleetState.FLYING or slot <= self.released:
            return []
        point = (float(target_m[0]), float(target_m[1]))
        self._pending.setdefault(slot, {}).setdefault(uav, (point, payload))
        return self._drain(now)

    @property
    def ready(self) -> bool:
        """Every member has left ``preparing`` (each vehicle at its q[0]): slots may go."""
        return all(self._states.get(uav, "preparing") != "preparing" for uav in self.names)

    def _drain(self, now: float) -> list[FleetCommand]:
        out: list[FleetCommand] = []
        while (
            self.state is FleetState.FLYING
            and self.ready
            and len(self._pending.get(self.released + 1, {})) == len(self.names)
        ):
            out += self._release(self.released + 1, now)
        return out

    def member(self, uav: str, state: str, reason: str | None, now: float) -> list[FleetCommand]:
        """Member ``uav``'s flight entered ``state``: a failsafe holds the others."""
        if uav not in self._last:
            raise BridgeInputError("uav", f"not in the fleet: {uav!r}")
        self._states[uav] = state
        if state not in FAILSAFE_STATES:
            return self._drain(now)  # the last vehicle at its q[0] releases what waited
        if self.state not in (FleetState.FLYING, FleetState.DONE):
            return []
        why = f"{uav} {state}" + (f" ({reason})" if reason else "")
        out = self._hold(f"{why}: holding the others where they are", now, skip=uav)
        if state == "link_lost":  # it must not fly on alone when the link comes back
            out.append(HoldVehicle(uav, self.reason or why))
        return out

    def observe(self, motions: Mapping[str, MemberMotion], now: float) -> list[FleetCommand]:
        """The members' telemetry: too close now, or predicted too close, holds every vehicle.

        ``motions``: the members whose position is known.  Looked at while the fleet flies
        (and after its last slot: the last segments and the finish), not once it holds.
        """
        if self.state not in (FleetState.FLYING, FleetState.DONE):
            return []
        known = [u for u in self.names if u in motions]
        worst: tuple[float, float, str, str] | None = None  # (now, predicted, a, b)
        for i, a in enumerate(known):
            for b in known[i + 1 :]:
                ma, mb = motions[a], motions[b]
                here = math.dist(ma.position_m, mb.position_m)
                ahead = motion_min_distance_m(ma.knots(), mb.knots())
                if worst is None or min(here, ahead) < min(worst[0], worst[1]):
                    worst = (here, ahead, a, b)
                if self.min_flown_m is None or here < self.min_flown_m:
                    self.min_flown_m = here
        if worst is None:
            return []
        here, ahead, a, b = worst
        d = self.min_separation_m * (1 - 1e-9)
        if here < d:
            why = f"{a} and {b} are {here:.2f} m apart"
        elif ahead < d:
            why = (
                f"{a} and {b} ({here:.2f} m apart) would come within {ahead:.2f} m on their "
                "way to their targets (lagging behind the plan)"
            )
        else:
            return []
        return self._hold(
            f"separation (flown): {why} (min_separation_m {self.min_separation_m:g}); "
            "holding every vehicle",
            now,
        )

    def abort(self, reason: str, now: float) -> list[FleetCommand]:
        """The operator takes every vehicle back (the service aborts each member itself)."""
        if self.state is not FleetState.HOLDING:
            self.state, self.reason, self.held_at = FleetState.ABORTED, reason, now
        self._pending.clear()
        return []

    # -- transitions -----------------------------------------------------------------
    def _release(self, slot: int, now: float) -> list[FleetCommand]:
        decided = self._pending.pop(slot)
        worst: tuple[float, str, str] | None = None
        for i, a in enumerate(self.names):
            for b in self.names[i + 1 :]:
                d = segment_min_distance_m(
                    self._last[a], decided[a][0], self._last[b], decided[b][0]
                )
                if worst is None or d < worst[0]:
                    worst = (d, a, b)
        if worst is not None:
            d, a, b = worst
            self.min_distance_m = d if self.min_distance_m is None else min(self.min_distance_m, d)
            if d < self.min_separation_m * (1 - 1e-9):
                return self._hold(
                    f"separation: {a} and {b} would come within {d:.2f} m of each other in "
                    f"slot {slot} (min_separation_m {self.min_separation_m:g}); no target of "
                    "that slot was sent",
                    now,
                )
        self.released = slot
        out: list[FleetCommand] = []
        for uav in self.names:
            point, payload = decided[uav]
            self._last[uav] = point
            out.append(SendTarget(uav, slot, point, payload))
        if slot >= self.slots:
            self.state = FleetState.DONE
        return out

    def _hold(self, reason: str, now: float, skip: str | None = None) -> list[FleetCommand]:
        self.state, self.reason, self.held_at = FleetState.HOLDING, reason, now
        self._pending.clear()
        return [
            HoldVehicle(uav, reason)
            for uav in self.names
            if uav != skip and self._states.get(uav) not in _TERMINAL
        ]

    def view(self) -> dict[str, Any]:
        """The coordinator's part of the fleet flight's view."""
        return {
            "coordinator": str(self.state),
            "reason": self.reason,
            "released_slot": self.released,
            "min_segment_distance_m": self.min_distance_m,
            "min_flown_distance_m": self.min_flown_m,
        }
