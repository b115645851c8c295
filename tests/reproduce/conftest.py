"""Small instances of the reproduction's scenarios, built as ``skycast reproduce`` builds them."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

import planner
from planner.simulation.mobility import Area
from service.reproduce.experiments import Settings, request, user_pool

#: Start and end of the small instances (those of ``skycast reproduce``).
SMALL = Settings(seeds=(0, 1), start_m=(-20.0, 0.0), end_m=(20.0, 0.0))


def small_request(
    seed: int,
    *,
    users: int = 3,
    groups: int = 3,
    duration_s: float = 8.0,
    slots: int = 4,
    method: str = "global",
    max_power_w: float = 2.0,
    min_rate_bps_hz: float = 0.25,
) -> dict[str, Any]:
    """G groups of the first ``users`` users of the seed's pool (nested in ``users``)."""
    return request(
        SMALL,
        list(user_pool(seed)[:groups, :users]),
        duration_s=duration_s,
        slots=slots,
        min_rate_bps_hz=min_rate_bps_hz,
        method=method,
        max_power_w=max_power_w,
    )


def solve(req: dict[str, Any]) -> planner.PlanResult:
    return planner.plan(planner.problem_from_request(req))


def simulate(req: dict[str, Any], seed: int, **kw: Any) -> dict[str, Any]:
    """The online mode against random-way-point users in the 50 m disk."""
    problem = planner.problem_from_request(req)
    return planner.simulate(problem, seed=seed, area=Area(np.zeros(2), 50.0), **kw)


@pytest.fixture
def make_request() -> Callable[..., dict[str, Any]]:
    return small_request


@pytest.fixture
def plan_of() -> Callable[[dict[str, Any]], planner.PlanResult]:
    return solve


@pytest.fixture
def online_run() -> Callable[..., dict[str, Any]]:
    return simulate
