"""Independent airspace check for tests: shapely directly on the request's ``airspace`` object.

It shares no code with :mod:`planner.airspace.zones` (no offsets, no prepared
geometry, no visibility graph): every segment of a path is a shapely
``LineString`` measured against the zones as the request states them (circles
exactly, as a distance to the centre), so a planner bug cannot hide in a
helper that makes the same mistake.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from shapely.geometry import LineString, Point, Polygon

#: Numerical slack of the check (m): the planner may touch its margin to within 1e-7 m.
TOL_M = 1e-6


def segment_clearances_m(
    airspace: Mapping[str, Any], path_m: Sequence[Sequence[float]]
) -> list[float]:
    """Per segment of ``path_m``: the smallest distance to a zone or to the boundary
    (negative when the segment enters a zone or leaves the boundary)."""
    q = np.asarray(path_m, dtype=float)
    boundary = airspace.get("boundary_m")
    outer = None if boundary is None else Polygon(boundary)
    out: list[float] = []
    for a, b in itertools.pairwise(q):
        seg = LineString([a, b]) if np.any(a != b) else Point(a)
        best = np.inf
        if outer is not None:
            best = outer.exterior.distance(seg) if outer.covers(seg) else -1.0
        for zone in airspace.get("no_fly") or []:
            if "polygon_m" in zone:
                shape = Polygon(zone["polygon_m"])
                d = (
                    -1.0
                    if shape.intersects(seg) and not shape.touches(seg)
                    else shape.distance(seg)
                )
            else:
                d = Point(zone["center_m"]).distance(seg) - float(zone["radius_m"])
            best = min(best, d)
        out.append(float(best))
    return out


def assert_path_clear(airspace: Mapping[str, Any], path_m: Sequence[Sequence[float]]) -> float:
    """Assert every segment keeps ``margin_m`` from every zone and the boundary; return the
    path's clearance."""
    margin = float(airspace.get("margin_m", 0.0))
    clear = segment_clearances_m(airspace, path_m)
    bad = [(k + 1, c) for k, c in enumerate(clear) if c < margin - TOL_M]
    assert not bad, f"segments (slot, clearance m) closer than margin {margin}: {bad}"
    return min(clear)
