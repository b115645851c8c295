"""A live flight checks each target against the airspace before it is sent."""

from __future__ import annotations

import itertools
from typing import Any

import pytest

from mavlink_bridge import airspace_target_check, errors
from mavlink_bridge.flight import FlightController
from tests.mavlink_bridge.bridge_helpers import ORIGIN
from tests.mavlink_bridge.fence.fence_helpers import AIRSPACE, AROUND
from tests.mavlink_bridge.flight.flight_helpers import ScriptedVehicle, fly_to_ready, of, settings

T0 = 1_800_000_000.0


def test_target_check_accepts_the_path_around_and_names_each_zone_it_breaks() -> None:
    check = airspace_target_check(AIRSPACE)
    assert check is not None
    for a, b in itertools.pairwise(AROUND):
        assert check((a[0], a[1]), (b[0], b[1])) is None
    assert check((-20.0, 0.0), (20.0, 0.0)) == (
        "segment (-20.0, 0.0) -> (20.0, 0.0) enters no-fly zone 'school'"
    )
    assert "enters no-fly zone 'mast'" in (check((25.0, -20.0), (25.0, 30.0)) or "")
    assert "leaves airspace.boundary_m" in (check((50.0, 0.0), (70.0, 0.0)) or "")
    assert check((-10.0, -20.0), (-10.0, -5.0)) is None  # up to the school's corner: touching
    assert check((0.0, 20.0), (0.0, 20.0)) is None  # hovering outside


def test_no_airspace_no_check_and_bad_airspace_names_the_field() -> None:
    assert airspace_target_check(None) is None
    assert airspace_target_check({"no_fly": [], "margin_m": 3}) is None
    with pytest.raises(errors.BridgeInputError) as info:
        airspace_target_check({"no_fly": [{"name": "m", "center_m": [0, 0], "radius_m": 0}]})
    assert info.value.field == "airspace.no_fly[0].radius_m"


def shifted(airspace: dict[str, Any], de: float, dn: float) -> dict[str, Any]:
    """The airspace moved by (de, dn) metres."""

    def move(p: list[float]) -> list[float]:
        return [p[0] + de, p[1] + dn]

    zones: list[dict[str, Any]] = []
    for zone in airspace["no_fly"]:
        if "polygon_m" in zone:
            zones.append({"name": zone["name"], "polygon_m": [move(p) for p in zone["polygon_m"]]})
        else:
            zones.append({**zone, "center_m": move(zone["center_m"])})
    return {"boundary_m": [move(p) for p in airspace["boundary_m"]], "no_fly": zones}


def test_flight_controller_never_sends_a_target_through_a_zone() -> None:
    # The scripted vehicle takes off at (0, 0): move the scene so that AROUND[0] is there.
    de, dn = -AROUND[0][0], -AROUND[0][1]
    check = airspace_target_check(shifted(AIRSPACE, de, dn))
    c = FlightController(
        settings(max_speed_mps=5.0, slot_duration_s=10.0), ORIGIN, (0.0, 0.0), T0,
        target_check=check,
    )  # fmt: skip
    fly_to_ready(c, ScriptedVehicle(), T0)
    assert c.state == "ready", c.reason
    assert of(c.decide(1, (-20.0 + de, -20.0 + dn), T0), "SET_POSITION_TARGET_GLOBAL_INT")
    out = c.decide(2, (0.0 + de, 15.0 + dn), T0 + 10)  # from (-20, -20): through the school
    assert not of(out, "SET_POSITION_TARGET_GLOBAL_INT")
    assert c.state == "failed" and "enters no-fly zone 'school'" in (c.reason or "")


def test_the_transit_to_q0_is_checked_too() -> None:
    # Taking off inside the school and flying to q[0] is refused before anything moves.
    c = FlightController(settings(), ORIGIN, (-50.0, -20.0), T0,
                         target_check=airspace_target_check(AIRSPACE))  # fmt: skip
    fly_to_ready(c, ScriptedVehicle(), T0, q0=(-50.0, -20.0))
    assert c.state == "failed" and "q[0] refused" in (c.reason or "")
    assert "enters no-fly zone 'school'" in (c.reason or "")
