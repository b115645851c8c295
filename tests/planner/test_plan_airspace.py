"""The ``global`` pipeline with an airspace (planner.plan): each distinct path is checked
and refined once, with the same answers as checking and refining every seed."""

from __future__ import annotations

import copy
import importlib
from typing import Any

import numpy as np
import pytest

from planner import problem_from_request
from planner.airspace.zones import AirspaceGeometry, geometry, parse_airspace, resample_path
from planner.errors import AirspaceInfeasible
from planner.lattice.search import tube_refine
from planner.model import FloatArray
from planner.problem import Problem, shortest_length_m
from tests.planner.conftest import paper_request

plan_module = importlib.import_module("planner.plan")
problem_module = importlib.import_module("planner.problem")

#: Three zones across the paper's straight line (-40, 0) -> (40, 0).
AIRSPACE: dict[str, Any] = {
    "boundary_m": [[-60, -50], [60, -50], [60, 50], [-60, 50]],
    "no_fly": [
        {"name": "a", "polygon_m": [[-24, -5], [-16, -4], [-16, 5], [-24, 5]]},
        {"name": "b", "center_m": [0, 1], "radius_m": 5},
        {"name": "c", "center_m": [20, -2], "radius_m": 6},
    ],
    "margin_m": 1.0,
}


def _problem(seed: int = 0) -> Problem:
    request = paper_request(seed)
    request["airspace"] = AIRSPACE
    return problem_from_request(request)


def _paths(problem: Problem) -> list[FloatArray]:
    """An allowed path (the fewest-slot one) and the straight line (it crosses the zones)."""
    allowed = plan_module._airspace_path(problem)
    assert allowed is not None
    line = np.linspace(problem.start_m, problem.end_m, problem.slots + 1)
    return [allowed, line]


def test_airspace_ok_with_memo_answers_as_without() -> None:
    problem = _problem()
    allowed, line = _paths(problem)
    checked: dict[bytes, bool] = {}
    assert plan_module._airspace_ok(problem, allowed, checked)
    assert not plan_module._airspace_ok(problem, line, checked)
    assert plan_module._airspace_ok(problem, allowed) is True
    assert plan_module._airspace_ok(problem, line) is False
    assert sorted(checked.values()) == [False, True]
    # Answered from the memo: a copy of the same floats, not the same object.
    assert plan_module._airspace_ok(problem, allowed.copy(), checked)
    assert not plan_module._airspace_ok(problem, line.copy(), checked)
    assert not plan_module._airspace_ok(problem, None, checked)


def test_airspace_ok_memo_checks_each_path_once(monkeypatch: pytest.MonkeyPatch) -> None:
    problem = _problem()
    allowed, line = _paths(problem)
    assert problem.airspace is not None
    geom = geometry(problem.airspace, problem.max_step_m)
    calls: list[bytes] = []
    original = geom.path_allowed

    def counting(q: FloatArray) -> bool:
        calls.append(np.asarray(q).tobytes())
        return original(q)

    monkeypatch.setattr(geom, "path_allowed", counting)
    checked: dict[bytes, bool] = {}
    for _ in range(3):
        plan_module._airspace_ok(problem, allowed, checked)
        plan_module._airspace_ok(problem, line, checked)
    assert len(calls) == 2
    # A path that differs in one bit is a different path: checked again.
    nudged = allowed.copy()
    nudged[1, 0] = np.nextafter(nudged[1, 0], np.inf)
    plan_module._airspace_ok(problem, nudged, checked)
    assert len(calls) == 3


def test_refine_distinct_equals_refining_every_seed(monkeypatch: pytest.MonkeyPatch) -> None:
    problem = _problem(seed=3)
    allowed, _ = _paths(problem)
    other = plan_module.lattice_search(problem)
    assert other is not None
    seeds = [allowed, other, allowed.copy(), other.copy()]
    patch = 4.0 * plan_module.plan_lattice(problem, plan_module.search_box(problem)).spacing_m
    expected = [tube_refine(problem, q, patch, rounds=2) for q in seeds]
    refined: list[FloatArray] = []

    def counting(p: Problem, q: FloatArray, patch_m: float, rounds: int = 10) -> FloatArray:
        refined.append(q)
        return tube_refine(p, q, patch_m, rounds=rounds)

    monkeypatch.setattr(plan_module, "tube_refine", counting)
    got = plan_module._refine_distinct(problem, seeds, patch, 2)
    assert len(refined) == 2
    assert len(got) == len(seeds)
    for g, e in zip(got, expected, strict=True):
        np.testing.assert_array_equal(g, e)
    assert not np.array_equal(got[0], got[1])


def test_global_with_zones_keeps_the_path_allowed() -> None:
    problem = _problem(seed=1)
    result = plan_module.plan(problem)
    assert problem.airspace is not None
    assert geometry(problem.airspace, problem.max_step_m).path_allowed(result.breaking_points_m)
    assert result.airspace_clearance_m is not None
    assert result.airspace_clearance_m >= problem.airspace.margin_m - 1e-6


def test_shortest_length_is_the_graph_length_and_searched_once(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    problem = _problem()
    assert problem.airspace is not None
    direct, _ = geometry(problem.airspace).shortest_path(problem.start_m, problem.end_m)
    assert direct > float(np.linalg.norm(problem.end_m - problem.start_m))  # around the zones
    problem_module._shortest_length_m.cache_clear()
    calls: list[int] = []
    original = AirspaceGeometry.shortest_path

    def counting(self: AirspaceGeometry, *args: Any, **kwargs: Any) -> Any:
        calls.append(1)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(AirspaceGeometry, "shortest_path", counting)
    for _ in range(3):
        got = shortest_length_m(problem.airspace, problem.start_m.copy(), problem.end_m.copy())
        assert got == direct
    assert len(calls) == 1
    # Other end points (one ulp away) are searched: the key is the exact floats.
    nudged = problem.start_m.copy()
    nudged[1] = np.nextafter(nudged[1], np.inf)
    shortest_length_m(problem.airspace, nudged, problem.end_m)
    assert len(calls) == 2


def test_unreachable_end_still_raises_with_the_same_length() -> None:
    request = paper_request(0)
    request["airspace"] = AIRSPACE
    problem_module._shortest_length_m.cache_clear()
    for _ in range(2):  # the second answer comes from the cache
        with pytest.raises(AirspaceInfeasible) as caught:
            problem_from_request(_too_short(request))
        airspace = parse_airspace(AIRSPACE)
        assert airspace is not None
        length, _ = geometry(airspace).shortest_path(np.array([-40.0, 0.0]), np.array([40.0, 0.0]))
        assert caught.value.shortest_path_m == length


def _too_short(request: dict[str, Any]) -> dict[str, Any]:
    """The request with a speed that flies the straight line but not the way round the zones."""
    out = copy.deepcopy(request)
    duration = out["horizon"]["duration_s"]
    out["uav"]["max_speed_mps"] = 80.5 / duration
    return out


def test_fewest_slot_path_is_the_graph_path_and_shared_read_only() -> None:
    problem = _problem(seed=2)
    assert problem.airspace is not None
    geom = geometry(problem.airspace, problem.max_step_m)
    _, polyline = geom.shortest_path(problem.start_m, problem.end_m, problem.max_step_m)
    assert polyline is not None
    expected = resample_path(polyline, problem.slots, problem.max_step_m)
    assert expected is not None
    first = plan_module._airspace_path(problem)
    second = plan_module._airspace_path(problem)
    assert first is not None and second is not None
    np.testing.assert_array_equal(first, expected)
    np.testing.assert_array_equal(second, expected)
    assert first is not second
    first[1] += 1.0  # the caller's copy; the shared polyline is untouched
    np.testing.assert_array_equal(plan_module._airspace_path(problem), expected)
    start = np.ascontiguousarray(problem.start_m).tobytes()
    end = np.ascontiguousarray(problem.end_m).tobytes()
    shared = plan_module._fewest_slot_polyline(problem.airspace, problem.max_step_m, start, end)
    assert shared is not None and not shared.flags.writeable
