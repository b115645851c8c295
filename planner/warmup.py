"""The warm-up: small problems that run every compiled kernel once (:func:`warm_up`).

The bundled paper example (``planner/examples/paper.json``) is planned with
``global`` with and without an airspace, and one online decision of each
policy is taken, so that every kernel meets the argument types it meets in
service.  What the plans say is not used.

It sits at the top of the planner's import graph, above everything it
exercises; the kernel decorator (:mod:`planner._jit`) stays a leaf.
"""

from __future__ import annotations

import copy
import json
import time
from importlib import resources
from typing import Any

from planner import _jit
from planner.certificate.certify import path_upper_bound
from planner.online.config import POLICIES, OnlineConfig
from planner.online.decision import decide
from planner.plan import plan
from planner.problem import problem_from_request

#: A boundary, a disk and a polygon across the straight line, so that the airspace paths
#: run too (a polygon blocker takes kernels that disks do not).
_AIRSPACE: dict[str, Any] = {
    "boundary_m": [[-60, -50], [60, -50], [60, 50], [-60, 50]],
    "no_fly": [
        {"name": "warm-up disk", "center_m": [-15.0, 2.0], "radius_m": 5.0},
        {"name": "warm-up polygon", "polygon_m": [[12, -4], [18, -3], [17, 5], [11, 4]]},
    ],
    "margin_m": 1.0,
}


def example_request() -> dict[str, Any]:
    """The bundled paper example as a request dictionary."""
    text = resources.files("planner").joinpath("examples/paper.json").read_text()
    request: dict[str, Any] = json.loads(text)
    return request


def exercise() -> None:
    """Plan and decide on the example: every kernel compiled (or loaded from the cache)."""
    base = example_request()
    with_zone = copy.deepcopy(base)
    with_zone["airspace"] = copy.deepcopy(_AIRSPACE)
    for request in (base, with_zone):
        problem = problem_from_request(request)
        plan(problem)
        if request is base:  # global's path certificate: the example's plan does not need it
            path_upper_bound(problem, max_levels=2)
        for policy in POLICIES:
            config = OnlineConfig.from_problem(problem, policy=policy)
            users = [problem.users_m[0, g] for g in range(problem.n_groups)]
            decision = decide(config, 1, config.start_m, users)
            decide(config, 2, decision.breaking_point_m, users)


def warm_up(*, every_path: bool = False) -> float:
    """Compile or load every kernel by planning small problems; returns the seconds taken.

    Does nothing (and returns 0.0) when the kernels are off (:func:`planner._jit.enabled`).
    The kernels the C extension serves need no warming (they load with the package);
    ``every_path`` also compiles their numba versions (``make warm``: the fallback, and
    the tests that compare the two, find them in numba's cache).
    """
    if not _jit.enabled():
        return 0.0
    started = time.perf_counter()
    exercise()
    if every_path and _jit.NATIVE:
        with _jit.native_switched(False):
            exercise()
    return time.perf_counter() - started
