"""planner.bnb_batch.maximise_shared gives planner.bnb.maximise's result, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from planner import problem_from_request
from planner.bnb import maximise
from planner.bnb_batch import maximise_shared
from planner.bounds import _lens_problems
from planner.power import min_total_power, slot_scorer
from tests.planner.conftest import paper_request


def _assert_same(problem_request: dict[str, object], **kwargs: object) -> None:
    problem = problem_from_request(problem_request)
    trees, disks = _lens_problems(problem)
    rates, budget = problem.min_rate_bps_hz, problem.max_power_w
    for score in (
        slot_scorer(rates, budget),
        lambda a: budget - min_total_power(a, rates),
    ):
        ref = maximise(trees, disks, score, **kwargs)  # type: ignore[arg-type]
        new = maximise_shared(trees, disks, score, **kwargs)  # type: ignore[arg-type]
        assert np.isfinite(ref.upper).any()
        for field in ("point_m", "value", "upper"):
            np.testing.assert_array_equal(getattr(new, field), getattr(ref, field))


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("slots", [2, 6, 40])
def test_lens_bound_equals_the_reference(seed: int, slots: int) -> None:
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
    _assert_same(request, rel_gap=1e-4, max_depth=30, max_cells=int(rng.choice([64, 2048])))


def test_moving_users_fall_back_to_the_reference() -> None:
    request = paper_request(3, slots=5)
    for group in request["groups"]:  # type: ignore[attr-defined]
        for user in group["users"]:
            p = np.array(user.pop("position_m"))
            user["track_m"] = [list(p + k) for k in range(5)]
    _assert_same(request, rel_gap=1e-4, max_depth=20, max_cells=512)
