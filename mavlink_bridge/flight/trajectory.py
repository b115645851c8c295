"""Trajectory guidance: a planned trajectory streamed as position, velocity, acceleration.

With ``guidance="trajectory"`` a live flight does not send one position
target per slot (which ArduCopter treats as a place to stop) but a stream of
``SET_POSITION_TARGET_GLOBAL_INT`` in frame 6 with type_mask 3072 (position,
velocity and acceleration; yaw and yaw rate ignored) at ``setpoint_rate_hz``
(vehicle time), sampled from each slot's planned trajectory segment on its
schedule: slot n's segment covers plan time (n-1) tau .. n tau, plan time
being ``(now - t1) * speedup`` (t1: slot 1's decision).

What is streamed is the *commanded state* (p, v, a) of :class:`SetpointStream`,
a tracker of the reference:

* on schedule, the reference is the decided segment at the plan time and the
  commanded state *is* the plan (its samples, with their velocity and
  acceleration as feed-forward) as long as it is within 10 cm and 0.1 m/s of
  it and the step passes :func:`check_setpoint`; otherwise a tracker brings it
  back (below);
* when the next decision is late (the plan time is past the last decided
  segment by more than 15 % of a slot -- what the issue counts as on time --
  or :data:`LATE_GRACE_S`, 1 vehicle s, if less: until then the state coasts on
  the planned end velocity, where the next segment starts), the reference is
  a stop: the commanded state brakes to a hover at no more than A (and J)
  from where it was;
* a late decision's segment is then joined *from the commanded state* (where
  the vehicle is): the tracker closes the gap with a square-root shaped
  velocity (it can always stop within A/2), limited by V_max, A and J; a
  decision whose slot has entirely passed is flown as a point to stop at.

Every setpoint is checked against V_max, A and J *from the last commanded
one* (:func:`check_setpoint`) before it goes out; a failing check is never
sent (the controller fails the flight and holds).  Pure functions and a
sans-IO object: the controller (:mod:`mavlink_bridge.flight.controller`)
owns the clock and the link.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from mavlink_bridge.codec import Message, mavlink
from mavlink_bridge.errors import BridgeInputError

__all__ = [
    "TRAJECTORY_TYPE_MASK",
    "Limits",
    "Segment",
    "Setpoint",
    "SetpointStream",
    "check_segment",
    "check_setpoint",
    "clip_norm",
    "trajectory_target",
]

TRAJECTORY_TYPE_MASK = 3072  # 0x0C00: position, velocity, acceleration; yaw, yaw rate ignored
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
# Tracker gains (1/s): position error -> velocity, velocity error -> acceleration.
POSITION_GAIN = 1.0
VELOCITY_GAIN = 2.0
LATE_GRACE_S = 1.0  # vehicle seconds of coasting before a missing decision is late
LATE_GRACE_FRACTION = 0.15  # ... and at most this fraction of a slot (the on time)
LOCK_M = 0.1  # within this of the plan (and LOCK_MPS of its velocity) the plan is sent as is
LOCK_MPS = 0.1
BRAKE_RADIUS_M = 2.0  # past a segment's end within this of it: brake; farther: fly to it
HOVER_SPEED_MPS = 0.02  # below this speed and HOVER_ACCEL_MPS2 the brake has stopped
HOVER_ACCEL_MPS2 = 0.05
REL_TOL = 1e-6  # relative tolerance of the limit checks (rounding of sampled data)
ABS_TOL = 1e-9

Vec = tuple[float, float]


def _norm(v: Vec) -> float:
    return math.hypot(v[0], v[1])


def _sub(a: Vec, b: Vec) -> Vec:
    return a[0] - b[0], a[1] - b[1]


def _add(a: Vec, b: Vec) -> Vec:
    return a[0] + b[0], a[1] + b[1]


def _scale(a: Vec, k: float) -> Vec:
    return a[0] * k, a[1] * k


def _clip(v: Vec, limit: float) -> Vec:
    n = _norm(v)
    return v if n <= limit or n == 0 else _scale(v, limit / n)


def clip_norm(v: Vec, limit: float) -> Vec:
    """``v`` scaled down to a norm of at most ``limit``."""
    return _clip(v, limit)


@dataclass(frozen=True)
class Limits:
    """The plan's kinematic limits: V_max (m/s), A (m/s^2), J (m/s^3, or None)."""

    max_speed_mps: float
    max_accel_mps2: float
    max_jerk_mps3: float | None = None


@dataclass(frozen=True)
class Setpoint:
    """One commanded state at plan time ``t_s`` (vehicle seconds since slot 1's decision)."""

    t_s: float
    position_m: Vec
    velocity_mps: Vec
    acceleration_mps2: Vec

    def to_json(self) -> list[float]:
        p, v, a = self.position_m, self.velocity_mps, self.acceleration_mps2
        return [self.t_s, p[0], p[1], v[0], v[1], a[0], a[1]]

    @classmethod
    def from_json(cls, row: list[float]) -> Setpoint:
        return cls(row[0], (row[1], row[2]), (row[3], row[4]), (row[5], row[6]))


def _rows(value: Any, name: str, count: int | None) -> list[Vec]:
    if not isinstance(value, list) or not value or (count is not None and len(value) != count):
        expected = "a non-empty list" if count is None else f"{count} rows"
        raise BridgeInputError(name, f"must be {expected} of [east, north]")
    out: list[Vec] = []
    for k, row in enumerate(value):
        if (
            not isinstance(row, (list, tuple))
            or len(row) != 2
            or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                for x in row
            )
        ):
            raise BridgeInputError(f"{name}[{k}]", "must be a finite [east, north] pair")
        out.append((float(row[0]), float(row[1])))
    return out


@dataclass(frozen=True)
class Segment:
    """One slot's planned trajectory: samples every ``dt_s`` from plan time ``t0_s``.

    ``position_m``, ``velocity_mps`` and ``acceleration_mps2`` are [east,
    north] rows (the slot answer's ``trajectory``, or the slot's rows of an
    offline plan's ``trajectory``).
    """

    t0_s: float
    dt_s: float
    position_m: tuple[Vec, ...]
    velocity_mps: tuple[Vec, ...]
    acceleration_mps2: tuple[Vec, ...]

    @classmethod
    def from_json(cls, data: Any, t0_s: float) -> Segment:
        """A segment from ``{"dt_s", "position_m", "velocity_mps", "acceleration_mps2"}``.

        Raises
        ------
        BridgeInputError
            A missing or malformed field (named).
        """
        if not isinstance(data, dict):
            raise BridgeInputError("trajectory", "must be an object with dt_s and samples")
        dt = data.get("dt_s")
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not dt > 0:
            raise BridgeInputError("trajectory.dt_s", f"must be a number > 0, got {dt!r}")
        position = _rows(data.get("position_m"), "trajectory.position_m", None)
        if len(position) < 2:
            raise BridgeInputError("trajectory.position_m", "must have at least 2 samples")
        velocity = _rows(data.get("velocity_mps"), "trajectory.velocity_mps", len(position))
        accel = _rows(data.get("acceleration_mps2"), "trajectory.acceleration_mps2", len(position))
        return cls(float(t0_s), float(dt), tuple(position), tuple(velocity), tuple(accel))

    def to_json(self) -> dict[str, Any]:
        return {
            "t0_s": self.t0_s,
            "dt_s": self.dt_s,
            "position_m": [list(p) for p in self.position_m],
            "velocity_mps": [list(v) for v in self.velocity_mps],
            "acceleration_mps2": [list(a) for a in self.acceleration_mps2],
        }

    @classmethod
    def restore(cls, data: dict[str, Any]) -> Segment:
        return cls.from_json(data, data["t0_s"])

    @property
    def end_s(self) -> float:
        return self.t0_s + self.dt_s * (len(self.position_m) - 1)

    def sample(self, t_s: float) -> Setpoint:
        """The state at plan time ``t_s`` (clamped to the segment).

        Position: the cubic Hermite between the two samples around ``t_s``
        (their positions and velocities); velocity and acceleration linear.
        """
        last = len(self.position_m) - 1
        u = min(max((t_s - self.t0_s) / self.dt_s, 0.0), float(last))
        k = min(int(u), last - 1)
        s = u - k
        h = self.dt_s
        p0, p1 = self.position_m[k], self.position_m[k + 1]
        v0, v1 = self.velocity_mps[k], self.velocity_mps[k + 1]
        a0, a1 = self.acceleration_mps2[k], self.acceleration_mps2[k + 1]
        h00 = 2 * s**3 - 3 * s**2 + 1
        h10 = s**3 - 2 * s**2 + s
        h01 = -2 * s**3 + 3 * s**2
        h11 = s**3 - s**2
        p = tuple(h00 * p0[i] + h10 * h * v0[i] + h01 * p1[i] + h11 * h * v1[i] for i in (0, 1))
        v = tuple(v0[i] + s * (v1[i] - v0[i]) for i in (0, 1))
        a = tuple(a0[i] + s * (a1[i] - a0[i]) for i in (0, 1))
        return Setpoint(self.t0_s + u * h, (p[0], p[1]), (v[0], v[1]), (a[0], a[1]))


def _over(value: float, limit: float) -> bool:
    return value > limit * (1 + REL_TOL) + ABS_TOL


def check_segment(
    segment: Segment, limits: Limits, end_m: Vec, slot_duration_s: float
) -> str | None:
    """Why ``segment`` must not be flown (None: it may).

    It must span one slot (``dt_s`` * samples = tau), end at the decided
    breaking point ``end_m`` (within 1 cm) and keep every sample within
    V_max and A, and the acceleration's change between samples within J.
    """
    span = segment.end_s - segment.t0_s
    if abs(span - slot_duration_s) > 1e-6 * max(slot_duration_s, 1.0):
        return f"trajectory spans {span:g} s, not one slot ({slot_duration_s:g} s)"
    gap = math.dist(segment.position_m[-1], end_m)
    if gap > 0.01:
        return f"trajectory ends {gap:.3f} m from the decided breaking point"
    for k, (v, a) in enumerate(zip(segment.velocity_mps, segment.acceleration_mps2, strict=True)):
        if _over(_norm(v), limits.max_speed_mps):
            return f"trajectory sample {k}: speed {_norm(v):.3f} m/s above {limits.max_speed_mps:g}"
        if _over(_norm(a), limits.max_accel_mps2):
            return (
                f"trajectory sample {k}: acceleration {_norm(a):.3f} m/s^2 above "
                f"{limits.max_accel_mps2:g}"
            )
        if k and limits.max_jerk_mps3 is not None:
            jerk = _norm(_sub(a, segment.acceleration_mps2[k - 1])) / segment.dt_s
            if _over(jerk, limits.max_jerk_mps3):
                return (
                    f"trajectory sample {k}: jerk {jerk:.3f} m/s^3 above {limits.max_jerk_mps3:g}"
                )
    return None


def check_setpoint(prev: Setpoint | None, nxt: Setpoint, limits: Limits) -> str | None:
    """Why ``nxt`` must not be sent after ``prev`` (None: it may).

    ``nxt`` itself within V_max and A; from ``prev``: the velocity changes by
    at most A dt, the acceleration by at most J dt, the position moves by at
    most V_max dt and as the two velocities say (trapezoid, within
    A dt^2 / 2 + 5 cm): a setpoint that jumps is refused.
    """
    speed, accel = _norm(nxt.velocity_mps), _norm(nxt.acceleration_mps2)
    if _over(speed, limits.max_speed_mps):
        return f"setpoint speed {speed:.3f} m/s above V_max {limits.max_speed_mps:g}"
    if _over(accel, limits.max_accel_mps2):
        return f"setpoint acceleration {accel:.3f} m/s^2 above A {limits.max_accel_mps2:g}"
    if prev is None:
        return None
    dt = nxt.t_s - prev.t_s
    if dt <= 0:
        return f"setpoint time {nxt.t_s:g} s not after the last one ({prev.t_s:g} s)"
    dv = _norm(_sub(nxt.velocity_mps, prev.velocity_mps))
    if _over(dv, limits.max_accel_mps2 * dt):
        return (
            f"setpoint velocity changes at {dv / dt:.3f} m/s^2, above A {limits.max_accel_mps2:g}"
        )
    if limits.max_jerk_mps3 is not None:
        da = _norm(_sub(nxt.acceleration_mps2, prev.acceleration_mps2))
        if _over(da, limits.max_jerk_mps3 * dt):
            return f"setpoint jerk {da / dt:.3f} m/s^3 above J {limits.max_jerk_mps3:g}"
    step = _sub(nxt.position_m, prev.position_m)
    if _over(_norm(step), limits.max_speed_mps * dt):
        return f"setpoint moves at {_norm(step) / dt:.3f} m/s, above V_max {limits.max_speed_mps:g}"
    expected = _scale(_add(prev.velocity_mps, nxt.velocity_mps), dt / 2)
    jump = _norm(_sub(step, expected))
    if jump > limits.max_accel_mps2 * dt * dt / 2 + 0.05:
        return f"setpoint position jumps {jump:.3f} m from its velocities"
    return None


class SetpointStream:
    """The commanded state of a trajectory-guided flight (sans-IO).

    Parameters
    ----------
    limits : Limits
    slot_duration_s : float
        tau, vehicle seconds.
    """

    def __init__(self, limits: Limits, slot_duration_s: float) -> None:
        self.limits = limits
        self.tau = slot_duration_s
        self.segments: dict[int, Segment] = {}
        self.points: dict[int, Vec] = {}  # decided slots without a trajectory: points to stop at
        self.last: Setpoint | None = None  # the last commanded (sent) setpoint
        self._after_end: dict[int, str] = {}  # slot -> "brake" | "point" past its segment
        # Past a segment's end the next decision counts as late after this much vehicle
        # time (a decision made at its due time still arrives a little after it).
        self.grace_s = min(LATE_GRACE_S, LATE_GRACE_FRACTION * slot_duration_s)

    def begin(self, t_s: float, position_m: Vec, velocity_mps: Vec = (0.0, 0.0)) -> None:
        """Start (or restart) at ``position_m`` moving at ``velocity_mps`` (the vehicle's)."""
        self.last = Setpoint(t_s, position_m, velocity_mps, (0.0, 0.0))

    def decide(self, slot: int, end_m: Vec, segment: Segment | None, t_s: float | None) -> None:
        """Slot ``slot`` decided at plan time ``t_s``: its segment, or a point to stop at.

        Without a segment, or when the segment's whole window has passed
        (``t_s`` after its end), the slot is flown to ``end_m`` and stopped there.
        """
        if segment is None or (t_s is not None and t_s >= segment.end_s):
            self.points[slot] = end_m
        else:
            self.segments[slot] = segment

    def _reference(self, t_s: float, latch: bool = False) -> tuple[str, Setpoint | None]:
        """What the commanded state follows at ``t_s``: a segment, a point, a stop or a hold.

        Past the latest segment's end (the next decision is late) the state
        brakes to a hover if it was within :data:`BRAKE_RADIUS_M` of the
        segment's end when it got there, else it flies to that end and stops
        (a late segment it had not caught up with); the choice is latched.
        """
        latest = max([*self.segments, *self.points], default=0)
        if latest == 0:
            return "hold", None
        if latest in self.points:
            p = self.points[latest]
            return "point", Setpoint(t_s, p, (0.0, 0.0), (0.0, 0.0))
        segment = self.segments[latest]
        if t_s < segment.t0_s - 1e-9:
            # Decided early: the segment whose window holds t_s is flown until it ends.
            for slot in sorted(self.segments, reverse=True):
                held = self.segments[slot]
                if held.t0_s - 1e-9 <= t_s <= held.end_s + 1e-9:
                    return "segment", held.sample(t_s)
            start = segment.position_m[0]
            return "point", Setpoint(t_s, start, (0.0, 0.0), (0.0, 0.0))
        if t_s <= segment.end_s + 1e-9:
            return "segment", segment.sample(t_s)
        over = t_s - segment.end_s
        end, end_v = segment.position_m[-1], segment.velocity_mps[-1]
        if over <= self.grace_s and latest not in self._after_end:
            # Not late yet: coast on the planned end velocity (the next segment starts
            # there, so a decision that comes now is joined without a jolt).
            coast = _add(end, _scale(end_v, over))
            return "coast", Setpoint(t_s, coast, end_v, (0.0, 0.0))
        kind = self._after_end.get(latest)
        if kind is None:
            planned = _add(end, _scale(end_v, min(over, self.grace_s)))
            near = (
                self.last is not None and math.dist(self.last.position_m, planned) <= BRAKE_RADIUS_M
            )
            kind = "brake" if near else "point"
            if latch:
                self._after_end[latest] = kind
        if kind == "brake":
            return "brake", None
        return "point", Setpoint(t_s, segment.position_m[-1], (0.0, 0.0), (0.0, 0.0))

    def step(self, t_s: float) -> tuple[Setpoint, str]:
        """The next setpoint at plan time ``t_s`` and the reference kind it follows.

        ``hold`` (no decision yet: hover where it is), ``segment``, ``point``
        or ``brake`` (the next decision is late).  The state is not advanced
        until :meth:`commit` (the controller checks the setpoint first).
        """
        last = self.last
        assert last is not None, "begin() first"
        dt = t_s - last.t_s
        kind, ref = self._reference(t_s, latch=True)
        if dt <= 0:
            return last, kind
        if ref is None and kind == "hold":
            ref = Setpoint(t_s, last.position_m, (0.0, 0.0), (0.0, 0.0))
        lim = self.limits
        # The reference at the *previous* time is what the state is compared with; the
        # feed-forward acceleration is the reference's at the new time.
        if kind == "brake" or ref is None:
            v_des: Vec = (0.0, 0.0)
            a_ff: Vec = (0.0, 0.0)
        else:
            if kind in ("segment", "coast"):
                # The plan at the previous time: what the state is compared with.
                held_kind, held = self._reference(last.t_s)
                base = held if held is not None and held_kind in ("segment", "coast") else ref
                on_plan = (
                    math.dist(last.position_m, base.position_m) <= LOCK_M
                    and _norm(_sub(last.velocity_mps, base.velocity_mps)) <= LOCK_MPS
                )
                if on_plan and check_setpoint(last, ref, lim) is None:
                    # On the plan: the plan itself, whatever the step (no integration lag
                    # when a busy machine spaces the setpoints out).
                    return ref, kind
            else:
                base = ref
            error = _sub(base.position_m, last.position_m)
            distance = _norm(error)
            if distance > 0:
                speed = min(POSITION_GAIN * distance, math.sqrt(lim.max_accel_mps2 * distance))
                correction = _scale(error, speed / distance)
            else:
                correction = (0.0, 0.0)
            v_des = _clip(_add(base.velocity_mps, correction), lim.max_speed_mps)
            a_ff = ref.acceleration_mps2
        a_des = _clip(
            _add(a_ff, _scale(_sub(v_des, last.velocity_mps), VELOCITY_GAIN)), lim.max_accel_mps2
        )
        if lim.max_jerk_mps3 is not None:
            change = _clip(_sub(a_des, last.acceleration_mps2), lim.max_jerk_mps3 * dt)
            a_des = _add(last.acceleration_mps2, change)
        a_new = _clip(a_des, lim.max_accel_mps2)
        v_new = _clip(
            _add(last.velocity_mps, _scale(_add(last.acceleration_mps2, a_new), dt / 2)),
            lim.max_speed_mps,
        )
        # The velocity changes by the trapezoid of two accelerations <= A: at most A dt.
        p_new = _add(last.position_m, _scale(_add(last.velocity_mps, v_new), dt / 2))
        jerk_room = lim.max_jerk_mps3 is None or _norm(a_new) <= lim.max_jerk_mps3 * dt
        stopped = _norm(v_new) < HOVER_SPEED_MPS and _norm(a_new) < HOVER_ACCEL_MPS2
        if kind == "brake" and stopped and jerk_room:
            v_new, a_new = (0.0, 0.0), (0.0, 0.0)  # a hover, within A dt and J dt of the last
        return Setpoint(t_s, p_new, v_new, a_new), kind

    def commit(self, setpoint: Setpoint) -> None:
        """``setpoint`` was sent: it is the last commanded state."""
        self.last = setpoint

    def snapshot(self, from_slot: int) -> dict[str, Any]:
        """What a resumed flight needs: the segments from ``from_slot`` on, the last setpoint."""
        return {
            "segments": {str(k): s.to_json() for k, s in self.segments.items() if k >= from_slot},
            "points": {str(k): list(p) for k, p in self.points.items() if k >= from_slot},
            "after_end": {str(k): v for k, v in self._after_end.items() if k >= from_slot},
            "last": None if self.last is None else self.last.to_json(),
        }

    def restore(self, data: dict[str, Any]) -> None:
        self.segments = {int(k): Segment.restore(v) for k, v in data["segments"].items()}
        self.points = {int(k): (v[0], v[1]) for k, v in data["points"].items()}
        self._after_end = {int(k): str(v) for k, v in data["after_end"].items()}
        self.last = None if data["last"] is None else Setpoint.from_json(data["last"])


def trajectory_target(
    target_system: int,
    target_component: int,
    lat_e7: int,
    lon_e7: int,
    altitude_m: float,
    velocity_mps: Vec,
    acceleration_mps2: Vec,
    time_boot_ms: int = 0,
) -> Message:
    """``SET_POSITION_TARGET_GLOBAL_INT`` frame 6, type_mask 3072, NED velocity and acceleration.

    ``velocity_mps`` and ``acceleration_mps2`` are [east, north]: vx = north,
    vy = east, vz = 0; afx = north, afy = east, afz = 0 (the same message for
    ArduPilot in GUIDED and PX4 in OFFBOARD).
    """
    return mavlink.MAVLink_set_position_target_global_int_message(
        time_boot_ms & 0xFFFFFFFF,
        target_system,
        target_component,
        MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        TRAJECTORY_TYPE_MASK,
        lat_e7,
        lon_e7,
        altitude_m,
        velocity_mps[1],
        velocity_mps[0],
        0.0,
        acceleration_mps2[1],
        acceleration_mps2[0],
        0.0,
        0.0,
        0.0,
    )
