"""Issue 25: several UAVs (a fleet) over one set of multicast groups.

Fleets compose the single-UAV machinery: each UAV's path and power come from the
single-UAV planner on the sub-problem of the groups it serves, with an association layer
(which UAV serves which group) and a separation layer (never closer than
``fleet.min_separation_m`` along the chords) above it.  A fleet of one is not a fleet: it is
today's request (:func:`planner.problem.problem_from_request`), planned as today.

Modules, bottom up: :mod:`~planner.fleet.problem` (the request), :mod:`~planner.fleet.evaluate`
(rates in both band modes, separation in closed form), :mod:`~planner.fleet.result`,
:mod:`~planner.fleet.power`, :mod:`~planner.fleet.association`,
:mod:`~planner.fleet.separation`, :mod:`~planner.fleet.plan` (``global`` and the dispatch).
Online (fleet sessions): :mod:`~planner.fleet.session` (what a session fixes) and
:mod:`~planner.fleet.online` (one slot's decision for every UAV).
"""

from planner.fleet.evaluate import chord_min_distances, fleet_rates, pair_min_distance_m
from planner.fleet.plan import plan_fleet, plan_request
from planner.fleet.problem import (
    FleetPlatform,
    FleetProblem,
    fleet_from_request,
    fleet_platform_from_request,
)
from planner.fleet.result import FleetResult, FleetUav

__all__ = [
    "FleetPlatform",
    "FleetProblem",
    "FleetResult",
    "FleetUav",
    "chord_min_distances",
    "fleet_from_request",
    "fleet_platform_from_request",
    "fleet_rates",
    "pair_min_distance_m",
    "plan_fleet",
    "plan_request",
]
