r"""The one trajectory representation: a cubic Hermite piece per slot.

Slot ``n`` (local time :math:`t \in [0, \tau]`, :math:`s = t / \tau`) is the
cubic determined by its end points and end velocities
:math:`(q_0, v_0, q_1, v_1) = (q[n-1], v[n-1], q[n], v[n])`:

.. math:: p(s) = (2s^3 - 3s^2 + 1) q_0 + (s^3 - 2s^2 + s) \tau v_0
          + (-2s^3 + 3s^2) q_1 + (s^3 - s^2) \tau v_1 .

So :math:`p(n\tau) = q[n]` and :math:`p'(n\tau) = v[n]` by construction and the
whole trajectory is C1.  Within a slot the velocity is quadratic with Bernstein
(Bezier) control points :math:`v_0,\ v_m = 3\Delta/\tau - v_0 - v_1,\ v_1`
(:math:`\Delta = q_1 - q_0`), the acceleration is affine between

.. math:: a_0 = (6\Delta - \tau(4 v_0 + 2 v_1)) / \tau^2, \qquad
          a_1 = (-6\Delta + \tau(2 v_0 + 4 v_1)) / \tau^2,

and the jerk is the constant :math:`(a_1 - a_0)/\tau`.  A Bezier curve stays in
the convex hull of its control points and a ball is convex, so

    :math:`\lVert v_0\rVert, \lVert v_m\rVert, \lVert v_1\rVert \le V`,
    :math:`\lVert a_0\rVert, \lVert a_1\rVert \le A`,
    :math:`\lVert a_1 - a_0\rVert \le J\tau`

bound the speed, acceleration and jerk at **every** instant, not only at the
samples; each is a second-order cone linear in :math:`(q, v)`.  With a jerk
limit the acceleration is also made continuous at every breaking point (C2):
:math:`a_1` of slot n equals :math:`a_0` of slot n+1, and the trajectory
starts (and, with a fixed end velocity, ends) at zero acceleration.

The hull is sufficient, not necessary: a bang-bang (or jerk-limited S-curve)
profile reaches a point a little sooner than the best cubic of a slot.  The
plans are therefore conservative, but every bound is certified by a handful
of norms and the programmes stay convex and small.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.model import FloatArray

#: Samples per slot: the smallest m >= MIN_SAMPLES with tau / m <= MAX_SAMPLE_S.
MIN_SAMPLES = 10
MAX_SAMPLE_S = 0.1


def samples_per_slot(slot_duration_s: float) -> int:
    """m, the smallest integer >= 10 with ``slot_duration_s / m <= 0.1`` s."""
    m = max(MIN_SAMPLES, math.ceil(slot_duration_s / MAX_SAMPLE_S - 1e-9))
    while slot_duration_s / m > MAX_SAMPLE_S:
        m += 1
    return m


@dataclass(frozen=True)
class Samples:
    """Trajectory samples every ``dt_s``: positions, velocities, accelerations."""

    dt_s: float
    position_m: FloatArray  # (K, 2)
    velocity_mps: FloatArray  # (K, 2)
    acceleration_mps2: FloatArray  # (K, 2)

    def to_dict(self) -> dict[str, Any]:
        return {
            "dt_s": self.dt_s,
            "position_m": self.position_m.tolist(),
            "velocity_mps": self.velocity_mps.tolist(),
            "acceleration_mps2": self.acceleration_mps2.tolist(),
        }


@dataclass(frozen=True)
class Spline:
    """Breaking points ``q`` (N+1, 2) with velocities ``v`` (N+1, 2), slots of ``tau`` s."""

    q: FloatArray
    v: FloatArray
    tau: float

    @property
    def slots(self) -> int:
        return len(self.q) - 1

    def end_accelerations(self) -> tuple[FloatArray, FloatArray]:
        """``(a0, a1)``, each (N, 2): every slot's acceleration at its start and its end."""
        d = np.diff(self.q, axis=0)
        v0, v1 = self.v[:-1], self.v[1:]
        tau = self.tau
        a0 = (6.0 * d - tau * (4.0 * v0 + 2.0 * v1)) / tau**2
        a1 = (-6.0 * d + tau * (2.0 * v0 + 4.0 * v1)) / tau**2
        return a0, a1

    def middle_velocities(self) -> FloatArray:
        """(N, 2): the middle Bernstein control point of every slot's velocity."""
        return np.asarray(3.0 * np.diff(self.q, axis=0) / self.tau - self.v[:-1] - self.v[1:])

    def jerks(self) -> FloatArray:
        """(N, 2): every slot's constant jerk."""
        a0, a1 = self.end_accelerations()
        return np.asarray((a1 - a0) / self.tau)

    def breaking_accelerations(self) -> FloatArray:
        """(N+1, 2): the acceleration at every breaking point (the end of the slot before it;
        at t = 0 the start of slot 1).  With C2 both sides agree."""
        a0, a1 = self.end_accelerations()
        return np.vstack([a0[:1], a1])

    def hull_maxima(self) -> tuple[float, float, float]:
        """The certified maxima over every instant: speed, acceleration, jerk (the hull norms)."""
        a0, a1 = self.end_accelerations()
        speed = max(
            float(np.linalg.norm(self.v, axis=1).max()),
            float(np.linalg.norm(self.middle_velocities(), axis=1).max()),
        )
        accel = float(np.maximum(np.linalg.norm(a0, axis=1), np.linalg.norm(a1, axis=1)).max())
        jerk = float(np.linalg.norm(self.jerks(), axis=1).max())
        return speed, accel, jerk

    def sample_slot(self, n: int, m: int) -> Samples:
        """Slot ``n`` (1..N) at ``m + 1`` samples, t from (n-1) tau to n tau inclusive."""
        s = np.arange(m + 1, dtype=np.float64) / m
        return self._sample(n - 1, s, m)

    def sample(self, m: int) -> Samples:
        """The whole trajectory at t = k tau / m, k = 0..N m (every breaking point a sample)."""
        s = np.arange(m + 1, dtype=np.float64) / m
        pos, vel, acc = self._sample_all(s)
        # Each slot's samples but its last (the next slot's first), then the end.
        return Samples(
            dt_s=self.tau / m,
            position_m=np.vstack([pos[:, :m].reshape(-1, 2), pos[-1, m:]]),
            velocity_mps=np.vstack([vel[:, :m].reshape(-1, 2), vel[-1, m:]]),
            acceleration_mps2=np.vstack([acc[:, :m].reshape(-1, 2), acc[-1, m:]]),
        )

    def slot_samples(self, m: int) -> tuple[FloatArray, FloatArray]:
        """Every slot's ``m + 1`` samples: positions and velocities, each ``(N, m + 1, 2)``."""
        s = np.arange(m + 1, dtype=np.float64) / m
        pos, vel, _ = self._sample_all(s)
        return pos, vel

    def _sample(self, i: int, s: FloatArray, m: int) -> Samples:
        pos, vel, acc = self._sample_all(s, slice(i, i + 1))
        return Samples(self.tau / m, pos[0], vel[0], acc[0])

    def _sample_all(
        self, s: FloatArray, slots: slice = slice(None)
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position, velocity and acceleration of the given slots at the fractions ``s``
        of each, every one ``(slots, len(s), 2)`` (all slots at once, vectorised)."""
        tau = self.tau
        q, v = self.q, self.v
        q0, q1 = q[:-1][slots][:, None, :], q[1:][slots][:, None, :]
        v0, v1 = v[:-1][slots][:, None, :], v[1:][slots][:, None, :]
        s2, s3 = s * s, s * s * s
        h00, h10 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s
        h01, h11 = -2 * s3 + 3 * s2, s3 - s2
        pos = h00[:, None] * q0 + (h10 * tau)[:, None] * v0 + h01[:, None] * q1
        pos += (h11 * tau)[:, None] * v1
        vm = 3.0 * (q1 - q0) / tau - v0 - v1
        b0, b1, b2 = (1 - s) ** 2, 2 * s * (1 - s), s2
        vel = b0[:, None] * v0 + b1[:, None] * vm + b2[:, None] * v1
        a0 = (6.0 * (q1 - q0) - tau * (4.0 * v0 + 2.0 * v1)) / tau**2
        a1 = (-6.0 * (q1 - q0) + tau * (2.0 * v0 + 4.0 * v1)) / tau**2
        acc = (1 - s)[:, None] * a0 + s[:, None] * a1
        # The breaking points exactly (no rounding of the polynomial at s = 0 or 1).
        first, last = s == 0.0, s == 1.0
        pos[:, first], vel[:, first] = q0, v0
        pos[:, last], vel[:, last] = q1, v1
        return pos, vel, acc
