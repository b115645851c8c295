"""What a fleet session fixes at creation: :class:`FleetSessionConfig` (issue 25, no users).

A fleet session request is today's session request with ``uavs`` (each entry a ``uav``
object plus its ``name``) in place of ``uav`` and an optional ``fleet`` object
(/work/wt/CONTRACTS.md, "Request").  Every UAV becomes one single-UAV
:class:`~planner.online.config.OnlineConfig` over the shared horizon, channel and groups,
so each UAV's own decision is exactly today's decision for its groups.

A fleet of one (``uavs`` with one entry, no fixed association) is not a fleet: it is
today's session with ``uav`` = that entry minus ``name`` (:func:`single_session_request`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.errors import InvalidProblem, KinematicsInfeasible
from planner.online.config import SESSION_KEYS, OnlineConfig
from planner.strict import check_keys

BANDS = ("orthogonal", "shared")
FLEET_KEYS = frozenset({"bands", "min_separation_m", "association", "reassociate"})
#: Top-level keys of a fleet session request (``uav`` is refused with ``uavs``, by name).
FLEET_SESSION_KEYS = SESSION_KEYS | {"uavs", "fleet"}
DEFAULT_SEPARATION_M = 10.0
MAX_NAME_CHARS = 64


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

    def fleet_json(self) -> dict[str, Any]:
        """The result's ``fleet`` object: the rules as requested, names for the association."""
        association: Any = "auto"
        if self.association is not None:
            association = {
                g: self.names[k] for g, k in zip(self.group_names, self.association, strict=True)
            }
        return {
            "bands": self.bands,
            "min_separation_m": self.min_separation_m,
            "association": association,
            "reassociate": self.reassociate,
        }


def _uav_field(field: str, i: int) -> str:
    """``uav.start_m`` of UAV ``i``'s single request is ``uavs[i].start_m`` of the fleet's."""
    if field == "uav":
        return f"uavs[{i}]"
    return f"uavs[{i}].{field[4:]}" if field.startswith("uav.") else field


def _entries(request: Mapping[str, Any]) -> list[Mapping[str, Any]]:
    uavs = request["uavs"]
    if not isinstance(uavs, Sequence) or isinstance(uavs, str) or not uavs:
        raise InvalidProblem("uavs", "must be a non-empty list of UAV objects")
    names: list[str] = []
    for i, entry in enumerate(uavs):
        if not isinstance(entry, Mapping):
            raise InvalidProblem(f"uavs[{i}]", "must be an object")
        name = entry.get("name")
        if not isinstance(name, str) or not name.strip() or len(name) > MAX_NAME_CHARS:
            raise InvalidProblem(
                f"uavs[{i}].name", f"must be a non-empty string of at most {MAX_NAME_CHARS} chars"
            )
        if name in names:
            raise InvalidProblem(
                f"uavs[{i}].name", f"duplicate UAV name {name!r} (uavs[{names.index(name)}])"
            )
        names.append(name)
    return list(uavs)


def _fleet_object(request: Mapping[str, Any]) -> Mapping[str, Any]:
    fleet = request.get("fleet")
    if fleet is None:
        return {}
    if not isinstance(fleet, Mapping):
        raise InvalidProblem("fleet", "must be an object")
    check_keys(fleet, FLEET_KEYS, "fleet")
    return fleet


def _association(raw: Any, groups: Sequence[str], names: Sequence[str]) -> tuple[int, ...] | None:
    if raw is None or raw == "auto":
        return None
    if not isinstance(raw, Mapping):
        raise InvalidProblem("fleet.association", 'must be "auto" or an object {GROUP: UAV_NAME}')
    for key, value in raw.items():
        if key not in groups:
            raise InvalidProblem(
                f"fleet.association.{key}",
                f"unknown field: no group is named {key!r}; the groups are {', '.join(groups)}",
            )
        if value not in names:
            raise InvalidProblem(
                f"fleet.association.{key}",
                f"unknown UAV {value!r}; the UAVs are {', '.join(names)}",
            )
    for group in groups:
        if group not in raw:
            raise InvalidProblem(
                f"fleet.association.{group}", "missing: every group needs exactly one UAV"
            )
    return tuple(names.index(raw[g]) for g in groups)


def is_fleet_request(request: Any) -> bool:
    """The request names ``uavs`` (a fleet, of one or more)."""
    return isinstance(request, Mapping) and request.get("uavs") is not None


def single_session_request(request: Mapping[str, Any]) -> dict[str, Any] | None:
    """Today's session request for a fleet of one (``uavs`` of one entry, ``fleet`` absent or
    with ``association: "auto"``), else None.  The request is checked as a fleet first."""
    fleet_session_from_request(request, allow_single=True)
    entries = request["uavs"]
    association = _fleet_object(request).get("association", "auto")
    if len(entries) != 1 or association != "auto":
        return None
    out = {k: v for k, v in request.items() if k not in ("uavs", "fleet")}
    out["uav"] = {k: v for k, v in entries[0].items() if k != "name"}
    return out


def fleet_session_from_request(
    request: Any, *, allow_single: bool = False
) -> FleetSessionConfig | None:
    """A fleet session's configuration, or None when the request is not a fleet request.

    Raises :class:`~planner.errors.InvalidProblem` naming the field (``uavs[i].start_m``,
    ``fleet.association.g1``, ...).  A fleet of one is refused unless ``allow_single``
    (the caller then plans it as today's session: :func:`single_session_request`).
    """
    if not isinstance(request, Mapping):
        raise InvalidProblem("request", "must be a JSON object")
    if not is_fleet_request(request):
        if request.get("fleet") is not None:
            raise InvalidProblem("fleet", "goes with uavs only (a fleet of named UAVs)")
        return None
    if request.get("uav") is not None:
        raise InvalidProblem("uavs", "cannot be given together with uav (uav is a fleet of one)")
    check_keys(request, FLEET_SESSION_KEYS - {"uav"}, "")
    entries = _entries(request)
    names = tuple(str(e["name"]) for e in entries)
    fleet = _fleet_object(request)
    raw_groups = request.get("groups")
    if isinstance(raw_groups, Sequence) and all(
        isinstance(g, Mapping) and isinstance(g.get("name"), str) for g in raw_groups
    ):  # the association's keys first: an unknown one is named before the platform's checks
        _association(fleet.get("association", "auto"), [g["name"] for g in raw_groups], names)
    shared = {k: v for k, v in request.items() if k not in ("uavs", "fleet", "uav")}
    configs = []
    for i, entry in enumerate(entries):
        single = {**shared, "uav": {k: v for k, v in entry.items() if k != "name"}}
        try:
            config = OnlineConfig.from_request(single)
        except InvalidProblem as exc:
            message = exc.message.replace("uav.", f"uavs[{i}].")
            raise InvalidProblem(_uav_field(exc.field, i), message) from exc
        except KinematicsInfeasible as exc:
            reason = exc.reason.replace("uav.", f"uavs[{i}].")
            raise KinematicsInfeasible(_uav_field(exc.field_name, i), reason) from exc
        configs.append(config)
    groups = configs[0].group_names
    bands = fleet.get("bands", "orthogonal")
    if bands not in BANDS:
        raise InvalidProblem("fleet.bands", f"must be one of {', '.join(BANDS)}, got {bands!r}")
    if bands == "shared" and len(entries) > 1:
        raise InvalidProblem("fleet.bands", "fleet sessions with shared bands are not built yet")
    separation = fleet.get("min_separation_m", DEFAULT_SEPARATION_M)
    if (
        isinstance(separation, bool)
        or not isinstance(separation, int | float)
        or not math.isfinite(separation)
        or separation <= 0
    ):
        raise InvalidProblem("fleet.min_separation_m", "must be a number > 0 (metres)")
    reassociate = fleet.get("reassociate", False)
    if not isinstance(reassociate, bool):
        raise InvalidProblem("fleet.reassociate", "must be true or false")
    association = _association(fleet.get("association", "auto"), groups, names)
    if association is not None and reassociate:
        raise InvalidProblem("fleet.reassociate", "must be false with a fixed association")
    for key in ("start_m", "end_m"):
        for (i, a), (j, b) in itertools.combinations(enumerate(configs), 2):
            gap = float(np.linalg.norm(getattr(a, key) - getattr(b, key)))
            if gap < separation:
                raise InvalidProblem(
                    f"uavs[{j}].{key}",
                    f"is {gap:.6g} m from uavs[{i}].{key} ({names[i]!r}), closer than "
                    f"fleet.min_separation_m = {separation:g} m",
                )
    one = len(entries) == 1 and association is None
    if one and not allow_single:
        raise InvalidProblem("uavs", "a fleet of one is today's session (single_session_request)")
    for i, config in enumerate(configs):
        if config.kinematics is not None and not one:
            raise InvalidProblem(
                f"uavs[{i}].max_accel_mps2", "fleet sessions with kinematics are not built yet"
            )
    if configs[0].airspace is not None and not one:
        raise InvalidProblem("airspace", "fleet sessions with an airspace are not built yet")
    return FleetSessionConfig(
        names=names,
        uavs=tuple(configs),
        bands=str(bands),
        min_separation_m=float(separation),
        association=association,
        reassociate=reassociate,
    )
