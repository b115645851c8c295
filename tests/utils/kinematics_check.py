"""An independent check of a kinematic trajectory (issue 21), written from the contract only.

It does not import the planner: it takes the sampled ``trajectory`` of a result (or the
concatenated slot segments of a session) and checks

* the sampling rule: ``dt = tau / m``, m the smallest integer >= 10 with ``dt <= 0.1`` s;
* ``p(n tau) = q[n]`` and ``p'(n tau) = velocities[n]`` at every breaking point;
* the samples' consistency with their derivatives (trapezoid rule on v -> p and a -> v);
* the bounds at every sample **and between samples**: between two samples the curve is
  rebuilt as the cubic through their positions and velocities (Hermite; exact when the
  trajectory is piecewise cubic, and its acceleration must then match the samples'),
  evaluated at interior points, and its speed, acceleration and jerk are checked;
* the start and end velocities.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: Relative tolerance of the bounds; absolute tolerances of the consistency checks.
BOUND_RTOL = 1e-6
POS_ATOL_M = 1e-6
DERIV_ATOL = 1e-5
INTERIOR = np.linspace(0.0, 1.0, 9)


def expected_m(tau: float) -> int:
    m = 10
    while tau / m > 0.1 + 1e-15:
        m += 1
    return m


def check_trajectory(
    trajectory: dict[str, Any],
    breaking_points_m: list[list[float]],
    velocities_mps: list[list[float]],
    tau: float,
    max_speed: float,
    max_accel: float,
    max_jerk: float | None = None,
    start_velocity: list[float] | None = (0.0, 0.0),  # type: ignore[assignment]
    end_velocity: list[float] | None = (0.0, 0.0),  # type: ignore[assignment]
) -> None:
    """Raise AssertionError naming what fails."""
    m = expected_m(tau)
    dt = trajectory["dt_s"]
    assert math.isclose(dt, tau / m, rel_tol=1e-12), (dt, tau, m)
    p = np.asarray(trajectory["position_m"], dtype=float)
    v = np.asarray(trajectory["velocity_mps"], dtype=float)
    a = np.asarray(trajectory["acceleration_mps2"], dtype=float)
    q = np.asarray(breaking_points_m, dtype=float)
    vel = np.asarray(velocities_mps, dtype=float)
    n_slots = len(q) - 1
    assert p.shape == v.shape == a.shape == (n_slots * m + 1, 2), (p.shape, n_slots, m)
    assert vel.shape == q.shape
    # p(n tau) = q[n], p'(n tau) = v[n]
    np.testing.assert_allclose(p[::m], q, atol=POS_ATOL_M, rtol=0)
    np.testing.assert_allclose(v[::m], vel, atol=DERIV_ATOL, rtol=0)
    if start_velocity is not None:
        np.testing.assert_allclose(v[0], start_velocity, atol=DERIV_ATOL)
    if end_velocity is not None:
        np.testing.assert_allclose(v[-1], end_velocity, atol=DERIV_ATOL)
    # bounds at the samples
    assert np.linalg.norm(v, axis=1).max() <= max_speed * (1 + BOUND_RTOL)
    assert np.linalg.norm(a, axis=1).max() <= max_accel * (1 + BOUND_RTOL)
    # consistency: trapezoid rule v -> p (error J d^3 / 12) and a -> v (exact for affine a)
    # The sample at a breaking point carries the next slot's acceleration; without a jerk
    # limit the acceleration may jump there, so the intervals ending at one use the
    # acceleration rebuilt from positions and velocities instead (checked with J).
    ends = (np.arange(1, len(p)) % m) == 0
    smooth = np.ones(len(p) - 1, bool) if max_jerk is not None else ~ends
    jerk_fd = np.diff(a, axis=0) / dt
    jbound = np.linalg.norm(jerk_fd[smooth], axis=1).max()
    dp = np.diff(p, axis=0) - 0.5 * dt * (v[1:] + v[:-1])
    assert np.linalg.norm(dp, axis=1).max() <= jbound * dt**3 / 12 + POS_ATOL_M
    dv = np.diff(v, axis=0) - 0.5 * dt * (a[1:] + a[:-1])
    assert np.linalg.norm(dv[smooth], axis=1).max() <= DERIV_ATOL
    # between samples: the cubic through (p_k, v_k, p_k+1, v_k+1)
    p0, p1, v0, v1 = p[:-1], p[1:], v[:-1], v[1:]
    d = p1 - p0
    a0 = (6 * d - dt * (4 * v0 + 2 * v1)) / dt**2
    a1 = (-6 * d + dt * (2 * v0 + 4 * v1)) / dt**2
    np.testing.assert_allclose(a0, a[:-1], atol=1e-3 * max(1.0, max_accel))
    np.testing.assert_allclose(a1[smooth], a[1:][smooth], atol=1e-3 * max(1.0, max_accel))
    for s in INTERIOR:
        vs = (1 - s) ** 2 * v0 + 2 * s * (1 - s) * (3 * d / dt - v0 - v1) + s * s * v1
        as_ = (1 - s) * a0 + s * a1
        assert np.linalg.norm(vs, axis=1).max() <= max_speed * (1 + BOUND_RTOL), s
        assert np.linalg.norm(as_, axis=1).max() <= max_accel * (1 + BOUND_RTOL) + 1e-3, s
    if max_jerk is not None:
        assert jbound <= max_jerk * (1 + 1e-3) + 1e-6, (jbound, max_jerk)


def check_clearance(
    position_m: list[list[float]], zones: list[dict[str, Any]], sag_m: float
) -> float:
    """The sampled polyline's smallest distance to circular zones, minus the chord sag."""
    pts = np.asarray(position_m, dtype=float)
    best = math.inf
    for zone in zones:
        c = np.asarray(zone["center_m"], dtype=float)
        a, b = pts[:-1], pts[1:]
        ab = b - a
        t = np.clip(
            np.einsum("ij,ij->i", c - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300),
            0,
            1,
        )
        nearest = a + t[:, None] * ab
        best = min(best, float(np.linalg.norm(nearest - c, axis=1).min()) - zone["radius_m"])
    return best - sag_m


def joined_segments(segments: list[Any]) -> dict[str, Any]:
    """Online slot segments (``Samples``, m + 1 samples each) joined into one trajectory:
    the sample at a breaking point carries the next slot's start acceleration."""
    return {
        "dt_s": segments[0].dt_s,
        "position_m": np.vstack(
            [segments[0].position_m[:1]] + [s.position_m[1:] for s in segments]
        ).tolist(),
        "velocity_mps": np.vstack(
            [segments[0].velocity_mps[:1]] + [s.velocity_mps[1:] for s in segments]
        ).tolist(),
        "acceleration_mps2": np.vstack(
            [s.acceleration_mps2[:-1] for s in segments] + [segments[-1].acceleration_mps2[-1:]]
        ).tolist(),
    }
