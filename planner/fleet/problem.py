"""Issue 25: a fleet planning problem as plain data, and its construction from a request.

A fleet is one single-UAV :class:`~planner.problem.Problem` per UAV (each the request with
``uav`` = that UAV's entry, so every UAV sees the same horizon, channel, groups, users,
airspace and solver), plus the fleet's options: the bands, the least separation ``d`` and
the association.  The request's fleet structure is checked by :mod:`planner.uavs`; each
UAV's own fields by :func:`planner.problem.problem_from_request`, errors renamed to
``uavs[i].*``.  A request with ``uav``, or with ``uavs`` of one entry, is not a fleet
(:func:`fleet_from_request` returns None): it plans as today, bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from planner.errors import InvalidProblem
from planner.problem import (
    DISTANCE_RTOL,
    PLATFORM_KEYS,
    REQUEST_KEYS,
    Platform,
    Problem,
    check_finite,
    parse_platform,
    problem_from_request,
)
from planner.strict import check_keys
from planner.uavs import UavList, parse_uavs, renamed, single_request

T = TypeVar("T", bound=Platform)


@dataclass(frozen=True)
class FleetProblem:
    """A fleet of K >= 2 UAVs over one set of groups (CONTRACTS.md, issue 25).

    ``uavs[k]`` is UAV k's single-UAV problem over *all* groups (the same groups, users,
    horizon, channel, airspace and method for every k); ``association[g]`` the UAV index
    that serves group g in every slot (None: ``auto``, the planner chooses).
    """

    names: tuple[str, ...]
    uavs: tuple[Problem, ...]
    bands: str
    min_separation_m: float
    association: tuple[int, ...] | None
    reassociate: bool

    @property
    def n_uavs(self) -> int:
        return len(self.uavs)

    @property
    def slots(self) -> int:
        return self.uavs[0].slots

    @property
    def group_names(self) -> tuple[str, ...]:
        return self.uavs[0].group_names

    @property
    def n_groups(self) -> int:
        return len(self.group_names)

    @property
    def method(self) -> str:
        return self.uavs[0].method

    def options_dict(self) -> dict[str, Any]:
        """The result's ``fleet`` object: the options as requested (association by names)."""
        return {
            "bands": self.bands,
            "min_separation_m": self.min_separation_m,
            "association": "auto"
            if self.association is None
            else {
                g: self.names[k] for g, k in zip(self.group_names, self.association, strict=True)
            },
            "reassociate": self.reassociate,
        }


@dataclass(frozen=True)
class FleetPlatform:
    """Issue 25, online sessions: the fleet's platforms (no users, no solver) and options."""

    names: tuple[str, ...]
    platforms: tuple[Platform, ...]
    bands: str
    min_separation_m: float
    association: tuple[int, ...] | None
    reassociate: bool
    #: The raw group objects of the request (as :func:`planner.problem.parse_platform`).
    groups: tuple[Any, ...]


def _fleet_list(request: Any, top_keys: frozenset[str]) -> UavList | None:
    check_finite(request)
    if not isinstance(request, Mapping):
        raise InvalidProblem("request", "must be a JSON object")
    check_keys(request, top_keys, "")
    fleet = parse_uavs(request)
    return None if fleet is None or len(fleet.names) < 2 else fleet


def _check_separated(fleet: UavList, platforms: tuple[Platform, ...]) -> None:
    """Starts (and ends) closer than ``d``: InvalidProblem naming the later UAV's point."""
    d = fleet.options.min_separation_m
    for key in ("start_m", "end_m"):
        for j in range(1, len(platforms)):
            for i in range(j):
                a: Any = getattr(platforms[i], key)
                b: Any = getattr(platforms[j], key)
                gap = float(np.linalg.norm(a - b))
                if gap < d * (1.0 - DISTANCE_RTOL):
                    raise InvalidProblem(
                        f"uavs[{j}].{key}",
                        f"is {gap:.6g} m from uavs[{i}].{key} (UAV {fleet.names[i]!r}); "
                        f"the fleet's min_separation_m is {d:g}",
                    )


def _options(fleet: UavList, first: Platform) -> dict[str, Any]:
    """The fleet options' fields of :class:`FleetProblem` and :class:`FleetPlatform`."""
    options = fleet.options
    association = None
    if options.association is not None:
        association = tuple(fleet.names.index(options.association[g]) for g in first.group_names)
    return {
        "bands": options.bands,
        "min_separation_m": options.min_separation_m,
        "association": association,
        "reassociate": options.reassociate,
    }


def _parse(
    request: Any, top_keys: frozenset[str], build: Callable[[dict[str, Any]], T]
) -> tuple[UavList, tuple[T, ...]] | None:
    fleet = _fleet_list(request, top_keys)
    if fleet is None:
        return None
    solver = request.get("solver")
    if isinstance(solver, Mapping) and solver.get("method") == "paper":
        raise InvalidProblem(
            "solver.method",
            f"paper plans one UAV (this fleet has {len(fleet.names)}); use global or asm",
        )
    per_uav = []
    for i in range(len(fleet.names)):
        with renamed(i):
            per_uav.append(build(single_request(request, i)))
    uavs = tuple(per_uav)
    for i, p in enumerate(uavs):
        if p.altitude_range is not None:
            raise InvalidProblem(
                f"uavs[{i}].altitude_m",
                "a range is not supported in fleets (yet): give a number",
            )
    _check_separated(fleet, uavs)
    return fleet, uavs


def fleet_from_request(request: Any) -> FleetProblem | None:
    """The :class:`FleetProblem` of a plan request with ``uavs`` of two or more UAVs.

    None when it is not a fleet: ``uav`` given, or ``uavs`` with one entry (both plan as
    today, :func:`planner.problem.problem_from_request`).

    Raises
    ------
    InvalidProblem
        naming the first bad field (``uavs``, ``uavs[i].name``, ``uavs[i].start_m``,
        ``fleet.association.<group>``, ``solver.method`` for ``paper``, ...).
    """
    parsed = _parse(request, REQUEST_KEYS, problem_from_request)
    if parsed is None:
        return None
    fleet, uavs = parsed
    return FleetProblem(names=fleet.names, uavs=uavs, **_options(fleet, uavs[0]))


def fleet_platform_from_request(
    request: Any, *, top_keys: frozenset[str] = PLATFORM_KEYS, users_required: bool = False
) -> FleetPlatform | None:
    """Issue 25, sessions: the fleet's platforms and options of a request without solver.

    ``top_keys`` are the top-level keys the caller accepts (sessions: their SESSION_KEYS);
    ``users_required`` as :func:`planner.problem.parse_platform`.  None when not a fleet
    (``uav``, or ``uavs`` of one entry: parse it as today).  Raises InvalidProblem naming
    the field, as :func:`fleet_from_request`.
    """
    groups: list[Any] = []

    def build(single: dict[str, Any]) -> Platform:
        platform, raw = parse_platform(single, users_required=users_required, top_keys=top_keys)
        groups[:] = raw
        return platform

    parsed = _parse(request, top_keys, build)
    if parsed is None:
        return None
    fleet, platforms = parsed
    return FleetPlatform(
        names=fleet.names,
        platforms=platforms,
        groups=tuple(groups),
        **_options(fleet, platforms[0]),
    )


__all__ = ["FleetPlatform", "FleetProblem", "fleet_from_request", "fleet_platform_from_request"]
