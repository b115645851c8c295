"""planner.certificate.bnb.maximise, shared layout: disks with common centres (the per-slot lens)
are tested with one distance per cell, and that gives the per-pair result bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from planner import problem_from_request
from planner.certificate import bnb
from planner.certificate.bnb import maximise
from planner.certificate.bounds import _lens_problems
from planner.power import min_total_power, slot_scorer
from tests.planner.conftest import paper_request

_SHARED_DISKS = bnb._SharedDisks


def _per_pair(disks: bnb.Disks, *, common: bool | None = None) -> bnb._SharedDisks:
    """The shared layout forced onto its per-(cell, problem) distances."""
    return _SHARED_DISKS(disks, common=False)


def _assert_same(
    problem_request: dict[str, object], monkeypatch: pytest.MonkeyPatch, **kwargs: object
) -> None:
    problem = problem_from_request(problem_request)
    trees, disks = _lens_problems(problem)
    rates, budget = problem.min_rate_bps_hz, problem.max_power_w
    assert bnb._SharedDisks(disks).common  # the lens: every slot's disks on the start and end
    for score in (
        slot_scorer(rates, budget),
        lambda a: budget - min_total_power(a, rates),
    ):
        new = maximise(trees, disks, score, **kwargs)  # type: ignore[arg-type]
        with monkeypatch.context() as patch:
            patch.setattr(bnb, "_SharedDisks", _per_pair)
            ref = maximise(trees, disks, score, **kwargs)  # type: ignore[arg-type]
        assert np.isfinite(ref.upper).any()
        for field in ("point_m", "value", "upper"):
            np.testing.assert_array_equal(getattr(new, field), getattr(ref, field))


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("slots", [2, 6, 40])
def test_lens_bound_equals_the_reference(
    seed: int, slots: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    rng = np.random.default_rng(seed)
    start = (float(rng.uniform(-60, 0)), float(rng.uniform(-20, 20)))
    end = (float(rng.uniform(0, 60)), float(rng.uniform(-20, 20)))
    least_s = float(np.hypot(end[0] - start[0], end[1] - start[1])) / 10.0  # at 10 m/s
    request = paper_request(
        seed,
        groups=int(rng.integers(1, 5)),
        users=int(rng.integers(1, 8)),
        slots=slots,
        duration_s=least_s * float(rng.uniform(1.05, 2.0)),
        start=start,
        end=end,
    )
    # A small cell budget as well, so that the over-budget drop is exercised.
    budget = int(rng.choice([64, 2048]))
    _assert_same(request, monkeypatch, rel_gap=1e-4, max_depth=30, max_cells=budget)


def _brute(centres: np.ndarray, radii: np.ndarray, centre: np.ndarray, half: np.ndarray):
    """Per (cell, problem) by definition: the nearest point of the box to each disk centre."""
    meets = np.ones((len(centre), len(centres)), dtype=bool)
    holds = np.ones_like(meets)
    for c in range(len(centre)):
        for b in range(len(centres)):
            for d in range(centres.shape[1]):
                nearest = np.clip(centres[b, d], centre[c] - half[c], centre[c] + half[c])
                meets[c, b] &= float(np.sum((nearest - centres[b, d]) ** 2)) <= radii[b, d] ** 2
                holds[c, b] &= float(np.sum((centre[c] - centres[b, d]) ** 2)) <= radii[b, d] ** 2
    return meets, holds


@pytest.mark.parametrize("common", [True, False])
def test_shared_disks_meet_and_hold_by_definition(common: bool) -> None:
    rng = np.random.default_rng(7)
    n_problems, n_cells = 9, 300
    centres = rng.uniform(-50, 50, (n_problems, 2, 2))
    if common:
        centres[:] = centres[:1]
    radii = rng.uniform(5, 60, (n_problems, 2))
    disks = bnb.Disks(tree=np.zeros(n_problems, dtype=int), centres=centres, radii=radii)
    lens = bnb._SharedDisks(disks)
    assert lens.common is common
    centre = rng.uniform(-80, 80, (n_cells, 2))
    half = rng.uniform(0.1, 10, (n_cells, 2))
    cols = np.flatnonzero(rng.random(n_problems) < 0.7)
    meets, holds = _brute(centres[cols], radii[cols], centre, half)
    assert meets.any() and not meets.all() and holds.any() and not holds.all()
    np.testing.assert_array_equal(lens.meets(centre, half, cols), meets)
    np.testing.assert_array_equal(lens.holds(centre, cols), holds)
    if common:  # the one-distance-per-cell path against the per-pair one, bit for bit
        pairs = bnb._SharedDisks(disks, common=False)
        np.testing.assert_array_equal(
            pairs.meets(centre, half, cols), lens.meets(centre, half, cols)
        )
