"""Airspace fixtures for the fence tests: the issue's example and plans around / through it."""

from __future__ import annotations

from typing import Any

import pymap3d

from mavlink_bridge import Origin
from tests.mavlink_bridge.bridge_helpers import ORIGIN, plan_result

# The request contract's example (issue 9), in the plan's east-north metres.
AIRSPACE: dict[str, Any] = {
    "boundary_m": [[-60, -40], [60, -40], [60, 40], [-60, 40]],
    "no_fly": [
        {"name": "school", "polygon_m": [[-10, -5], [5, -5], [5, 12], [-10, 12]]},
        {"name": "mast", "center_m": [25, 10], "radius_m": 6},
    ],
    "margin_m": 2,
}

# Keeps >= 2 m from every zone and inside the boundary (checked in the tests).
AROUND = [[-50.0, -20.0], [-20.0, -20.0], [20.0, -20.0], [40.0, 0.0], [50.0, 30.0]]
# Straight through the school.
THROUGH_SCHOOL = [[-50.0, 0.0], [-25.0, 0.0], [0.0, 0.0], [25.0, -20.0]]
# Through the mast's circle only (the chord passes 1.6 m from its centre).
THROUGH_MAST = [[-50.0, -20.0], [20.0, -20.0], [25.0, 25.0]]
# Out of the boundary only.
OUT_OF_BOUNDARY = [[-50.0, -20.0], [-70.0, -20.0], [-50.0, -30.0]]


def airspace_result(points: list[list[float]], **extra: Any) -> dict[str, Any]:
    """A plan result flying ``points`` with the airspace echo the planner adds."""
    return plan_result(points, slot_s=2.0, altitude_m=10.0, airspace=AIRSPACE, **extra)


def geodetic(point_m: list[float], origin: Origin = ORIGIN) -> Origin:
    """The geodetic position of a plan point, as an :class:`Origin` (for a mock's home)."""
    lat, lon, _ = pymap3d.enu2geodetic(
        point_m[0], point_m[1], 0.0, origin.lat_deg, origin.lon_deg, 0.0
    )
    return Origin(float(lat), float(lon), origin.alt_m)
