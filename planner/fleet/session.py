"""What a fleet session fixes at creation: :class:`FleetSessionConfig` (issue 25, no users).

A fleet session request is today's session request with ``uavs`` (each entry a ``uav``
object plus its ``name``) in place of ``uav`` and an optional ``fleet`` object
(/work/wt/CONTRACTS.md, "Request").  Every UAV becomes one single-UAV
:class:`~planner.online.config.OnlineConfig` over the shared horizon, channel and groups,
so each UAV's own decision is exactly today's decision for its groups.

A fleet of one (``uavs`` with one entry) is not a fleet: it is today's session with
``uav`` = that entry minus ``name`` (:func:`single_session_request`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.errors import InvalidProblem, KinematicsInfeasible
from planner.fleet.problem import (
    _check_separated as check_separated,
)  # one rule for plans and sessions
from planner.online.config import OnlineConfig
from planner.uavs import BANDS, parse_uavs, rename_field, renamed, single_request

DEFAULT_SEPARATION_M = 10.0


@dataclass(frozen=True)
class FleetSessionConfig:
    """Everything a fleet session fixes: one :class:`OnlineConfig` per UAV and the fleet rules.

    ``association[g]`` is the index of the UAV serving group ``g`` in every slot (None:
    ``auto``, chosen at slot 1 and kept, or per slot when ``reassociate``).
    """

    names: tuple[str, ...]
    uavs: tuple[OnlineConfig, ...]
    bands: str = "orthogonal"
    min_separation_m: float = DEFAULT_SEPARATION_M
    association: tuple[int, ...] | None = None
    reassociate: bool = False

    def __post_init__(self) -> None:
        if len(self.names) != len(self.uavs) or not self.uavs:
            raise InvalidProblem("uavs", "one name per UAV, at least one UAV")
        if self.bands not in BANDS:
            raise InvalidProblem("fleet.bands", f"must be one of {', '.join(BANDS)}")
        if self.association is not None and self.reassociate:
            raise InvalidProblem("fleet.reassociate", "must be false with a fixed association")

    @property
    def slots(self) -> int:
        return self.uavs[0].slots

    @property
    def group_names(self) -> tuple[str, ...]:
        return self.uavs[0].group_names

    @property
    def policy(self) -> str:
        return self.uavs[0].policy

    @property
    def slot_duration_s(self) -> float:
        return self.uavs[0].slot_duration_s

    @property
    def starts_m(self) -> np.ndarray:
        """``(K, 2)``: every UAV's start point."""
        return np.stack([c.start_m for c in self.uavs])

    @property
    def ends_m(self) -> np.ndarray:
        """``(K, 2)``: every UAV's end point."""
        return np.stack([c.end_m for c in self.uavs])


def is_fleet_request(request: Any) -> bool:
    """The request names ``uavs`` (a fleet, of one or more)."""
    return isinstance(request, Mapping) and "uavs" in request


def single_session_request(request: Mapping[str, Any]) -> dict[str, Any] | None:
    """Today's session request for a fleet of one (``uav`` = the entry minus ``name``), else
    None (no ``uavs``, or several).  ``uavs`` and ``fleet`` are checked first."""
    fleet = parse_uavs(request)
    if fleet is None or len(fleet.names) != 1:
        return None
    return single_request(request, 0)


def fleet_session_from_request(request: Any) -> FleetSessionConfig | None:
    """A fleet session's configuration; None when the request is not a fleet (``uav``, or
    ``uavs`` of one entry: :func:`single_session_request`).

    Raises :class:`~planner.errors.InvalidProblem` naming the field (``uavs[i].start_m``,
    ``fleet.association.g1``, ...; :func:`planner.uavs.parse_uavs` checks ``uavs`` and
    ``fleet``, each UAV is checked as today's session's ``uav``).
    """
    if not isinstance(request, Mapping):
        raise InvalidProblem("request", "must be a JSON object")
    fleet = parse_uavs(request)
    if fleet is None or len(fleet.names) < 2:
        return None
    configs = []
    for i in range(len(fleet.names)):
        try:
            with renamed(i):
                config = OnlineConfig.from_request(single_request(request, i))
        except KinematicsInfeasible as exc:
            reason = exc.reason.replace("uav.", f"uavs[{i}].")
            raise KinematicsInfeasible(rename_field(exc.field_name, i), reason) from exc
        configs.append(config)
    options = fleet.options
    check_separated(fleet, tuple(configs))
    association = None
    if options.association is not None:
        association = tuple(
            fleet.names.index(options.association[g]) for g in configs[0].group_names
        )
    return FleetSessionConfig(
        names=fleet.names,
        uavs=tuple(configs),
        bands=options.bands,
        min_separation_m=options.min_separation_m,
        association=association,
        reassociate=options.reassociate,
    )
