"""Issue 25: the fleet ``asm`` (planner.fleet.asm), block coordinate ascent."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.alternation.alternate import alternate
from planner.errors import InvalidProblem
from planner.evaluation import evaluate, straight_line
from planner.fleet.asm import FleetState, NoSimpleStart, asm_fleet, simple_start
from planner.fleet.evaluate import chord_min_distances, fleet_rates
from planner.fleet.plan import plan_request
from planner.fleet.problem import FleetProblem, fleet_from_request
from planner.problem import problem_from_request
from tests.utils.fleet_check import check_fleet_result

PAPER = Path(__file__).resolve().parents[3] / "planner" / "examples" / "paper.json"


def _request(
    lanes_m: list[float],
    centres_m: list[tuple[float, float]],
    *,
    bands: str = "orthogonal",
    association: Any = "auto",
    users: int = 5,
    reassociate: bool = False,
    min_separation_m: float = 10.0,
) -> dict[str, Any]:
    base = json.loads(PAPER.read_text())
    rng = np.random.default_rng(1)
    uavs = [
        {**copy.deepcopy(base["uav"]), "name": f"a{k}", "start_m": [-40.0, y], "end_m": [40.0, y]}
        for k, y in enumerate(lanes_m)
    ]
    groups = [
        {
            "name": f"g{g}",
            "min_rate_bps_hz": 0.25,
            "users": [
                {"name": f"u{u}", "position_m": [float(x), float(y)]}
                for u, (x, y) in enumerate(np.asarray(c) + rng.normal(0.0, 6.0, (users, 2)))
            ],
        }
        for g, c in enumerate(centres_m)
    ]
    return {
        "uavs": uavs,
        "horizon": base["horizon"],
        "channel": base["channel"],
        "groups": groups,
        "solver": {"method": "asm"},
        "fleet": {
            "bands": bands,
            "min_separation_m": min_separation_m,
            "association": association,
            "reassociate": reassociate,
        },
    }


SIX = [(-30.0, -50.0), (0.0, -45.0), (30.0, -50.0), (-30.0, 50.0), (0.0, 45.0), (30.0, 50.0)]


def _fleet(request: dict[str, Any]) -> FleetProblem:
    fp = fleet_from_request(request)
    assert fp is not None
    return fp


def _check(fp: FleetProblem, result: FleetState) -> None:
    """Monotone history, separation along the chords, minimum rates and budgets."""
    assert np.all(np.diff(result.history) >= -1e-12)
    d = fp.min_separation_m
    assert chord_min_distances(result.q_m).min() >= d * (1 - 1e-9)
    # Independently of the closed form: dense samples along every slot's chords.
    t = np.linspace(0.0, 1.0, 201)[:, None, None, None]
    q = result.q_m
    along = q[None, :, :-1] + t * (q[None, :, 1:] - q[None, :, :-1])  # (T, K, N, 2)
    for j in range(fp.n_uavs):
        for k in range(j):
            gap = np.linalg.norm(along[:, j] - along[:, k], axis=-1)
            assert gap.min() >= d * (1 - 1e-9)
    rates = fleet_rates(fp, result.q_m, result.assoc, result.power_w)
    present = fp.uavs[0].present
    assert np.all(rates[present] >= fp.uavs[0].min_rate_bps_hz[np.nonzero(present)[1]] - 1e-12)
    assert abs(rates.sum() - result.history[-1]) <= 1e-9 * max(1.0, rates.sum())
    for k, problem in enumerate(fp.uavs):
        served = result.assoc == k
        assert np.all(result.power_w[k][~served] == 0.0)
        assert np.all(result.power_w[k].sum(axis=-1) <= problem.max_power_w * (1 + 1e-12))
        steps = np.linalg.norm(np.diff(q[k], axis=0), axis=-1)
        assert np.all(steps <= problem.max_step_m * (1 + 1e-9))
        assert np.array_equal(q[k][0], problem.start_m)
        assert np.array_equal(q[k][-1], problem.end_m)


def test_orthogonal_fleet_of_one_is_the_single_uav_asm_exactly() -> None:
    request = json.loads(PAPER.read_text())
    request["solver"] = {"method": "asm"}
    problem = problem_from_request(request)
    q0 = straight_line(problem)
    p0 = evaluate(problem, q0).power_w
    single = alternate(problem, q0, p0, "asm", problem.max_iterations)
    fp = FleetProblem(("a",), (problem,), "orthogonal", 10.0, (0,) * problem.n_groups, False)
    zero = np.zeros(problem.present.shape, dtype=np.intp)
    fleet = asm_fleet(fp, FleetState(q0[None], zero, p0[None]))
    assert np.array_equal(fleet.q_m[0], single.evaluation.breaking_points_m)
    assert np.array_equal(fleet.power_w[0], single.evaluation.power_w)
    assert list(fleet.history) == single.history
    assert fleet.converged == single.converged


def test_three_uavs_orthogonal_rise_keep_separation_and_rates() -> None:
    fp = _fleet(_request([-20.0, 0.0, 20.0], SIX))
    start = simple_start(fp)
    result = asm_fleet(fp, start)
    _check(fp, result)
    assert result.history[-1] > result.history[0]


def test_reassociation_per_slot_is_never_worse_than_one_association() -> None:
    once = _fleet(_request([-20.0, 20.0], SIX[:4]))
    per_slot = _fleet(_request([-20.0, 20.0], SIX[:4], reassociate=True))
    fixed = asm_fleet(once, simple_start(once))
    moving = asm_fleet(per_slot, simple_start(per_slot))
    _check(once, fixed)
    _check(per_slot, moving)
    assert moving.history[0] >= fixed.history[0] - 1e-9


def test_crossing_uavs_stay_apart_along_the_chords() -> None:
    # a0 flies the north lane but serves the south group and a1 the reverse: both want to
    # cross the other's lane; the separation must hold at every instant, not only at q[n].
    request = _request(
        [6.0, -6.0], [(0.0, -40.0), (0.0, 40.0)], association={"g0": "a0", "g1": "a1"}
    )
    fp = _fleet(request)
    result = asm_fleet(fp, simple_start(fp))
    _check(fp, result)
    assert result.history[-1] > result.history[0]
    assert chord_min_distances(result.q_m).min() <= 10.0 * 1.01  # the constraint binds


def test_shared_band_rises_keeps_separation_and_rates() -> None:
    fp = _fleet(_request([-20.0, 20.0], SIX[:4], bands="shared", users=3))
    result = asm_fleet(fp, simple_start(fp))
    _check(fp, result)
    assert result.history[-1] >= result.history[0]


def test_kinematics_are_refused_by_name() -> None:
    request = _request([-20.0, 20.0], SIX[:2])
    for uav in request["uavs"]:
        uav["max_accel_mps2"] = 40.0
    fp = _fleet(request)
    q = np.stack([straight_line(p) for p in fp.uavs])
    assoc = np.zeros(fp.uavs[0].present.shape, dtype=np.intp)
    with pytest.raises(InvalidProblem, match=r"solver\.method"):
        asm_fleet(fp, FleetState(q, assoc, np.zeros((2, *assoc.shape))))


@pytest.mark.parametrize("bands", ["orthogonal", "shared"])
def test_asm_requests_pass_the_independent_fleet_check(bands: str) -> None:
    request = _request([-20.0, 0.0, 20.0], SIX, bands=bands, users=3)
    result = plan_request(request)
    check_fleet_result(request, result)
    assert result["method"] == "asm"
    assert result["upper_bound_bps_hz"] is None
    totals = [row["total_rate_bps_hz"] for row in result["iterations"]]
    assert totals == sorted(totals)
    assert totals[-1] == pytest.approx(result["total_rate_bps_hz"], rel=1e-12)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    gap_m=st.floats(10.0, 40.0),
    bands=st.sampled_from(["orthogonal", "shared"]),
)
def test_random_two_uav_fleets_keep_the_separation(seed: int, gap_m: float, bands: str) -> None:
    rng = np.random.default_rng(seed)
    centres = [(float(x), float(y)) for x, y in rng.uniform(-60.0, 60.0, (3, 2))]
    request = _request([gap_m / 2, -gap_m / 2], centres, bands=bands, users=2)
    fp = _fleet(request)
    try:
        start = simple_start(fp)
    except NoSimpleStart:
        return  # no straight-line start (rates): nothing to check
    _check(fp, asm_fleet(fp, start))


def test_crossing_straight_lines_start_from_the_separation_repair() -> None:
    # The lanes swap: a0 flies (-40, 6) -> (40, -6), a1 the mirror; their straight lines meet.
    request = _request([6.0, -6.0], [(0.0, -40.0), (0.0, 40.0)])
    request["uavs"][0]["end_m"] = [40.0, -6.0]
    request["uavs"][1]["end_m"] = [40.0, 6.0]
    fp = _fleet(request)
    start = simple_start(fp)
    assert chord_min_distances(start.q_m).min() >= 10.0 * (1 - 1e-9)
    _check(fp, asm_fleet(fp, start))
