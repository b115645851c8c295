"""The mock copter's horizontal position controller: ArduCopter's kinematic shaping.

ArduCopter (AC_PosControl) does not steer the vehicle at a target directly: it
moves a *desired* kinematic state (position, velocity, acceleration) towards
its input with jerk-limited square-root shaping, and the vehicle follows
that state.  This module models the shaping, re-derived from its published
description (no ArduPilot code):

* the velocity wanted is the input's velocity (feed-forward) plus a
  correction of the position error by a square-root controller: linear
  with gain ``k = J / 2A`` near the input, ``sqrt(2 A (e - A / 2k^2))``
  beyond ``A / k^2``, so that it always plans to *stop* at the input
  position; the correction is capped at the speed limit
  (WPNAV_SPEED / DO_CHANGE_SPEED);
* the acceleration wanted is the input's acceleration plus a square-root
  correction of the velocity error (gain ``J / A``, second-order limit
  ``J``), capped at ``A`` (WPNAV_ACCEL) in total;
* the acceleration moves towards it at no more than ``J`` (PSC_JERK_XY).

A position-only target (type_mask 3576) is an input with zero velocity and
acceleration: the vehicle accelerates, cruises and brakes to a stop there.
A position + velocity + acceleration stream (type_mask 3072) is tracked with
the stream's own velocity and acceleration as feed-forward.  Everything
is 2-D (east, north), in metres and seconds, integrated at a fixed step by
the caller (:data:`mavlink_bridge.mock.vehicle.SIM_STEP_S`).

Calibration against ArduCopter SITL (V4.7.0-dev, default parameters): from
a standstill, a position-only target 30 m away entered a 2 m radius after
6.6 s at 5 m/s and 10.6 s at 3 m/s.  The mock (10 ms steps, WPNAV_ACCEL
2.5 m/s^2, PSC_JERK_XY 5 m/s^3): 7.01 s and 10.29 s.  ArduCopter's own
shaping brakes its approach at half the acceleration, which here gives
7.30 s at 5 m/s, 0.7 s slower than SITL flew; braking at the full
acceleration fits both figures within 0.5 s, at the price of a small
overshoot of the target (0.45 m at 5 m/s, 0.2 m at 3 m/s) before it
settles.  The vehicle is the shaped state itself (no attitude lag).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

Vec = list[float]


def _norm(v: Vec) -> float:
    return math.hypot(v[0], v[1])


def _scaled(v: Vec, length: float) -> Vec:
    n = _norm(v)
    return [0.0, 0.0] if n <= 0.0 else [v[0] * length / n, v[1] * length / n]


def _capped(v: Vec, limit: float) -> Vec:
    return _scaled(v, limit) if _norm(v) > limit else list(v)


def sqrt_correction(error: Vec, gain: float, limit: float, dt: float = 0.0) -> Vec:
    """The square-root controller's correction of ``error`` (a 2-vector).

    Linear (``gain * e``) up to ``limit / gain**2``, then
    ``sqrt(2 limit (e - limit / 2 gain**2))`` (the rate that stops the error
    with ``limit`` as the second-order bound); with ``dt`` > 0 never more than
    the error can absorb in one step (``e / dt``).
    """
    e = _norm(error)
    if e <= 0.0:
        return [0.0, 0.0]
    linear_to = limit / (gain * gain)
    rate = math.sqrt(2.0 * limit * (e - linear_to / 2.0)) if e > linear_to else gain * e
    if dt > 0.0:
        rate = min(rate, e / dt)
    return _scaled(error, rate)


@dataclass(frozen=True)
class ShapingLimits:
    """Speed (correction), acceleration and jerk limits of the shaping: m/s, m/s^2, m/s^3."""

    speed_mps: float
    accel_mps2: float
    jerk_mps3: float


@dataclass
class PosControl:
    """The desired kinematic state and its input; :meth:`step` advances both.

    ``pos``/``vel``/``acc`` are the desired (= flown) state, east-north;
    ``in_pos``/``in_vel``/``in_acc`` the input (a target, or a stream sample
    advanced by its own velocity and acceleration between samples).
    """

    pos: Vec
    vel: Vec = field(default_factory=lambda: [0.0, 0.0])
    acc: Vec = field(default_factory=lambda: [0.0, 0.0])
    in_pos: Vec = field(default_factory=lambda: [0.0, 0.0])
    in_vel: Vec = field(default_factory=lambda: [0.0, 0.0])
    in_acc: Vec = field(default_factory=lambda: [0.0, 0.0])

    def set_input(self, pos: Vec, vel: Vec | None = None, acc: Vec | None = None) -> None:
        """A new target (velocity and acceleration default to zero: stop there)."""
        self.in_pos = list(pos)
        self.in_vel = list(vel) if vel is not None else [0.0, 0.0]
        self.in_acc = list(acc) if acc is not None else [0.0, 0.0]

    def stop_input(self) -> None:
        """Keep the input where it is now, without velocity (ArduCopter's stream timeout)."""
        self.in_vel, self.in_acc = [0.0, 0.0], [0.0, 0.0]

    def settled(self, tolerance: float) -> bool:
        """At the input, at rest, with nothing driving it further."""
        return (
            math.dist(self.pos, self.in_pos) <= tolerance
            and _norm(self.vel) <= tolerance
            and _norm(self.acc) <= tolerance
            and _norm(self.in_vel) == 0.0
            and _norm(self.in_acc) == 0.0
        )

    def step(self, dt: float, limits: ShapingLimits) -> None:
        """Advance the input and the desired state by ``dt`` seconds."""
        a_max, j_max = limits.accel_mps2, limits.jerk_mps3
        gain = j_max / a_max
        # The approach: gain J / 2A (ArduCopter's), braking at the full A
        # (ArduCopter brakes at A / 2; with that the mock entered the 2 m
        # radius of the calibration 0.7 s later than SITL did, see the
        # module's docstring).
        for i in range(2):  # the input moves with its own velocity and acceleration
            self.in_pos[i] += self.in_vel[i] * dt + 0.5 * self.in_acc[i] * dt * dt
            self.in_vel[i] += self.in_acc[i] * dt
        error = [self.in_pos[i] - self.pos[i] for i in range(2)]
        correction = _capped(sqrt_correction(error, gain / 2.0, a_max), limits.speed_mps)
        vel_wanted = [correction[i] + self.in_vel[i] for i in range(2)]
        vel_error = [vel_wanted[i] - self.vel[i] for i in range(2)]
        acc_wanted = sqrt_correction(vel_error, gain, j_max, dt)
        acc_wanted = _capped([acc_wanted[i] + self.in_acc[i] for i in range(2)], a_max)
        change = _capped([acc_wanted[i] - self.acc[i] for i in range(2)], j_max * dt)
        self.acc = _capped([self.acc[i] + change[i] for i in range(2)], a_max)
        for i in range(2):
            self.pos[i] += self.vel[i] * dt + 0.5 * self.acc[i] * dt * dt
            self.vel[i] += self.acc[i] * dt
