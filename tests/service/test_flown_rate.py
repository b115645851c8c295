"""The flown rate (issue 21) against an independent recomputation in the test.

:class:`service.api.flown.FlownRates` maps the recorded positions onto each
slot's window, interpolates them on the slot's grid, evaluates the planner's
rate law there and averages by the trapezoid.  Here the same figures are
recomputed from scratch: the paper's free-space worst-user gain and NOMA
rate (eqs. of Zeng et al.) written out in plain Python, the positions
interpolated by hand, the average a plain trapezoid sum.
"""

from __future__ import annotations

import itertools
import math
import random
from typing import Any

import pytest

from service.api.flown import FlownRates, SlotPlan, grid_steps
from tests.service.conftest import session_request, slot_body

TAU = 5.0
T1 = 1_800_000_000.0
SPEEDUP = 4.0


def config() -> dict[str, Any]:
    body = session_request(6)
    body["horizon"]["duration_s"] = 6 * TAU
    return body


def users_of(slot: int) -> list[list[list[float]]]:
    return [[u["position_m"] for u in g["users"]] for g in slot_body(slot)["groups"]]


def rate(q: tuple[float, float], users: list[list[list[float]]], power: list[float]) -> float:
    """The paper's slot sum rate at q, in plain Python (free space, worst user, SIC)."""
    channel = config()["channel"]
    gamma0 = 10 ** (channel["ref_gain_db"] / 10) / 10 ** (channel["noise_power_dbw"] / 10)
    h = config()["uav"]["altitude_m"]
    gains = []
    for group in users:
        worst = max((q[0] - u[0]) ** 2 + (q[1] - u[1]) ** 2 for u in group)
        gains.append(gamma0 / (h * h + worst))
    total = 0.0
    for g, a in enumerate(gains):
        stronger = sum(p for j, p in enumerate(power) if gains[j] > a)
        total += math.log2(1 + power[g] * a / (a * stronger + 1))
    return total


def at(samples: list[tuple[float, float, float, float]], t: float) -> tuple[float, float]:
    """The flown position at wall time t, interpolated between the two samples around it."""
    for (t0, e0, n0, _), (t1, e1, n1, _) in itertools.pairwise(samples):
        if t0 <= t <= t1:
            w = (t - t0) / (t1 - t0)
            return e0 + w * (e1 - e0), n0 + w * (n1 - n0)
    raise AssertionError(f"no samples around {t}")


def trapezoid(values: list[float]) -> float:
    m = len(values) - 1
    return (sum(values) - (values[0] + values[-1]) / 2) / m


def test_flown_path_rates_and_tracking_error_match_an_independent_recomputation() -> None:
    rng = random.Random(7)
    power = [0.9, 0.6, 0.5]
    q = [(-40.0, 0.0), (-30.0, 5.0), (-18.0, 6.0)]
    rates = FlownRates(config(), TAU, SPEEDUP)
    for n in (1, 2):
        rates.add(SlotPlan(n, q[n - 1], q[n], users_of(n), power, rate(q[n], users_of(n), power)))
    # The vehicle flies the chords 1.5 m north of them, late by 0.2 s, reported at ~10 Hz
    # (vehicle time) with jitter.
    samples = []
    t = -0.3
    while t < 2 * TAU + 0.5:
        s = min(max((t - 0.2) / TAU, 0.0), 2.0)
        n = min(int(s), 1)
        w = s - n
        e = q[n][0] + w * (q[n + 1][0] - q[n][0])
        north = q[n][1] + w * (q[n + 1][1] - q[n][1]) + 1.5
        samples.append((T1 + t / SPEEDUP, e, north, 25.0))
        t += 0.1 + rng.uniform(-0.03, 0.03)
    per_slot, totals = rates.view(T1, samples)
    m = grid_steps(TAU)
    assert m == 50
    expected_totals = {"planned": 0.0, "path": 0.0, "flown": 0.0}
    squares: list[float] = []
    for n in (1, 2):
        fig = per_slot[n]
        assert fig["complete"] is True
        users = users_of(n)
        path, flown, errors = [], [], []
        for k in range(m + 1):
            offset = k * TAU / m
            planned = (
                q[n - 1][0] + k / m * (q[n][0] - q[n - 1][0]),
                q[n - 1][1] + k / m * (q[n][1] - q[n - 1][1]),
            )
            where = at(samples, T1 + ((n - 1) * TAU + offset) / SPEEDUP)
            path.append(rate(planned, users, power))
            flown.append(rate(where, users, power))
            errors.append(math.dist(where, planned))
        assert fig["planned_rate_bps_hz"] == pytest.approx(rate(q[n], users, power), rel=1e-12)
        assert fig["path_rate_bps_hz"] == pytest.approx(trapezoid(path), rel=1e-9)
        assert fig["flown_rate_bps_hz"] == pytest.approx(trapezoid(flown), rel=1e-9)
        rms = math.sqrt(sum(e * e for e in errors) / len(errors))
        assert fig["tracking_error_m"]["rms"] == pytest.approx(rms, rel=1e-9)
        assert fig["tracking_error_m"]["max"] == pytest.approx(max(errors), rel=1e-9)
        assert 1.5 <= fig["tracking_error_m"]["max"] < 2.5  # 1.5 m north, 0.2 s late
        assert fig["flown_rate_bps_hz"] != pytest.approx(fig["path_rate_bps_hz"], rel=1e-6)
        expected_totals["planned"] += fig["planned_rate_bps_hz"]
        expected_totals["path"] += trapezoid(path)
        expected_totals["flown"] += trapezoid(flown)
        squares += [e * e for e in errors]
    assert totals["planned_rate_bps_hz"] == pytest.approx(expected_totals["planned"])
    assert totals["path_rate_bps_hz"] == pytest.approx(expected_totals["path"])
    assert totals["flown_rate_bps_hz"] == pytest.approx(expected_totals["flown"])
    assert totals["tracking_error_m"]["rms"] == pytest.approx(
        math.sqrt(sum(squares) / len(squares))
    )
    # Complete slots are kept: a later view (more positions, or none new) says the same.
    again_slots, again_totals = rates.view(T1, samples[-5:])
    assert again_slots == per_slot and again_totals == totals


def test_a_trajectory_slot_is_measured_along_its_samples_and_a_slot_in_progress_is_partial() -> (
    None
):
    power = [0.9, 0.6, 0.5]
    m = grid_steps(TAU)
    # A planned trajectory that bows 4 m north of the chord (sin profile).
    positions = [[-40.0 + 10.0 * k / m, 4.0 * math.sin(math.pi * k / m)] for k in range(m + 1)]
    trajectory: dict[str, Any] = {
        "dt_s": TAU / m,
        "position_m": positions,
        "velocity_mps": [[0.0, 0.0]] * (m + 1),
        "acceleration_mps2": [[0.0, 0.0]] * (m + 1),
    }
    rates = FlownRates(config(), TAU, 1.0)
    plan = SlotPlan(1, (-40.0, 0.0), (-30.0, 0.0), users_of(1), power, 1.0, trajectory)
    rates.add(plan)
    # Flown exactly along the trajectory, 20 Hz: no tracking error, flown = path.
    samples = []
    for k in range(2 * m + 1):
        s = k / (2 * m)
        samples.append((T1 + s * TAU, -40.0 + 10.0 * s, 4.0 * math.sin(math.pi * s), 25.0))
    per_slot, _ = rates.view(T1, samples)
    fig = per_slot[1]
    path = [rate((p[0], p[1]), users_of(1), power) for p in positions]
    assert fig["path_rate_bps_hz"] == pytest.approx(trapezoid(path), rel=1e-9)
    assert fig["flown_rate_bps_hz"] == pytest.approx(fig["path_rate_bps_hz"], rel=1e-4)
    assert fig["tracking_error_m"]["max"] < 0.01
    # Half the slot flown: partial figures, no totals yet.
    fresh = FlownRates(config(), TAU, 1.0)
    fresh.add(plan)
    per_slot, totals = fresh.view(T1, samples[: m + 1])
    assert per_slot[1]["complete"] is False
    assert totals["flown_rate_bps_hz"] is None
    half = [rate((p[0], p[1]), users_of(1), power) for p in positions[: m // 2 + 1]]
    assert per_slot[1]["path_rate_bps_hz"] == pytest.approx(trapezoid(half), rel=1e-9)
