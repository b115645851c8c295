"""The fleet coordinator (sans-IO): separation before release, failsafes hold the others."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavlink_bridge.errors import BridgeInputError
from mavlink_bridge.flight.fleet import (
    FleetCoordinator,
    FleetState,
    HoldVehicle,
    SendTarget,
    aggregate_state,
    segment_min_distance_m,
)

STARTS = {"uav1": (0.0, 0.0), "uav2": (0.0, 50.0), "uav3": (0.0, 100.0)}


def coordinator(**kw: object) -> FleetCoordinator:
    return FleetCoordinator(dict(STARTS), **{"min_separation_m": 10.0, "slots": 3, **kw})  # type: ignore[arg-type]


def test_a_slot_is_released_only_when_every_uav_decided_it() -> None:
    c = coordinator()
    assert c.decide("uav1", 1, (10.0, 0.0), 0.0) == []
    assert c.decide("uav2", 1, (10.0, 50.0), 0.0) == []
    out = c.decide("uav3", 1, (10.0, 100.0), 0.0, payload={"x": 1})
    assert [type(o) for o in out] == [SendTarget] * 3
    assert [o.uav for o in out] == ["uav1", "uav2", "uav3"]
    assert out[2] == SendTarget("uav3", 1, (10.0, 100.0), {"x": 1})
    assert c.released == 1 and c.state is FleetState.FLYING


def test_slots_are_released_in_order_when_a_later_one_comes_first() -> None:
    c = coordinator()
    for uav, (x, y) in STARTS.items():
        assert c.decide(uav, 2, (x + 20, y), 0.0) == []
    out: list[object] = []
    for uav, (x, y) in STARTS.items():
        out += c.decide(uav, 1, (x + 10, y), 0.0)
    assert [(o.uav, o.slot) for o in out if isinstance(o, SendTarget)] == [
        ("uav1", 1), ("uav2", 1), ("uav3", 1), ("uav1", 2), ("uav2", 2), ("uav3", 2)
    ]  # fmt: skip


def test_crossing_segments_hold_every_vehicle_and_name_the_pair() -> None:
    c = coordinator()
    # uav1 and uav2 swap places: their chords cross in the middle of the slot.
    c.decide("uav1", 1, (0.0, 50.0), 1.0)
    c.decide("uav2", 1, (0.0, 0.0), 1.0)
    out = c.decide("uav3", 1, (0.0, 100.0), 1.0)
    assert all(isinstance(o, HoldVehicle) for o in out)
    assert {o.uav for o in out} == {"uav1", "uav2", "uav3"}
    assert c.state is FleetState.HOLDING and c.held_at == 1.0
    assert c.reason is not None and "uav1 and uav2" in c.reason and "slot 1" in c.reason
    assert c.released == 0
    assert c.decide("uav1", 2, (0.0, 0.0), 2.0) == []  # nothing more once held


def test_ends_far_apart_but_segments_close_is_a_violation() -> None:
    # Both ends 20 m apart, but the vehicles pass within 0 m in the slot: the chord check,
    # not an end-point check, is what catches it.
    assert segment_min_distance_m((0, 0), (20, 0), (20, 0), (0, 0)) == pytest.approx(0.0)
    c = FleetCoordinator({"a": (0.0, 0.0), "b": (20.0, 0.0)}, 10.0, 2)
    c.decide("a", 1, (20.0, 0.0), 0.0)
    assert all(isinstance(o, HoldVehicle) for o in c.decide("b", 1, (0.0, 0.0), 0.0))


def test_exactly_d_apart_is_allowed() -> None:
    c = FleetCoordinator({"a": (0.0, 0.0), "b": (0.0, 10.0)}, 10.0, 1)
    c.decide("a", 1, (30.0, 0.0), 0.0)
    out = c.decide("b", 1, (30.0, 10.0), 0.0)
    assert all(isinstance(o, SendTarget) for o in out) and c.state is FleetState.DONE
    assert c.min_distance_m == pytest.approx(10.0)


@pytest.mark.parametrize("failsafe", ["link_lost", "overridden", "stalled", "failed", "aborted"])
def test_a_failsafe_on_one_holds_the_others(failsafe: str) -> None:
    c = coordinator()
    assert c.member("uav1", "flying", None, 0.0) == []
    out = c.member("uav2", failsafe, "why", 3.0)
    held = {o.uav for o in out}
    assert {"uav1", "uav3"} <= held
    assert ("uav2" in held) == (failsafe == "link_lost")  # it must not fly on alone
    assert c.state is FleetState.HOLDING
    assert c.reason is not None and c.reason.startswith(f"uav2 {failsafe} (why)")
    assert c.member("uav3", "aborted", None, 3.1) == []  # the fleet's own hold: no echo


def test_terminal_members_are_not_held_again() -> None:
    c = coordinator()
    c.member("uav3", "overridden", None, 0.0)
    c2 = coordinator()
    c2.member("uav1", "done", None, 0.0)
    out = c2.member("uav2", "failed", None, 0.0)
    assert {o.uav for o in out} == {"uav3"}


def test_bad_inputs_are_refused() -> None:
    with pytest.raises(BridgeInputError, match="min_separation_m"):
        FleetCoordinator({"a": (0.0, 0.0)}, 0.0, 1)
    c = coordinator()
    with pytest.raises(BridgeInputError, match="uav"):
        c.decide("nobody", 1, (0.0, 0.0), 0.0)
    with pytest.raises(BridgeInputError, match="slot"):
        c.decide("uav1", 4, (0.0, 0.0), 0.0)


def test_aggregate_is_the_worst_member() -> None:
    assert aggregate_state(["flying", "done"]) == "flying"
    assert aggregate_state(["flying", "preparing"]) == "preparing"
    assert aggregate_state(["flying", "aborted"], holding=True) == "holding"
    assert aggregate_state(["flying", "link_lost"], holding=True) == "link_lost"
    assert aggregate_state(["done", "done"]) == "done"


coord = st.floats(-100, 100, allow_nan=False)
pt = st.tuples(coord, coord)


@settings(max_examples=200, deadline=None)
@given(pt, pt, pt, pt)
def test_closed_form_is_the_least_of_a_fine_sampling(
    a0: tuple[float, float],
    a1: tuple[float, float],
    b0: tuple[float, float],
    b1: tuple[float, float],
) -> None:
    d = segment_min_distance_m(a0, a1, b0, b1)
    samples = []
    for i in range(2001):
        t = i / 2000
        ax, ay = a0[0] + t * (a1[0] - a0[0]), a0[1] + t * (a1[1] - a0[1])
        bx, by = b0[0] + t * (b1[0] - b0[0]), b0[1] + t * (b1[1] - b0[1])
        samples.append(math.hypot(ax - bx, ay - by))
    assert d <= min(samples) + 1e-9
    assert d >= min(samples) - 0.5  # the sampling's step: at most 400 m/2000 * ... apart
