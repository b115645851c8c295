"""Issue 25's reproduce experiments: ``fleet`` (rate vs 1-4 UAVs) and ``fleet_wzz``."""

from __future__ import annotations

import csv
import math

import pytest

from service.reproduce.claims import HELD, Row, fleet_verdict, wzz_verdict
from service.reproduce.experiments import EXPERIMENTS, Settings
from service.reproduce.fleet_scenarios import (
    WIDE_CENTRES_M,
    bench_request,
    single_uav_request,
    wide_request,
    wzz_request,
    wzz_tdma_bound_bps_hz,
)
from service.reproduce.report import write_csv
from service.reproduce.tasks import Outcome, execute
from tests.utils.fleet_check import check_fleet_result, fleet_planner_present


def test_wzz_bound_is_their_1_6612():
    assert wzz_tdma_bound_bps_hz() == pytest.approx(1.6612, abs=5e-5)
    # log2(1 + 0.1 * 1e-6 / (100^2 * 1e-14)) / 6 = log2(1001) / 6
    assert wzz_tdma_bound_bps_hz() == pytest.approx(math.log2(1001.0) / 6.0, rel=1e-12)


def test_wide_groups_are_300_m_apart_and_a_fleet_of_one_is_todays_request():
    req = wide_request(0, 1)
    assert "uav" in req and "uavs" not in req and "fleet" not in req
    four = wide_request(0, 4, "shared")
    assert [u["name"] for u in four["uavs"]] == ["uav1", "uav2", "uav3", "uav4"]
    assert four["fleet"]["bands"] == "shared"
    assert four["groups"] == req["groups"]  # the same users whatever the fleet
    centres = [
        [sum(u["position_m"][i] for u in g["users"]) / len(g["users"]) for i in (0, 1)]
        for g in four["groups"]
    ]
    for i, a in enumerate(WIDE_CENTRES_M):
        for b in WIDE_CENTRES_M[:i]:
            assert math.dist(a, b) >= 300.0
    assert all(math.dist(c, WIDE_CENTRES_M[i]) <= 50.0 for i, c in enumerate(centres))


def test_wzz_request_has_six_single_user_groups_in_their_units():
    req = wzz_request(3)
    assert len(req["groups"]) == 6 and all(len(g["users"]) == 1 for g in req["groups"])
    assert req["channel"] == {"ref_gain_db": -60.0, "noise_power_dbw": -140.0}
    assert {u["altitude_m"] for u in req["uavs"]} == {100.0}
    assert {u["max_power_w"] for u in req["uavs"]} == {0.1}


def test_bench_scenario_and_its_single_uav_requests():
    req = bench_request(0)
    assert len(req["uavs"]) == 3 and len(req["groups"]) == 6
    assert all(len(g["users"]) == 5 for g in req["groups"])
    assert req["horizon"] == {"duration_s": 10.0, "slots": 6}
    alone = single_uav_request(req, 2)
    assert alone["uav"]["start_m"] == req["uavs"][2]["start_m"] and "name" not in alone["uav"]


def test_fleet_experiments_are_registered_with_their_sweeps():
    runs = EXPERIMENTS["fleet"].build(Settings(seeds=(0, 1)))
    assert {r.params["K"] for r in runs} == {1.0, 2.0, 3.0, 4.0}
    assert {r.variant for r in runs} == {"orthogonal", "shared"}
    assert len(runs) == 2 * 4 * 2 and all(r.task.kind == "fleet" for r in runs)
    one = [r.task.key for r in runs if r.params["K"] == 1.0 and r.seed == 0]
    assert len(set(one)) == 1  # one UAV: the band mode does not matter, computed once
    wzz = EXPERIMENTS["fleet_wzz"].build(Settings(seeds=(3, 4)))
    assert {r.params["K"] for r in wzz} == {1.0, 2.0, 3.0} and {r.seed for r in wzz} == {3}


def _row(experiment: str, seed: int, k: int, bands: str, total: float, least: float) -> Row:
    run = next(
        r
        for r in EXPERIMENTS[experiment].build(Settings(seeds=(seed,)))
        if r.params["K"] == float(k) and r.variant == bands
    )
    rates = [least, total / 2 - least, total / 2] if total else []
    return Row(
        run,
        Outcome(
            status="ok",
            total_rate_bps_hz=total,
            verified=True,
            group_rates_bps_hz=rates,
            min_separation_m=None if k == 1 else 30.0,
            uav_breaking_points_m=[[[0.0, 0.0], [10.0, 0.0]]] * k,
        ),
    )


def test_fleet_verdict_holds_on_rising_rows_and_not_on_falling_ones(tmp_path):
    rising = [
        _row("fleet", s, k, b, 10.0 * k, 0.1 * k)
        for s in (0, 1)
        for k in (1, 2, 3, 4)
        for b in ("orthogonal", "shared")
    ]
    verdict = fleet_verdict(rising)
    assert verdict.verdict == HELD
    assert "`orthogonal`: mean total by K (1: 10.000, 2: 20.000" in verdict.measured
    assert (
        "raised on 2/2 seeds" in verdict.measured
        and "least UAV distance 30.0 m" in verdict.measured
    )
    falling = [
        _row("fleet", 0, k, b, 10.0 / k, 0.1) for k in (1, 2) for b in ("orthogonal", "shared")
    ]
    assert fleet_verdict(falling).verdict != HELD
    write_csv(tmp_path / "fleet.csv", rising)
    with (tmp_path / "fleet.csv").open(encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    assert rows[0]["least_group_rate_bps_hz"] == "0.1" and rows[-1]["min_separation_m"] == "30.0"


def test_wzz_verdict_states_the_bound_and_the_difference():
    rows = [
        _row("fleet_wzz", 0, k, b, 6.0 * k, 0.5 * k)
        for k in (1, 2, 3)
        for b in ("shared", "orthogonal")
    ]
    verdict = wzz_verdict(rows)
    assert "TDMA bound for one UAV 1.6612 bit/s/Hz per user" in verdict.measured
    assert "one UAV's least user / bound 0.301, its mean per user / bound 0.050" in verdict.measured
    rows[-1].outcome.upper_bound_bps_hz = 17.0  # below its total of 18
    assert "on 1 run(s) the total exceeds the reported upper bound" in wzz_verdict(rows).measured
    assert "NOMA superposition" in verdict.measured
    assert verdict.verdict == HELD


def test_fleet_figure_draws_from_rows(tmp_path):
    from service.reproduce.plots import draw

    rows = [
        _row("fleet_wzz", 0, k, b, 6.0 * k, 0.5 * k)
        for k in (1, 2, 3)
        for b in ("shared", "orthogonal")
    ]
    path = draw("fleet_wzz", rows, tmp_path)
    assert path is not None and path.read_bytes()[:4] == b"\x89PNG"


def test_a_fleet_task_of_one_uav_is_todays_plan_verified():
    run = next(r for r in EXPERIMENTS["fleet"].build(Settings(seeds=(0,))) if r.params["K"] == 1.0)
    outcome = execute(run.task)
    assert outcome.ok and outcome.verified, outcome.message
    assert len(outcome.uav_breaking_points_m) == 1 and outcome.min_separation_m is None
    assert len(outcome.group_rates_bps_hz) == 4
    assert outcome.least_group_rate_bps_hz >= 0.05 - 1e-9  # every slot keeps the minimum


@pytest.mark.skipif(not fleet_planner_present(), reason="planner.fleet is not merged")
def test_fleet_verification_accepts_a_right_result_and_rejects_a_wrong_rate():
    from service.reproduce.tasks import _verify_fleet
    from tests.planner.fleet.test_fleet_check import fleet_request, hovering_result

    for bands in ("orthogonal", "shared"):
        assert _verify_fleet(fleet_request(bands), hovering_result(bands))
    wrong = hovering_result()
    wrong["rates_bps_hz"][0][0] *= 1.01
    assert not _verify_fleet(fleet_request(), wrong)


@pytest.mark.skipif(not fleet_planner_present(), reason="planner.fleet is not merged")
@pytest.mark.parametrize("bands", ["orthogonal", "shared"])
def test_a_two_uav_fleet_task_runs_verified_and_passes_the_independent_check(bands):
    run = next(
        r
        for r in EXPERIMENTS["fleet"].build(Settings(seeds=(0,)))
        if r.params["K"] == 2.0 and r.variant == bands
    )
    outcome = execute(run.task)
    assert outcome.ok and outcome.verified, outcome.message
    assert len(outcome.uav_breaking_points_m) == 2
    assert outcome.min_separation_m is not None and outcome.min_separation_m >= 10.0
    import planner

    check_fleet_result(run.task.request, planner.plan_request(run.task.request))
