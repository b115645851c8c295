"""Issue 25: the shared-band fleet power (planner.fleet._shared_sca)."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.fleet._shared_sca import coefficients, least_power, shared_power, shared_rates

RATE_TOL = 1e-12


def _random_instance(
    seed: int, n_uavs: int, n_slots: int, n_groups: int, n_users: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    uav = rng.uniform(-100, 100, (n_uavs, n_slots, 2))
    users = rng.uniform(-150, 150, (n_slots, n_groups, n_users, 2))
    sq = ((users[None] - uav[:, :, None, None, :]) ** 2).sum(-1) + 50.0**2
    gains = 1e7 / sq  # normalised gains of order 1e2..1e4
    assoc = rng.integers(0, n_uavs, (n_slots, n_groups))
    present = rng.random((n_slots, n_groups)) > 0.15
    return gains, assoc, present


def _random_allocations(
    rng: np.random.Generator, count: int, assoc: np.ndarray, budgets: np.ndarray
) -> np.ndarray:
    """Random powers (count, K, N, G) within every budget, 0 off the association."""
    n_uavs = len(budgets)
    mask = assoc[None] == np.arange(n_uavs)[:, None, None]
    raw = rng.random((count, *mask.shape)) ** 3 * mask
    share = raw / np.maximum(raw.sum(-1, keepdims=True), 1e-300)
    level = rng.random((count, n_uavs, assoc.shape[0], 1)) ** 0.5
    level[rng.random(level.shape) < 0.3] = 1.0
    return share * level * budgets[None, :, None, None]


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    n_uavs=st.integers(2, 3),
    n_groups=st.integers(2, 4),
    n_users=st.integers(1, 2),
    rate=st.sampled_from([0.0, 0.1, 0.5]),
)
def test_sca_never_beaten_by_feasible_random_allocations(
    seed: int, n_uavs: int, n_groups: int, n_users: int, rate: float
) -> None:
    gains, assoc, present = _random_instance(seed, n_uavs, 2, n_groups, n_users)
    budgets = np.linspace(1.0, 2.0, n_uavs)
    min_rate = np.full(n_groups, rate)
    power, feasible = shared_power(gains, present, assoc, min_rate, budgets)
    rates = shared_rates(gains, present, assoc, power)
    required = np.where(present, min_rate, 0.0)
    assert np.all(rates[feasible] >= required[feasible] - RATE_TOL)
    assert np.all(power.sum(-1) <= budgets[:, None] * (1 + 1e-12))
    assert np.all(power[:, ~feasible] == 0.0)
    ours = rates.sum(-1)
    rng = np.random.default_rng(seed)
    for trial in _random_allocations(rng, 1500, assoc, budgets):
        r = shared_rates(gains, present, assoc, trial)
        ok = np.all(r >= required, axis=-1)
        # A feasible random allocation proves the slot feasible, and never beats the SCA.
        assert np.all(feasible[ok])
        # A local method: within 1e-4 of the best sample (measured: 216 cases, none short).
        assert np.all(r.sum(-1)[ok] <= ours[ok] + 1e-4 * np.maximum(1.0, ours[ok]))


def test_more_sca_steps_never_lower_the_total() -> None:
    gains, assoc, present = _random_instance(7, 3, 4, 6, 3)
    budgets = np.array([1.0, 1.5, 2.0])
    min_rate = np.full(6, 0.1)
    totals = []
    for steps in (0, 1, 2, 4, 8):
        power, feasible = shared_power(
            gains, present, assoc, min_rate, budgets, max_iterations=steps
        )
        totals.append(shared_rates(gains, present, assoc, power).sum(-1)[feasible])
    for before, after in itertools.pairwise(totals):
        assert np.all(after >= before - 1e-12)


def test_a_feasible_start_is_never_lost() -> None:
    gains, assoc, present = _random_instance(3, 2, 3, 4, 2)
    budgets = np.array([1.0, 1.0])
    min_rate = np.full(4, 0.2)
    power, _ = shared_power(gains, present, assoc, min_rate, budgets)
    again, _ = shared_power(gains, present, assoc, min_rate, budgets, power, max_iterations=0)
    value = shared_rates(gains, present, assoc, power).sum(-1)
    assert np.all(shared_rates(gains, present, assoc, again).sum(-1) >= value - 1e-12)


def test_infeasible_slots_are_reported_with_zero_power() -> None:
    gains, assoc, present = _random_instance(1, 2, 3, 3, 2)
    present[:] = True
    min_rate = np.array([0.1, 0.1, 0.1])
    min_rate_huge = np.array([0.1, 0.1, 30.0])  # 30 bit/s/Hz: no budget reaches it
    power, feasible = shared_power(gains, present, assoc, min_rate_huge, np.array([1.0, 1.0]))
    assert not feasible.any()
    assert np.all(power == 0.0)
    _, ok = shared_power(gains, present, assoc, min_rate, np.array([1.0, 1.0]))
    assert ok.all()


def test_least_power_meets_every_minimum_exactly_at_the_least_point() -> None:
    gains, assoc, present = _random_instance(5, 3, 3, 5, 2)
    b, h = coefficients(gains, present, assoc)
    target = np.where(present, 0.1, 0.0)
    p, ok = least_power(b, h, present, assoc, target, np.full(3, 10.0))
    full = np.zeros((3, *assoc.shape))
    full[assoc, np.arange(3)[:, None], np.arange(5)[None, :]] = p
    rates = shared_rates(gains, present, assoc, full)
    assert ok.any()
    assert np.all(rates[ok] >= target[ok] - 1e-12)
    # Least: the binding user of every served group sits at its target (to rounding).
    assert np.allclose(np.where(present, rates, 0.1)[ok], 0.1, atol=1e-9)
