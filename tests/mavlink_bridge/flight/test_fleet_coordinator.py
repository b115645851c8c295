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
    MemberMotion,
    SendTarget,
    aggregate_state,
    motion_min_distance_m,
    polyline_min_distance_m,
    segment_min_distance_m,
    transit_conflict,
)

STARTS = {"uav1": (0.0, 0.0), "uav2": (0.0, 50.0), "uav3": (0.0, 100.0)}


def ready(c: FleetCoordinator) -> FleetCoordinator:
    """Every member at its q[0] (out of ``preparing``): slots may be released."""
    for uav in c.names:
        assert c.member(uav, "ready", None, 0.0) == []
    return c


def coordinator(**kw: object) -> FleetCoordinator:
    return ready(FleetCoordinator(dict(STARTS), **{"min_separation_m": 10.0, "slots": 3, **kw}))  # type: ignore[arg-type]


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
    c = ready(FleetCoordinator({"a": (0.0, 0.0), "b": (20.0, 0.0)}, 10.0, 2))
    c.decide("a", 1, (20.0, 0.0), 0.0)
    assert all(isinstance(o, HoldVehicle) for o in c.decide("b", 1, (0.0, 0.0), 0.0))


def test_exactly_d_apart_is_allowed() -> None:
    c = ready(FleetCoordinator({"a": (0.0, 0.0), "b": (0.0, 10.0)}, 10.0, 1))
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


def test_no_slot_is_released_while_a_vehicle_is_still_on_its_hop() -> None:
    c = FleetCoordinator(dict(STARTS), 10.0, 3)
    c.member("uav1", "ready", None, 0.0)
    c.member("uav2", "ready", None, 0.0)  # uav3 still preparing: on its way to q[0]
    for uav, (x, y) in STARTS.items():
        assert c.decide(uav, 1, (x + 10, y), 0.0) == []
    assert c.released == 0 and not c.ready
    out = c.member("uav3", "ready", None, 1.0)  # the last one at q[0] releases slot 1
    assert [(o.uav, o.slot) for o in out if isinstance(o, SendTarget)] == [
        ("uav1", 1), ("uav2", 1), ("uav3", 1)
    ]  # fmt: skip


def test_crossing_hops_conflict_and_parallel_ones_do_not() -> None:
    # Two vehicles launched side by side whose hops to q[0] cross: a conflict, named.
    hops = {"a": [(0.0, 0.0), (40.0, 40.0)], "b": [(40.0, 0.0), (0.0, 40.0)],
            "c": [(100.0, 0.0), (100.0, 40.0)]}  # fmt: skip
    assert transit_conflict(hops, 10.0) == (pytest.approx(0.0), "a", "b")
    parallel = {"a": [(0.0, 0.0), (0.0, 40.0)], "b": [(20.0, 0.0), (20.0, 40.0)]}
    assert transit_conflict(parallel, 10.0) is None
    assert transit_conflict(parallel, 25.0) == (pytest.approx(20.0), "a", "b")
    # A vehicle holding at its q[0] (a path of one point) beside another's hop.
    holding = {"a": [(0.0, 0.0)], "b": [(5.0, -20.0), (5.0, 20.0)]}
    assert transit_conflict(holding, 10.0) == (pytest.approx(5.0), "a", "b")
    # A planned transit (a polyline around a zone) is checked leg by leg.
    around = {"a": [(0.0, 0.0), (0.0, 50.0), (50.0, 50.0)], "b": [(25.0, 55.0), (25.0, 100.0)]}
    assert transit_conflict(around, 10.0) == (pytest.approx(5.0), "a", "b")


@settings(max_examples=200, deadline=None)
@given(pt, pt, pt, pt)
def test_polyline_distance_is_the_least_of_a_fine_sampling(
    a0: tuple[float, float], a1: tuple[float, float], b0: tuple[float, float],
    b1: tuple[float, float],
) -> None:  # fmt: skip
    d = polyline_min_distance_m([a0, a1], [b0, b1])
    samples = [
        math.dist(
            (a0[0] + i / 200 * (a1[0] - a0[0]), a0[1] + i / 200 * (a1[1] - a0[1])),
            (b0[0] + j / 200 * (b1[0] - b0[0]), b0[1] + j / 200 * (b1[1] - b0[1])),
        )
        for i in range(201)
        for j in range(201)
    ]
    assert d <= min(samples) + 1e-9
    assert d >= min(samples) - 3.0  # the sampling's step: 400 m * sqrt(2) / 200


def test_timed_motions_with_different_arrivals() -> None:
    # a reaches (10, 0) at t = 1 and stays; b comes from (30, 0) at 10 m/s and arrives at t = 1.5
    a = [(0.0, (0.0, 0.0)), (1.0, (10.0, 0.0))]
    b = [(0.0, (30.0, 0.0)), (1.5, (15.0, 0.0))]
    assert motion_min_distance_m(a, b) == pytest.approx(5.0)
    assert motion_min_distance_m([(0.0, (0.0, 0.0))], [(0.0, (3.0, 4.0))]) == pytest.approx(5.0)
    lagging = MemberMotion((0.0, 0.0), (20.0, 0.0), 10.0)
    assert lagging.knots() == [(0.0, (0.0, 0.0)), (2.0, (20.0, 0.0))]


def test_vehicles_too_close_by_telemetry_hold_every_vehicle() -> None:
    c = coordinator()
    far = {u: MemberMotion(p) for u, p in STARTS.items()}
    assert c.observe(far, 1.0) == [] and c.min_flown_m == pytest.approx(50.0)
    close = {**far, "uav2": MemberMotion((0.0, 8.0))}
    out = c.observe(close, 2.0)
    assert {o.uav for o in out if isinstance(o, HoldVehicle)} == {"uav1", "uav2", "uav3"}
    assert c.state is FleetState.HOLDING
    assert c.reason is not None and "uav1 and uav2 are 8.00 m apart" in c.reason
    assert c.view()["min_flown_distance_m"] == pytest.approx(8.0)


def test_a_lagging_vehicle_predicted_too_close_holds_before_it_gets_there() -> None:
    # uav1 lags at (0, 0) still flying to (40, 0); uav2 already waits at its target (20, 5):
    # now 20.6 m apart, but uav1's way passes 5 m from it.
    c = FleetCoordinator({"uav1": (0.0, 0.0), "uav2": (20.0, 5.0)}, 10.0, 3)
    ready(c)
    motions = {"uav1": MemberMotion((0.0, 0.0), (40.0, 0.0), 5.0),
               "uav2": MemberMotion((20.0, 5.0), (20.0, 5.0), 5.0)}  # fmt: skip
    out = c.observe(motions, 3.0)
    assert {o.uav for o in out} == {"uav1", "uav2"}
    assert c.reason is not None and "would come within 5.00 m" in c.reason
    # Side by side at the same speed: no hold.
    c2 = ready(FleetCoordinator({"uav1": (0.0, 0.0), "uav2": (0.0, 20.0)}, 10.0, 3))
    abreast = {"uav1": MemberMotion((0.0, 0.0), (40.0, 0.0), 5.0),
               "uav2": MemberMotion((0.0, 20.0), (40.0, 20.0), 5.0)}  # fmt: skip
    assert c2.observe(abreast, 3.0) == [] and c2.state is FleetState.FLYING
