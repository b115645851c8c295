"""Synthetic planned trajectories for trajectory-guidance tests: polynomial pieces per slot.

Each slot's piece is the quintic through (q[n-1], v[n-1]) at (n-1) tau and
(q[n], v[n]) at n tau with zero acceleration at both ends (so the jerk stays
finite where pieces meet), sampled with the contract's ``dt_s`` rule (the
smallest m >= 10 with tau / m <= 0.1 s), in the slot answer's shape.  They
stand in for kinplan's planned trajectories until those are merged.
"""

from __future__ import annotations

import math
from typing import Any

Vec = tuple[float, float]


def samples_per_slot(tau_s: float) -> int:
    m = 10
    while tau_s / m > 0.1 + 1e-12:
        m += 1
    return m


def slot_piece(q0: Vec, v0: Vec, q1: Vec, v1: Vec, tau_s: float) -> dict[str, Any]:
    """The slot answer's ``trajectory`` of one piece (m + 1 samples, both ends)."""
    m = samples_per_slot(tau_s)
    dt = tau_s / m
    pos, vel, acc = [], [], []
    for k in range(m + 1):
        s = k / m
        p, v, a = [], [], []
        for i in (0, 1):
            # p(s) = c0 + c1 s + c3 s^3 + c4 s^4 + c5 s^5 in slot-normalised time.
            d, w0, w1 = q1[i] - q0[i], tau_s * v0[i], tau_s * v1[i]
            c0, c1 = q0[i], w0
            c3 = 10 * d - 6 * w0 - 4 * w1
            c4 = -15 * d + 8 * w0 + 7 * w1
            c5 = 6 * d - 3 * w0 - 3 * w1
            p.append(c0 + c1 * s + c3 * s**3 + c4 * s**4 + c5 * s**5)
            v.append((c1 + 3 * c3 * s**2 + 4 * c4 * s**3 + 5 * c5 * s**4) / tau_s)
            a.append((6 * c3 * s + 12 * c4 * s**2 + 20 * c5 * s**3) / tau_s**2)
        pos.append(p)
        vel.append(v)
        acc.append(a)
    return {"dt_s": dt, "position_m": pos, "velocity_mps": vel, "acceleration_mps2": acc}


def straight_plan(slots: int, tau_s: float, speed_mps: float) -> tuple[list[Vec], list[Vec]]:
    """Breaking points and velocities of a run east that starts and ends at rest.

    Slot 1 accelerates (from rest to ``speed_mps``), the middle slots
    cruise, the last one brakes to rest: q[n] and p'(n tau) per breaking point.
    """
    points: list[Vec] = [(0.0, 0.0)]
    velocities: list[Vec] = [(0.0, 0.0)]
    for n in range(1, slots + 1):
        v = 0.0 if n == slots else speed_mps
        # A piece from u to v covers tau (u + v) / 2 (its mean speed).
        u = velocities[-1][0]
        points.append((points[-1][0] + tau_s * (u + v) / 2, 0.0))
        velocities.append((v, 0.0))
    return points, velocities


def segments(points: list[Vec], velocities: list[Vec], tau_s: float) -> list[dict[str, Any]]:
    """Slot 1..N's trajectory segments."""
    return [
        slot_piece(points[n - 1], velocities[n - 1], points[n], velocities[n], tau_s)
        for n in range(1, len(points))
    ]


def peak(values: list[list[float]]) -> float:
    return max(math.hypot(*v) for v in values)
