"""Airspace (issue 9): parsing, infeasibility, plans and online decisions that stay allowed.

Every path is checked by :mod:`tests.utils.airspace_check` (shapely on the
request's own zones, independent of :mod:`planner.airspace.zones`).
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import planner.airspace.zones
from planner import (
    Infeasible,
    InvalidProblem,
    OnlineConfig,
    OnlinePlanner,
    plan,
    plan_request,
    problem_from_request,
)
from planner.errors import AirspaceInfeasible
from tests.planner.conftest import paper_request
from tests.utils.airspace_check import assert_path_clear, segment_clearances_m

#: The README's example, placed across the paper's straight line (-40, 0) -> (40, 0).
AIRSPACE: dict[str, Any] = {
    "boundary_m": [[-60, -45], [60, -45], [60, 45], [-60, 45]],
    "no_fly": [
        {"name": "school", "polygon_m": [[-22, -6], [-14, -6], [-14, 6], [-22, 6]]},
        {"name": "mast", "center_m": [0, -1], "radius_m": 6},
        {"name": "tower", "center_m": [20, 2], "radius_m": 5},
    ],
    "margin_m": 1.0,
}


def _with(airspace: dict[str, Any] | None, seed: int = 0, **kw: Any) -> dict[str, Any]:
    request = paper_request(seed, **kw)
    if airspace is not None:
        request["airspace"] = copy.deepcopy(airspace)
    return request


# --------------------------------------------------------------------------- parsing


@pytest.mark.parametrize(
    ("airspace", "field"),
    [
        (
            {"no_fly": [{"center_m": [0, 30], "radius_m": 2}, {"center_m": [0, 0], "radius_m": 0}]},
            "airspace.no_fly[1].radius_m",
        ),
        (
            {"no_fly": [{"polygon_m": [[0, 20], [5, 25], [0, 25], [5, 20]]}]},
            "airspace.no_fly[0].polygon_m",
        ),
        ({"no_fly": [{"polygon_m": [[0, 20], [5, 20], [0, 20]]}]}, "airspace.no_fly[0].polygon_m"),
        ({"no_fly": [{"polygon_m": [[0, 20], [5, 20], [10, 20]]}]}, "airspace.no_fly[0].polygon_m"),
        ({"boundary_m": [[-60, -40], [60, 40], [60, -40], [-60, 40]]}, "airspace.boundary_m"),
        ({"margin_m": -1}, "airspace.margin_m"),
        ({"no_fly": [{"center_m": [0, 30]}]}, "airspace.no_fly[0].radius_m"),
        (
            {"no_fly": [{"center_m": [0, 30], "radius_m": 1, "polygon_m": [[0, 0]]}]},
            "airspace.no_fly[0]",
        ),
        ({"no_fly": [{"center_m": [0, 30], "radius_m": "3"}]}, "airspace.no_fly[0].radius_m"),
        ({"zones": []}, "airspace.zones"),
        (
            {
                "no_fly": [
                    {"name": "a", "center_m": [0, 30], "radius_m": 1},
                    {"name": "a", "center_m": [0, -30], "radius_m": 1},
                ]
            },
            "airspace.no_fly[1].name",
        ),
        ({"no_fly": [{"center_m": [-40, 1], "radius_m": 3}]}, "uav.start_m"),
        ({"no_fly": [{"center_m": [-40, 4], "radius_m": 3}], "margin_m": 2}, "uav.start_m"),
        ({"boundary_m": [[-30, -40], [60, -40], [60, 40], [-30, 40]]}, "uav.start_m"),
        ({"no_fly": [{"polygon_m": [[35, -5], [45, -5], [45, 5], [35, 5]]}]}, "uav.end_m"),
        (
            {"boundary_m": [[-41, -40], [41, -40], [41, 40], [-41, 40]], "margin_m": 2},
            "uav.start_m",
        ),
    ],
)
def test_bad_airspace_names_the_field(airspace: dict[str, Any], field: str) -> None:
    with pytest.raises(InvalidProblem) as info:
        problem_from_request(_with(airspace))
    assert info.value.field == field, str(info.value)


def test_normalised_airspace_is_a_valid_request_and_round_trips() -> None:
    raw = copy.deepcopy(AIRSPACE)
    raw["no_fly"][0]["polygon_m"].append([-22, -6])  # a closed ring is accepted
    parsed = planner.airspace.zones.parse_airspace(raw)
    assert parsed is not None
    echoed = parsed.to_dict()
    assert echoed["no_fly"][0]["polygon_m"] == AIRSPACE["no_fly"][0]["polygon_m"]
    assert planner.airspace.zones.parse_airspace(echoed) == parsed
    assert (
        planner.airspace.zones.parse_airspace(
            {"no_fly": [{"center_m": [0, 30], "radius_m": 1}]}
        ).to_dict()["no_fly"][0]["name"]
        == "zone 1"
    )


def test_paper_with_airspace_is_refused_in_one_line() -> None:
    with pytest.raises(InvalidProblem) as info:
        problem_from_request(_with(AIRSPACE, method="paper"))
    assert info.value.field == "solver.method"
    assert "airspace" in str(info.value) and "\n" not in str(info.value)


def test_a_wall_of_zones_makes_the_end_unreachable() -> None:
    wall = {
        "boundary_m": [[-60, -45], [60, -45], [60, 45], [-60, 45]],
        "no_fly": [
            {"name": f"w{k}", "polygon_m": [[-2, y], [2, y], [2, y + 21], [-2, y + 21]]}
            for k, y in enumerate(range(-60, 60, 20))
        ],
    }
    with pytest.raises(AirspaceInfeasible) as info:
        problem_from_request(_with(wall))
    assert not math.isfinite(info.value.shortest_path_m)  # one wall from -60 to 60: cut off
    short = {"no_fly": [{"name": "wall", "polygon_m": [[-2, -45], [2, -45], [2, 45], [-2, 45]]}]}
    with pytest.raises(Infeasible) as info2:
        problem_from_request(_with(short))
    message = str(info2.value)
    assert isinstance(info2.value, AirspaceInfeasible)
    length = info2.value.shortest_path_m
    assert 2 * math.hypot(40, 45) < length < 2 * math.hypot(40, 48)
    assert info2.value.max_path_m == pytest.approx(100.0)
    assert f"{length:.6g} m" in message and "N*S_max = 100 m" in message


def test_without_airspace_no_airspace_code_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    """A request without ``airspace`` takes exactly the code path it took before airspace existed:
    not one airspace function is called, and an explicit null is the same request."""

    def boom(*_: Any, **__: Any) -> None:
        raise AssertionError("airspace code ran for a request without airspace")

    for name in ("geometry", "path_clearance_m", "check_endpoint", "resample_path"):
        monkeypatch.setattr(planner.airspace.zones, name, boom)
    for module in (
        "planner.lattice.search",
        "planner.lattice.airspace",
        "planner.plan",
        "planner.online.decision",
        "planner.alternation.alternate",
        "planner.problem",
    ):
        mod = __import__(module, fromlist=["_"])
        for name in ("geometry", "path_clearance_m", "check_endpoint", "resample_path"):
            if hasattr(mod, name):
                monkeypatch.setattr(mod, name, boom)
    for method in ("asm", "global"):
        plain = plan_request(_with(None, 1, method=method))
        null = plan_request({**_with(None, 1, method=method), "airspace": None})
        assert plain["airspace"] is None and plain["airspace_clearance_m"] is None
        for key in (
            "breaking_points_m",
            "power_w",
            "rates_bps_hz",
            "total_rate_bps_hz",
            "upper_bound_bps_hz",
            "iterations",
        ):
            assert plain[key] == null[key]
    online = OnlinePlanner(OnlineConfig.from_problem(problem_from_request(_with(None, 2))))
    problem = problem_from_request(_with(None, 2))
    for _ in range(problem.slots):
        assert online.step(list(problem.users_m[0])).airspace_clearance_m is None


# --------------------------------------------------------------------------- offline plans


@pytest.mark.parametrize("method", ["asm", "global"])
def test_plans_go_around_the_zones_and_echo_the_airspace(method: str) -> None:
    request = _with(AIRSPACE, 0, method=method)
    result = plan_request(request)
    clearance = assert_path_clear(AIRSPACE, result["breaking_points_m"])
    assert result["airspace_clearance_m"] == pytest.approx(clearance, abs=1e-9)
    assert result["airspace_clearance_m"] >= AIRSPACE["margin_m"] - 1e-6
    assert result["airspace"] == planner.airspace.zones.parse_airspace(AIRSPACE).to_dict()  # type: ignore[union-attr]
    # The straight line crosses the zones, so the plan must have left it.
    straight = np.linspace([-40.0, 0.0], [40.0, 0.0], 7)
    assert min(segment_clearances_m(AIRSPACE, straight)) < 0
    steps = np.linalg.norm(np.diff(np.array(result["breaking_points_m"]), axis=0), axis=1)
    assert np.all(steps <= 10.0 * 10.0 / 6 * (1 + 1e-9))
    if method == "global":
        assert result["upper_bound_bps_hz"] >= result["total_rate_bps_hz"] - 1e-9


def test_zone_touching_the_start_is_left_without_entering_it() -> None:
    airspace = {
        "no_fly": [
            {"name": "shed", "polygon_m": [[-40, 0], [-30, 0], [-30, 10], [-40, 10]]},
            {"name": "pole", "center_m": [40, -3], "radius_m": 3},
        ]
    }
    for method in ("asm", "global"):
        result = plan_request(_with(airspace, 3, method=method))
        assert assert_path_clear(airspace, result["breaking_points_m"]) >= -1e-6
        assert result["breaking_points_m"][0] == [-40.0, 0.0]


zone = st.tuples(
    st.sampled_from(["circle", "square", "ell"]),
    st.floats(-25, 25),
    st.floats(-12, 12),
    st.floats(2, 7),
)


def _zones(spec: list[tuple[str, float, float, float]]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for k, (kind, x, y, r) in enumerate(spec):
        if kind == "circle":
            out.append({"name": f"z{k}", "center_m": [x, y], "radius_m": r})
        elif kind == "square":  # a convex quadrilateral
            corners = [[-r, -r], [r, -r], [0.5 * r, r], [-r, r]]
            out.append({"name": f"z{k}", "polygon_m": [[x + a, y + b] for a, b in corners]})
        else:  # an L: not convex
            corners = [
                [-r, -r],
                [r, -r],
                [r, -0.2 * r],
                [-0.2 * r, -0.2 * r],
                [-0.2 * r, r],
                [-r, r],
            ]
            out.append({"name": f"z{k}", "polygon_m": [[x + a, y + b] for a, b in corners]})
    return out


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    spec=st.lists(zone, min_size=1, max_size=3),
    margin=st.sampled_from([0.0, 0.5, 2.0]),
    boundary=st.booleans(),
    seed=st.integers(0, 50),
)
def test_every_method_keeps_every_segment_clear(
    spec: list[tuple[str, float, float, float]], margin: float, boundary: bool, seed: int
) -> None:
    airspace: dict[str, Any] = {"no_fly": _zones(spec), "margin_m": margin}
    if boundary:
        airspace["boundary_m"] = [[-55, -42], [55, -42], [55, 42], [0, 30], [-55, 42]]
    outcomes = 0
    for method in ("asm", "global"):
        try:
            problem = problem_from_request(_with(airspace, seed, method=method))
            result = plan(problem)
        except (InvalidProblem, Infeasible):
            continue  # start/end in a zone, or no way round: tested elsewhere
        outcomes += 1
        q = result.breaking_points_m
        assert assert_path_clear(airspace, q) >= margin - 1e-6
        assert result.airspace_clearance_m is not None
        assert result.airspace_clearance_m >= margin - 1e-6
        config = OnlineConfig.from_problem(
            problem, policy="greedy" if method == "asm" else "receding"
        )
        online = OnlinePlanner(config)
        users = list(problem.users_m[0])
        try:
            for _ in range(config.slots):
                online.step(users)
        except Infeasible:
            continue
        assert assert_path_clear(airspace, online.breaking_points_m) >= margin - 1e-6
        assert np.array_equal(online.breaking_points_m[-1], config.end_m)
    assume(outcomes > 0)


# --------------------------------------------------------------------------- online


def _detour_case() -> tuple[dict[str, Any], dict[str, Any]]:
    """A long wall just before the end; users north of it pull the UAV up, where the
    straight-line reachability (eq. qmobile without zones) still sees the end in reach."""
    airspace = {
        "no_fly": [{"name": "wall", "polygon_m": [[20, -8], [23, -8], [23, 30], [20, 30]]}],
        "margin_m": 1.0,
    }
    request = paper_request(0, slots=8, duration_s=12.0)
    for g, group in enumerate(request["groups"]):
        for u, user in enumerate(group["users"]):
            user["position_m"] = [-5.0 + 4 * u, 28.0 + 3 * g]
    request["airspace"] = airspace
    return request, airspace


@pytest.mark.parametrize("policy", ["greedy", "receding"])
def test_online_keeps_the_end_reachable_around_a_zone(policy: str) -> None:
    request, airspace = _detour_case()
    problem = problem_from_request(request)
    users = list(problem.users_m[0])
    online = OnlinePlanner(OnlineConfig.from_problem(problem, policy=policy))
    for _ in range(problem.slots):
        decision = online.step(users)
        assert decision.airspace_clearance_m is not None
        assert decision.airspace_clearance_m >= airspace["margin_m"] - 1e-6
    q = online.breaking_points_m
    assert_path_clear(airspace, q)
    assert np.array_equal(q[-1], problem.end_m) and online.decisions[-1].end_miss_m == 0.0
    if policy == "greedy":
        # The same users and horizon without the zone: the greedy path crosses the wall, and
        # at some slot its point sees the end within reach in a straight line but not around.
        plain = dict(request)
        plain.pop("airspace")
        blind = OnlinePlanner(OnlineConfig.from_problem(problem_from_request(plain)))
        for _ in range(problem.slots):
            blind.step(users)
        assert min(segment_clearances_m(airspace, blind.breaking_points_m)) < 0


def test_session_creation_checks_the_airspace() -> None:
    request, _ = _detour_case()
    body = {k: request[k] for k in ("uav", "horizon", "channel", "airspace")}
    body["groups"] = [{"name": g["name"], "min_rate_bps_hz": 0.25} for g in request["groups"]]
    config = OnlineConfig.from_request(body)
    assert config.airspace is not None
    bad = copy.deepcopy(body)
    bad["airspace"]["no_fly"][0]["polygon_m"] = [[-45, -5], [-35, -5], [-35, 5], [-45, 5]]
    with pytest.raises(InvalidProblem) as info:
        OnlineConfig.from_request(bad)
    assert info.value.field == "uav.start_m"


@pytest.mark.parametrize("method", ["asm", "global"])
def test_qos_lost_only_to_a_zone_names_the_slot_and_group(method: str) -> None:
    """The user of slot 3 stands 5 m off the straight line; a zone of 10 m around it keeps the
    UAV too far for 11.5 bit/s/Hz there, and only there."""
    request = paper_request(0, groups=1, users=1, method=method)
    xs = np.linspace(-40.0, 40.0, 7)[1:]
    request["groups"][0]["users"] = [{"name": "u", "track_m": [[float(x), 5.0] for x in xs]}]
    request["groups"][0]["min_rate_bps_hz"] = 11.5
    assert plan_request(copy.deepcopy(request))["total_rate_bps_hz"] > 0  # fine without it
    request["airspace"] = {"no_fly": [{"name": "park", "center_m": [0, 5], "radius_m": 10}]}
    with pytest.raises(Infeasible) as info:
        plan(problem_from_request(request))
    assert not isinstance(info.value, AirspaceInfeasible)
    assert [(s.slot, s.groups) for s in info.value.slots] == [(3, ("g1",))]
    assert 0 < info.value.max_common_min_rate_bps_hz < 11.5


def test_an_empty_airspace_is_allowed_and_has_no_clearance() -> None:
    result = plan_request(_with({}, 0, method="asm"))
    assert result["airspace"] == {"boundary_m": None, "no_fly": [], "margin_m": 0.0}
    assert result["airspace_clearance_m"] is None
    assert result["total_rate_bps_hz"] == plan_request(_with(None, 0, method="asm"))[
        "total_rate_bps_hz"
    ]


def test_an_energy_budget_with_airspace() -> None:
    """Issue 12's budget with an airspace: a budget the plan keeps anyway is fine (the path is
    the airspace plan's); a binding one is refused (issue 12's rule) naming the field."""
    request = _with(AIRSPACE, 0, method="asm")
    plain = plan_request(copy.deepcopy(request))
    request["uav"]["energy_budget_j"] = 1.01 * plain["propulsion_energy_j"]
    result = plan_request(copy.deepcopy(request))
    assert result["breaking_points_m"] == plain["breaking_points_m"]
    assert assert_path_clear(AIRSPACE, result["breaking_points_m"]) >= AIRSPACE["margin_m"] - 1e-6
    request["uav"]["energy_budget_j"] = 0.995 * plain["propulsion_energy_j"]
    with pytest.raises(InvalidProblem) as info:
        plan_request(request)
    assert info.value.field == "uav.energy_budget_j"
