"""Issue 25: the ``uavs`` list and the ``fleet`` object of a request, parsed and checked.

A request names its UAV either as ``uav`` (one UAV, as before) or as ``uavs``, a list of
objects with a ``name`` and every field ``uav`` takes::

    "uavs": [{"name": "a", "start_m": [0, 0], ...}, {"name": "b", ...}],
    "fleet": {"bands": "orthogonal" | "shared", "min_separation_m": 10,
              "association": "auto" | {GROUP: UAV_NAME, ...}, "reassociate": false}

This module checks the fleet-level structure only (names, the ``fleet`` object, the
association's names); every UAV's own fields are checked by
:func:`planner.problem.parse_platform` on :func:`single_request`, with the field renamed
from ``uav.*`` to ``uavs[i].*`` (:func:`renamed`).  A fleet of one is today's request with
``uav`` = its one entry minus ``name`` (:func:`single_request`): it plans as today, bit for
bit, by construction.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from planner.errors import InvalidProblem
from planner.strict import check_keys

#: The keys of the ``fleet`` object.
FLEET_KEYS = frozenset({"bands", "min_separation_m", "association", "reassociate"})
BANDS = ("orthogonal", "shared")
DEFAULT_MIN_SEPARATION_M = 10.0
MAX_NAME_CHARS = 64
#: Most UAVs in one request (every UAV is a single-UAV plan, the association search K^G).
MAX_UAVS = 16


@dataclass(frozen=True)
class FleetOptions:
    """The ``fleet`` object, checked; ``association`` None is ``auto``."""

    bands: str = BANDS[0]
    min_separation_m: float = DEFAULT_MIN_SEPARATION_M
    association: Mapping[str, str] | None = None
    reassociate: bool = False


@dataclass(frozen=True)
class UavList:
    """The ``uavs`` of a request: the names and the raw entries, in request order."""

    names: tuple[str, ...]
    entries: tuple[Mapping[str, Any], ...]
    options: FleetOptions


def _group_names(request: Mapping[str, Any]) -> list[str] | None:
    """The raw group names (None when ``groups`` is malformed: parse_platform reports it)."""
    groups = request.get("groups")
    if not isinstance(groups, Sequence) or isinstance(groups, str):
        return None
    names = [g.get("name") for g in groups if isinstance(g, Mapping)]
    return [n for n in names if isinstance(n, str)]


def _fleet_options(raw: Any, names: Sequence[str], groups: list[str] | None) -> FleetOptions:
    if raw is None:
        return FleetOptions()
    if not isinstance(raw, Mapping):
        raise InvalidProblem("fleet", "must be an object")
    check_keys(raw, FLEET_KEYS, "fleet")
    bands = raw.get("bands", BANDS[0])
    if bands not in BANDS:
        raise InvalidProblem("fleet.bands", f"must be one of {', '.join(BANDS)}, got {bands!r}")
    d = raw.get("min_separation_m", DEFAULT_MIN_SEPARATION_M)
    if isinstance(d, bool) or not isinstance(d, int | float) or not math.isfinite(d) or d <= 0:
        raise InvalidProblem("fleet.min_separation_m", f"must be a positive number, got {d!r}")
    reassociate = raw.get("reassociate", False)
    if not isinstance(reassociate, bool):
        raise InvalidProblem("fleet.reassociate", "must be true or false")
    association = raw.get("association", "auto")
    fixed: dict[str, str] | None = None
    if association != "auto":
        if not isinstance(association, Mapping):
            raise InvalidProblem(
                "fleet.association", 'must be "auto" or an object {GROUP: UAV_NAME}'
            )
        fixed = {}
        for key, value in association.items():
            path = f"fleet.association.{key}"
            if groups is not None and key not in groups:
                raise InvalidProblem(path, f"no group is named {key!r}")
            if not isinstance(value, str) or value not in names:
                raise InvalidProblem(
                    path, f"must name one of the uavs ({', '.join(names)}), got {value!r}"
                )
            fixed[str(key)] = value
        for group in groups or ():
            if group not in fixed:
                raise InvalidProblem(
                    f"fleet.association.{group}",
                    "is missing: a fixed association gives every group exactly one UAV",
                )
        if reassociate:
            raise InvalidProblem(
                "fleet.reassociate", "must be false with a fixed association (it fixes every slot)"
            )
    return FleetOptions(str(bands), float(d), fixed, reassociate)


def parse_uavs(request: Mapping[str, Any]) -> UavList | None:
    """The checked ``uavs`` and ``fleet`` of ``request``; None when it has no ``uavs``.

    Raises
    ------
    InvalidProblem
        ``uavs`` (together with ``uav``, not a non-empty list), ``uavs[i]``,
        ``uavs[i].name`` (missing, empty, too long, duplicate), ``fleet`` (without
        ``uavs``) and ``fleet.*``.
    """
    if "uavs" not in request:
        if "fleet" in request:
            raise InvalidProblem("fleet", "is only allowed with uavs (a list of named UAVs)")
        return None
    if "uav" in request:
        raise InvalidProblem("uavs", "give either uav (one UAV) or uavs (a fleet), not both")
    raw = request["uavs"]
    if not isinstance(raw, Sequence) or isinstance(raw, str) or not raw:
        raise InvalidProblem("uavs", "must be a non-empty list of UAV objects")
    if len(raw) > MAX_UAVS:
        raise InvalidProblem("uavs", f"at most {MAX_UAVS} UAVs are allowed, got {len(raw)}")
    names: list[str] = []
    for i, entry in enumerate(raw):
        if not isinstance(entry, Mapping):
            raise InvalidProblem(f"uavs[{i}]", "must be an object")
        if "name" not in entry:
            raise InvalidProblem(f"uavs[{i}].name", "is required")
        name = entry["name"]
        if not isinstance(name, str) or not name.strip():
            raise InvalidProblem(f"uavs[{i}].name", "must be a non-empty string")
        if len(name) > MAX_NAME_CHARS:
            raise InvalidProblem(f"uavs[{i}].name", f"must be at most {MAX_NAME_CHARS} characters")
        if name in names:
            raise InvalidProblem(f"uavs[{i}].name", f"duplicate UAV name {name!r}")
        names.append(name)
    options = _fleet_options(request.get("fleet"), names, _group_names(request))
    return UavList(tuple(names), tuple(raw), options)


def single_request(request: Mapping[str, Any], index: int) -> dict[str, Any]:
    """``request`` with ``uav`` = ``uavs[index]`` minus ``name``, without ``uavs``/``fleet``."""
    entry = request["uavs"][index]
    out = {key: value for key, value in request.items() if key not in ("uavs", "fleet")}
    out["uav"] = {key: value for key, value in entry.items() if key != "name"}
    return out


def rename_field(field: str, index: int) -> str:
    """``uav.start_m`` -> ``uavs[1].start_m`` (other fields unchanged)."""
    if field == "uav":
        return f"uavs[{index}]"
    if field.startswith("uav."):
        return f"uavs[{index}]{field[3:]}"
    return field


@contextmanager
def renamed(index: int | None) -> Iterator[None]:
    """Re-raise an :class:`InvalidProblem` naming ``uav.*`` as ``uavs[index].*``."""
    if index is None:
        yield
        return
    try:
        yield
    except InvalidProblem as exc:
        if exc.field == "uav" or exc.field.startswith("uav."):
            message = exc.message.replace("uav.", f"uavs[{index}].")
            raise InvalidProblem(rename_field(exc.field, index), message) from exc
        raise


__all__ = [
    "BANDS",
    "FLEET_KEYS",
    "FleetOptions",
    "UavList",
    "parse_uavs",
    "rename_field",
    "renamed",
    "single_request",
]
