"""The model's rates and the exact closed-form power (planner.model, planner.power)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from planner.model import (
    interference,
    normalised_gains,
    planar_norm,
    rates_bps_hz,
    segment_lengths,
)
from planner.power import (
    groups_short_of_power,
    max_common_rate,
    min_total_power,
    optimal_power,
    point_power,
    slot_scorer,
    slot_value,
)
from tests.utils.reference import rates as reference_rates

gain = st.floats(min_value=1.0, max_value=5e4, allow_nan=False)
rate = st.floats(min_value=0.0, max_value=2.0, allow_nan=False)


def test_interference_follows_a_total_sic_order_ties_broken_by_index() -> None:
    gains = np.array([[10.0, 10.0, 5.0]])
    power = np.array([[1.0, 2.0, 4.0]])
    # Groups 0 and 1 tie: group 0 counts as the stronger (the closed form's stable sort),
    # so group 1 hears group 0 and group 0 hears nobody; group 2 hears both.
    assert interference(gains, power).tolist() == [[0.0, 10.0 * 1.0, 5.0 * 3.0]]
    # Off ties only the strictly stronger groups are heard.
    gains = np.array([[10.0, 20.0, 5.0]])
    assert interference(gains, power).tolist() == [[10.0 * 2.0, 0.0, 5.0 * 3.0]]


def test_rates_match_the_reference_model() -> None:
    rng = np.random.default_rng(3)
    users = rng.uniform(-50, 50, size=(1, 3, 4, 2))
    q = np.array([[5.0, -7.0]])
    power = np.array([[0.3, 1.2, 0.5]])
    gains = normalised_gains(q, users, np.ones((1, 3), bool), 25.0, 1e-3 / 1e-9)
    ours = rates_bps_hz(gains, power)[0]
    ref = reference_rates(q[0], users[0].tolist(), power[0], 25.0, -30.0, -90.0)
    np.testing.assert_allclose(ours, ref, rtol=1e-12)


def test_empty_group_gets_nothing_and_needs_nothing() -> None:
    gains = np.array([[800.0, 0.0, 300.0]])
    alloc = optimal_power(gains, np.array([0.5, 3.0, 0.5]), 2.0)
    assert alloc.feasible[0]
    assert alloc.power_w[0, 1] == 0.0
    assert rates_bps_hz(gains, alloc.power_w)[0, 1] == 0.0


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    gains=arrays(np.float64, 3, elements=gain, unique=True),
    rates=arrays(np.float64, 3, elements=rate),
    budget=st.floats(min_value=0.05, max_value=5.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_closed_form_is_never_beaten_by_a_feasible_allocation(gains, rates, budget, seed) -> None:
    """Random feasible allocations never exceed the closed form; it is feasible when it says so."""
    a = gains[None]
    alloc = optimal_power(a, rates, budget)
    rng = np.random.default_rng(seed)
    trials = rng.dirichlet(np.ones(3), size=4000) * budget * rng.uniform(0.5, 1.0, size=(4000, 1))
    trial_rates = rates_bps_hz(np.broadcast_to(a, trials.shape), trials)
    ok = np.all(trial_rates >= rates, axis=1)
    if alloc.feasible[0]:
        ours = rates_bps_hz(a, alloc.power_w)[0]
        assert np.all(ours >= rates - 1e-12)
        assert alloc.power_w.sum() <= budget * (1 + 1e-12)
        assert np.isclose(ours.sum(), alloc.value_bps_hz[0], rtol=1e-10)
        if ok.any():
            assert trial_rates[ok].sum(axis=1).max() <= ours.sum() + 1e-9
    else:
        assert not ok.any()
        assert min_total_power(a, rates)[0] > budget


@settings(max_examples=100, deadline=None)
@given(
    gains=arrays(np.float64, 4, elements=gain, unique=True),
    rates=arrays(np.float64, 4, elements=rate),
)
def test_scorer_equals_the_value_of_the_allocation(gains, rates) -> None:
    a = np.stack([gains, gains * 0.5, np.where(np.arange(4) == 1, 0.0, gains)])
    np.testing.assert_allclose(
        slot_scorer(rates, 2.0)(a), optimal_power(a, rates, 2.0).value_bps_hz, rtol=1e-12
    )
    uniform = np.full(4, rates[0])
    np.testing.assert_allclose(
        slot_value(a, uniform, 2.0), optimal_power(a, uniform, 2.0).value_bps_hz, rtol=1e-12
    )


def test_weaker_groups_get_exactly_their_minimum() -> None:
    gains = np.array([[2000.0, 700.0, 90.0]])
    rates = np.array([0.3, 0.6, 0.25])
    alloc = optimal_power(gains, rates, 2.0)
    got = rates_bps_hz(gains, alloc.power_w)[0]
    np.testing.assert_allclose(got[1:], rates[1:], atol=1e-9)
    assert got[0] > rates[0]
    assert alloc.power_w.sum() == pytest.approx(2.0, rel=1e-12)


def test_ties_still_give_a_feasible_allocation() -> None:
    gains = np.array([[500.0, 500.0, 100.0]])
    rates = np.array([0.5, 0.5, 0.5])
    alloc = optimal_power(gains, rates, 2.0)
    got = rates_bps_hz(gains, alloc.power_w)[0]
    assert alloc.feasible[0] and np.all(got >= rates - 1e-12)
    # the SIC order breaks the tie as the closed form sorts: its value exactly
    assert got.sum() == pytest.approx(alloc.value_bps_hz[0], rel=1e-12)


def test_min_power_and_common_rate_agree() -> None:
    rng = np.random.default_rng(0)
    a = rng.uniform(10, 3000, size=(50, 3))
    c = max_common_rate(a, 2.0)
    np.testing.assert_allclose(min_total_power(a, np.repeat(c[:, None], 3, axis=1)), 2.0, rtol=1e-9)


def test_groups_short_of_power_are_the_weakest_ones() -> None:
    gains = np.array([[5000.0, 1000.0, 0.1]])  # the last needs (2**0.5 - 1) / 0.1 > 2 W
    short = groups_short_of_power(gains, np.array([0.5, 0.5, 0.5]), 2.0)
    assert short.tolist() == [[False, False, True]]


def test_point_power_is_optimal_power_to_the_bit() -> None:
    rng = np.random.default_rng(0)
    feasible = 0
    for _ in range(4000):
        n_groups = int(rng.integers(1, 10))
        gains = 10.0 ** rng.uniform(-4, 1, n_groups)
        if rng.random() < 0.2:
            gains[rng.random(n_groups) < 0.3] = 0.0  # empty groups
        if rng.random() < 0.1 and n_groups > 1:
            gains[1] = gains[0]  # a tie in the SIC order
        if rng.random() < 0.5:
            rates = rng.choice([0.0, 0.1, 0.5, 1.0, 2.0, rng.uniform(0, 3)], size=n_groups)
        else:
            rates = np.full(n_groups, rng.choice([0.0, 0.5, rng.uniform(0, 3)]))
        budget = float(10.0 ** rng.uniform(-2, 1))
        reference = optimal_power(gains, rates, budget)
        power, ok = point_power(gains, rates, budget)
        assert ok == bool(reference.feasible)
        np.testing.assert_array_equal(power, reference.power_w)
        assert np.array_equal(np.signbit(power), np.signbit(reference.power_w))
        feasible += ok
    assert 400 < feasible < 3600  # both outcomes exercised


def test_slot_rows_power_is_the_general_layouts_to_the_bit() -> None:
    """A trajectory's ``(N, G)`` gains with ``(G,)`` rates (gathered by row index) get the
    same powers, values and signs of zero as the same slots laid out ``(1, N, G)``."""
    rng = np.random.default_rng(1)
    for _ in range(300):
        n_groups = int(rng.integers(1, 7))
        gains = 10.0 ** rng.uniform(-4, 1, (int(rng.integers(1, 12)), n_groups))
        gains[rng.random(gains.shape) < 0.15] = 0.0  # empty groups
        if n_groups > 1:
            gains[rng.random(len(gains)) < 0.2, 1] = gains[0, 0]  # ties in the SIC order
        rates = rng.choice([0.0, 0.1, 0.5, 2.0, rng.uniform(0, 3)], size=n_groups)
        budget = float(10.0 ** rng.uniform(-2, 1))
        rows = optimal_power(gains, rates, budget)
        general = optimal_power(gains[None], np.broadcast_to(rates, gains.shape), budget)
        np.testing.assert_array_equal(rows.power_w, general.power_w[0])
        assert np.array_equal(np.signbit(rows.power_w), np.signbit(general.power_w[0]))
        np.testing.assert_array_equal(rows.value_bps_hz, general.value_bps_hz[0])
        np.testing.assert_array_equal(rows.feasible, general.feasible[0])


def test_segment_lengths_are_the_norms_of_the_moves_to_the_bit() -> None:
    rng = np.random.default_rng(2)
    q = rng.normal(0.0, 10.0 ** rng.uniform(-6, 4, (200, 1)), (200, 2))
    q[5] = q[4]  # a move of zero
    q[9, 0] = q[8, 0] = -0.0
    expected = np.linalg.norm(np.diff(q, axis=0), axis=-1)
    np.testing.assert_array_equal(segment_lengths(q), expected)


def test_planar_norm_is_numpys_norm_to_the_bit() -> None:
    rng = np.random.default_rng(4)
    grid = rng.normal(0.0, 10.0 ** rng.uniform(-6, 4, (30, 40, 1)), (30, 40, 2))
    grid[0, 0] = [0.0, -0.0]
    grid[1, :, 1] = np.nan
    np.testing.assert_array_equal(planar_norm(grid), np.linalg.norm(grid, axis=-1))
