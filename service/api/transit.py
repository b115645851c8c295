"""A live flight's planned transits: the planner's airspace geometry handed to the flight.

``mavlink_bridge`` never imports the planner, so the service plans the
transits of a flight with an airspace: :func:`transit_planner_for` gives the
controller a :data:`~mavlink_bridge.flight.transit.TransitPlanner` (the
shortest allowed path of :meth:`planner.airspace.zones.AirspaceGeometry.shortest_path`,
the visibility graph around the zones grown by the session's margin); the
hop's start is only known after take-off, so the controller calls it then.

Before anything is sent to the vehicle, :func:`check_transits` plans both
transits from what is known at the request (the vehicle's reported position
for the hop; for ``finish: rtl`` the way from the session's end point home)
and checks every leg with the flight's own target check: no allowed path,
or a leg the check refuses, is a 409 naming the leg.

Where the planner's margin leaves no path because the vehicle stands within
the margin of a zone (take-off from beside a zone), the path is planned again
around the zones as uploaded (margin 0), which is what the fence and the
target check enforce.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from mavlink_bridge.flight import TargetCheck
from mavlink_bridge.flight.transit import Transit, TransitPlanner
from planner.airspace.zones import Airspace, geometry, parse_airspace
from service.api.errors import ConflictError

__all__ = ["check_transits", "transit_planner_for"]

Point2 = tuple[float, float]


def _shortest(airspace: Airspace, start_m: Point2, end_m: Point2) -> list[Point2] | None:
    _, path = geometry(airspace).shortest_path(np.array(start_m), np.array(end_m))
    if path is None:
        return None
    return [(float(p[0]), float(p[1])) for p in path[1:]]


def transit_planner_for(config: dict[str, Any]) -> TransitPlanner | None:
    """The flight's transit planner for a session with an airspace (None without one)."""
    airspace = parse_airspace(config.get("airspace"))
    if airspace is None or (airspace.boundary_m is None and not airspace.no_fly):
        return None
    bare = dataclasses.replace(airspace, margin_m=0.0) if airspace.margin_m > 0 else None

    def plan(start_m: Point2, end_m: Point2) -> Sequence[Point2] | None:
        path = _shortest(airspace, start_m, end_m)
        if path is None and bare is not None:
            path = _shortest(bare, start_m, end_m)
        return path

    return plan


def _check(
    kind: str,
    planner: TransitPlanner,
    check: TargetCheck | None,
    start_m: Point2,
    end_m: Point2,
    what: str,
) -> dict[str, Any]:
    transit = Transit.plan(kind, planner, start_m, end_m)
    if transit is None:
        raise ConflictError(
            f"transit.{kind}: no allowed path {what}",
            leg=f"transit.{kind}",
            start_m=list(start_m),
            end_m=list(end_m),
        )
    while True:
        reason = None if check is None else check(transit.previous_m, transit.current_m)
        if reason is not None:
            raise ConflictError(
                f"transit.{kind}: {transit.label} refused: {reason}",
                leg=f"transit.{kind}",
                start_m=list(start_m),
                end_m=list(end_m),
            )
        if transit.last:
            return transit.view()
        transit.advance()


def check_transits(
    planner: TransitPlanner,
    check: TargetCheck | None,
    *,
    vehicle_m: Point2 | None,
    start_m: Point2,
    end_m: Point2,
    home_m: Point2 | None,
    finish: str,
) -> dict[str, Any]:
    """Plan the hop and (``finish: rtl``) the way home now; 409 naming the leg if impossible.

    Returns the planned paths (``{"hop": ..., "home": ...}``, the view of each).
    ``vehicle_m`` None (no position heard yet): the hop is planned after
    take-off only.
    """
    planned: dict[str, Any] = {}
    if vehicle_m is not None:
        planned["hop"] = _check(
            "hop",
            planner,
            check,
            vehicle_m,
            start_m,
            f"from the vehicle at ({vehicle_m[0]:.1f}, {vehicle_m[1]:.1f}) to q[0] "
            f"({start_m[0]:.1f}, {start_m[1]:.1f})",
        )
    home = home_m if home_m is not None else vehicle_m
    if finish == "rtl" and home is not None:
        planned["home"] = _check(
            "home",
            planner,
            check,
            end_m,
            home,
            f"from the end point ({end_m[0]:.1f}, {end_m[1]:.1f}) home "
            f"({home[0]:.1f}, {home[1]:.1f})",
        )
    return planned
