"""Issue 25: the separation repair's complete fallback (prioritised planning on each UAV's
reachable lattice) and the proof that the ends force a conflict.

The crossing cases are fleetplan's (two lanes 20 m apart, ends swapped, d = 15, seeds
0-5), a head-on pair on one line, three lanes whose outer ends are swapped (all three meet
mid-horizon), and a wide X at d = 25; every result goes through the independent check.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, note, settings
from hypothesis import strategies as st

import planner.fleet.plan as fleet_plan
from planner import plan_request
from planner.errors import Infeasible
from planner.evaluation import straight_line
from planner.fleet import fleet_from_request
from planner.fleet._prioritised import Uav, _enclosing, forced_conflict, prioritised
from tests.planner.fleet.requests import ends_apart, fleet_request, off_degenerate, small_fleet
from tests.utils.fleet_check import check_fleet_result


def swapped(seed: int, bands: str, d: float = 15.0, spacing_m: float = 20.0) -> dict[str, Any]:
    """fleetplan's crossing lanes: two UAVs whose straight lines cross mid-horizon."""
    request = fleet_request(2, 3, seed=seed, spacing_m=spacing_m)
    a, b = request["uavs"]
    a["end_m"], b["end_m"] = list(b["end_m"]), list(a["end_m"])
    request["fleet"] = {"min_separation_m": d, "bands": bands}
    return request


def head_on(seed: int, bands: str) -> dict[str, Any]:
    request = swapped(seed, bands)
    a, b = request["uavs"]
    a["start_m"], a["end_m"] = [-40.0, 0.0], [40.0, 0.0]
    b["start_m"], b["end_m"] = [40.0, 0.0], [-40.0, 0.0]
    return request


def three_crossing(seed: int, bands: str, speed_mps: float) -> dict[str, Any]:
    """Three lanes 20 m apart, the outer ends swapped: all three meet at the origin."""
    request = fleet_request(3, 4, seed=seed, spacing_m=20.0)
    uavs = request["uavs"]
    uavs[0]["end_m"], uavs[2]["end_m"] = list(uavs[2]["end_m"]), list(uavs[0]["end_m"])
    for uav in uavs:
        uav["max_speed_mps"] = speed_mps
    request["fleet"] = {"min_separation_m": 15.0, "bands": bands}
    return request


def _counting(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls: list[int] = []
    original = fleet_plan._prioritised_repair

    def counted(*args: Any, **kwargs: Any) -> Any:
        calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(fleet_plan, "_prioritised_repair", counted)
    return calls


@pytest.mark.parametrize("bands", ["orthogonal", "shared"])
@pytest.mark.parametrize("seed", range(6))
def test_fleetplans_crossing_lanes_are_all_planned(seed: int, bands: str) -> None:
    request = swapped(seed, bands)
    result = plan_request(request)  # none is Infeasible any more
    check_fleet_result(request, result)
    assert result["min_separation_m"] >= 15.0 * (1 - 1e-9)


def test_the_local_repair_failing_falls_back_to_prioritised_planning(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    calls = _counting(monkeypatch)
    request = three_crossing(1, "orthogonal", speed_mps=11.0)  # local repair fails here
    result = plan_request(request)
    check_fleet_result(request, result)
    assert calls, "the fallback was not needed: pick another case"
    assert any("prioritised re-planning did" in note for note in result["notes"])
    assert len({name for row in result["association"] for name in row}) == 3
    # the same with that association fixed by the request
    calls.clear()
    groups = [g["name"] for g in request["groups"]]
    request["fleet"]["association"] = dict(zip(groups, result["association"][0], strict=True))
    result = plan_request(request)
    check_fleet_result(request, result)
    assert calls, "the fallback was not needed: pick another case"
    assert any("prioritised re-planning did" in note for note in result["notes"])


def test_what_the_local_repair_plans_is_planned_as_before(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    calls = _counting(monkeypatch)
    request = swapped(1, "orthogonal")  # one candidate fails locally, the next is repaired
    result = plan_request(request)
    check_fleet_result(request, result)
    assert not calls


@pytest.mark.parametrize("bands", ["orthogonal", "shared"])
def test_three_uavs_meeting_at_one_point_are_planned_apart(bands: str) -> None:
    request = three_crossing(0, bands, speed_mps=12.0)
    result = plan_request(request)
    check_fleet_result(request, result)


@pytest.mark.parametrize("seed", range(3))
def test_a_head_on_pair_is_planned_apart(seed: int) -> None:
    request = head_on(seed, "orthogonal")
    result = plan_request(request)
    check_fleet_result(request, result)


def test_a_wide_x_at_25_m_with_a_little_spare_path_is_planned() -> None:
    request = swapped(1, "orthogonal", d=25.0, spacing_m=40.0)
    for uav in request["uavs"]:
        uav["max_speed_mps"] = 12.0
    result = plan_request(request)
    check_fleet_result(request, result)


def test_too_little_spare_path_is_infeasible_naming_the_pair_and_why() -> None:
    request = swapped(1, "orthogonal", d=35.0, spacing_m=40.0)  # 10.6 m spare each
    with pytest.raises(Infeasible) as err:
        plan_request(request)
    text = str(err.value)
    assert "'uav1'" in text and "'uav2'" in text
    assert "spare path" in text and "even ignoring the minimum rates" in text


def test_ends_that_force_the_conflict_are_infeasible_at_once() -> None:
    # Both must fly (nearly) straight at full speed, and the lines cross at mid-horizon.
    request = swapped(0, "orthogonal", d=10.0, spacing_m=20.0)
    a, b = request["uavs"]
    a["start_m"], a["end_m"] = [-49.9, 0.0], [49.9, 0.0]
    b["start_m"], b["end_m"] = [0.0, -49.9], [0.0, 49.9]
    fp = fleet_from_request(request)
    assert fp is not None
    assert forced_conflict(fp.uavs, 10.0) is not None
    for method in ("global", "asm"):
        request["solver"] = {"method": method}
        with pytest.raises(Infeasible) as err:
            plan_request(request)
        text = str(err.value)
        assert "'uav1'" in text and "'uav2'" in text and "force" in text


def test_separated_ends_with_slack_are_not_called_forced() -> None:
    fp = fleet_from_request(swapped(1, "orthogonal"))
    assert fp is not None
    assert forced_conflict(fp.uavs, 15.0) is None


def test_prioritised_paths_keep_d_along_the_chords_by_dense_samples() -> None:
    fp = fleet_from_request(head_on(0, "orthogonal"))
    assert fp is not None
    lines = [Uav(p, None, straight_line(p)) for p in fp.uavs]
    q = prioritised(lines, 15.0, lambda _: True)
    assert q is not None
    t = np.linspace(0.0, 1.0, 401)[:, None]
    for n in range(fp.slots):
        a = q[0, n] + t * (q[0, n + 1] - q[0, n])
        b = q[1, n] + t * (q[1, n + 1] - q[1, n])
        assert np.linalg.norm(a - b, axis=1).min() >= 15.0 * (1 - 1e-9)
    for k, p in enumerate(fp.uavs):
        assert np.allclose(q[k, 0], p.start_m) and np.allclose(q[k, -1], p.end_m)
        assert np.all(np.linalg.norm(np.diff(q[k], axis=0), axis=1) <= p.max_step_m * (1 + 1e-9))


_radius = st.floats(0.0, 80.0)
_centre = st.tuples(st.floats(-50, 50), st.floats(-50, 50))


@settings(max_examples=150, deadline=None)
@given(c1=_centre, c2=_centre, r1=_radius, r2=_radius, seed=st.integers(0, 2**31))
def test_the_enclosing_circle_holds_the_whole_lens(
    c1: Any, c2: Any, r1: float, r2: float, seed: int
) -> None:
    a, b = np.array([c1], dtype=float), np.array([c2], dtype=float)
    centre, radius = _enclosing(a, np.array([r1]), b, np.array([r2]))
    rng = np.random.default_rng(seed)
    pts = a[0] + rng.uniform(-r1, r1, size=(4000, 2))
    lens = pts[
        (np.linalg.norm(pts - a[0], axis=1) <= r1) & (np.linalg.norm(pts - b[0], axis=1) <= r2)
    ]
    if len(lens):
        assert np.linalg.norm(lens - centre[0], axis=1).max() <= radius[0] * (1 + 1e-9) + 1e-9


@st.composite
def crossing_fleets(draw: Any) -> dict[str, Any]:
    """2-3 UAVs whose straight lines all pass one point mid-horizon, random d and bands."""
    k = draw(st.integers(2, 3))
    slots = draw(st.integers(3, 5))
    duration_s = 2.0 * slots
    d = draw(st.sampled_from([5.0, 10.0, 15.0]))
    speed = 10.0
    uavs = []
    base = draw(st.floats(0.0, 2 * math.pi))
    for i in range(k):
        angle = base + i * math.pi / k + draw(st.floats(-0.25, 0.25))
        half = draw(st.floats(0.3, 0.48)) * speed * duration_s
        off = (draw(st.floats(-3.0, 3.0)), draw(st.floats(-3.0, 3.0)))
        c, s = math.cos(angle), math.sin(angle)
        uavs.append(
            {
                "name": f"u{i}",
                "start_m": [round(off[0] - half * c, 3), round(off[1] - half * s, 3)],
                "end_m": [round(off[0] + half * c, 3), round(off[1] + half * s, 3)],
                "altitude_m": 25.0,
                "max_speed_mps": speed,
                "max_power_w": 2.0,
            }
        )
    assume(ends_apart(uavs, d))
    groups = [
        {
            "name": f"g{g}",
            "min_rate_bps_hz": 0.01,
            "users": [{"name": "v", "position_m": [float(x), float(y)]}],
        }
        for g, (x, y) in enumerate(draw(st.lists(_centre, min_size=2, max_size=3)))
    ]
    assume(off_degenerate(uavs, groups))
    bands = draw(st.sampled_from(["orthogonal", "shared"]))
    return small_fleet(uavs, groups, d, bands, slots)


@settings(
    max_examples=20,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
@given(crossing_fleets())
def test_random_crossing_fleets_are_planned_apart_or_refused_with_a_reason(
    request: dict[str, Any],
) -> None:
    note(repr(request))
    try:
        result = plan_request(request)
    except Infeasible as exc:
        text = str(exc)
        named = [u["name"] for u in request["uavs"] if f"'{u['name']}'" in text]
        assert len(named) >= 2 or "no association" in text, text
        assert "force" in text or "spare path" in text or "minimum rates" in text, text
        event("refused with a reason")
        return
    event("planned")
    check_fleet_result(request, result)


def test_when_no_association_is_repaired_one_uav_may_serve_every_group() -> None:
    # Each UAV serving its own groups keeps no separated paths here; one UAV serving every
    # group lets the other two, idle, give way (orthogonal bands: a plan, if a poorer one).
    request = three_crossing(0, "orthogonal", speed_mps=10.5)
    result = plan_request(request)
    check_fleet_result(request, result)
    servers = {name for row in result["association"] for name in row}
    assert len(servers) == 1
