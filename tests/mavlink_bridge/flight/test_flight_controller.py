"""FlightController with a fake clock and a scripted vehicle: every state and failsafe."""

from __future__ import annotations

import json
import math
import random

import pymap3d
import pytest

from mavlink_bridge.codec import Codec, mavlink
from mavlink_bridge.errors import BridgeInputError
from mavlink_bridge.flight import FlightController, FlightSettings, required_speed_mps
from tests.mavlink_bridge.bridge_helpers import ORIGIN
from tests.mavlink_bridge.flight.flight_helpers import (
    ScriptedVehicle,
    feed,
    fly_to_ready,
    of,
    run,
    settings,
)

T0 = 1_800_000_000.0  # wall clock of the tests


def lat_lon_e7(east: float, north: float) -> tuple[int, int]:
    lat, lon, _ = pymap3d.enu2geodetic(east, north, 0.0, ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0)
    return round(lat * 1e7), round(lon * 1e7)


def tick(c: FlightController, v: ScriptedVehicle, now: float) -> list[object]:
    """A heartbeat from the vehicle, then the controller's deadlines at ``now``."""
    sent = feed(c, v, v.heartbeat(), now)
    return sent + run(c, v, c.poll(now), now)


def ready(flavor: str = "ardupilot", **kw: object) -> tuple[FlightController, ScriptedVehicle]:
    c = FlightController(settings(**kw), ORIGIN, (0.0, 0.0), T0)
    v = ScriptedVehicle(flavor)
    fly_to_ready(c, v, T0)
    assert c.state == "ready", c.view()
    return c, v


# -- the guided-control encoding ----------------------------------------------------
def test_preparation_sequence_ardupilot() -> None:
    c = FlightController(settings(), ORIGIN, (0.0, 0.0), T0)
    v = ScriptedVehicle()
    sent = fly_to_ready(c, v, T0)
    commands = [(m.get_type(), int(m.command)) for m in sent if hasattr(m, "command")]
    assert commands == [
        ("COMMAND_LONG", 511),  # SET_MESSAGE_INTERVAL
        ("COMMAND_LONG", 512),  # REQUEST_MESSAGE HOME_POSITION
        ("COMMAND_LONG", 176),  # GUIDED
        ("COMMAND_LONG", 511),  # SET_MESSAGE_INTERVAL POSITION_TARGET_GLOBAL_INT
        ("COMMAND_LONG", 400),  # ARM
        ("COMMAND_LONG", 22),  # NAV_TAKEOFF
        ("COMMAND_LONG", 178),  # DO_CHANGE_SPEED before q[0]
    ]
    interval, echo = of(sent, "COMMAND_LONG", 511)
    assert (interval.param1, interval.param2) == (33, 250_000)  # GLOBAL_POSITION_INT at 4 Hz
    assert (echo.param1, echo.param2) == (87, 250_000)  # the echo at 4 Hz, asked after its ACK
    mode = of(sent, "COMMAND_LONG", 176)[0]
    assert (mode.param1, mode.param2) == (1, 4)
    takeoff = of(sent, "COMMAND_LONG", 22)[0]
    assert takeoff.param7 == 30.0
    assert sent[-1].get_type() == "SET_POSITION_TARGET_GLOBAL_INT"
    assert c.accepted
    flight_events = [e for e in c.view()["events"] if e["type"] == "flight"]
    assert [e["state"] for e in flight_events] == ["preparing", "ready"]
    assert c.view()["events"][-1]["type"] == "reached" and c.view()["events"][-1]["slot"] == 0


def test_target_encoding_ardupilot_byte_for_byte() -> None:
    c, _v = ready()
    out = c.decide(1, (20.0, 10.0), T0 + 1)
    assert [m.get_type() for m in out] == ["COMMAND_LONG", "SET_POSITION_TARGET_GLOBAL_INT"]
    speed, target = out
    assert int(speed.command) == 178
    assert (speed.param1, speed.param3) == (1.0, -1.0)  # ground speed, throttle unchanged
    lat, lon = lat_lon_e7(20.0, 10.0)
    expected = mavlink.MAVLink_set_position_target_global_int_message(
        0, 1, 1, 6, 3576, lat, lon, 30.0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    assert Codec(255, 190).pack(target) == Codec(255, 190).pack(expected)
    assert target.type_mask == 0x0DF8
    expected_speed = mavlink.MAVLink_command_long_message(
        1, 1, 178, 0, 1.0, speed.param2, -1.0, 0, 0, 0, 0
    )
    assert Codec(255, 190).pack(speed) == Codec(255, 190).pack(expected_speed)


def test_target_encoding_px4_byte_for_byte_uses_home_amsl() -> None:
    c = FlightController(settings(), ORIGIN, (0.0, 0.0), T0)
    v = ScriptedVehicle("px4", home_alt_m=500.0)  # HOME_POSITION differs from the origin
    sent = fly_to_ready(c, v, T0)
    assert c.px4 and c.state == "ready"
    assert not of(sent, "SET_POSITION_TARGET_GLOBAL_INT")
    assert not of(sent, "COMMAND_LONG", 176)  # no GUIDED on PX4
    takeoff = of(sent, "COMMAND_LONG", 22)[0]
    assert takeoff.param7 == pytest.approx(530.0)  # PX4 reads it AMSL
    out = c.decide(1, (20.0, 10.0), T0 + 1)
    assert len(out) == 1
    cmd = out[0]
    assert cmd.get_type() == "COMMAND_INT" and int(cmd.command) == 192
    lat, lon = lat_lon_e7(20.0, 10.0)
    expected = mavlink.MAVLink_command_int_message(
        1, 1, 0, 192, 0, 0, cmd.param1, 1.0, 0.0, math.nan, lat, lon, 530.0
    )
    assert Codec(255, 190).pack(cmd) == Codec(255, 190).pack(expected)
    assert 0 < cmd.param1 <= 5.0


def test_speed_makes_up_for_acceleration_never_above_max() -> None:
    # 30 m in 10 s at 2.5 m/s^2: d/v + v/a = 10 -> v = 3.49 m/s (not 3.0).
    v = required_speed_mps(30.0, 10.0, 2.5, 8.0)
    assert 30.0 / v + v / 2.5 == pytest.approx(10.0)
    assert v == pytest.approx(3.486, abs=1e-3)
    assert required_speed_mps(30.0, 10.0, 2.5, 3.2) == 3.2
    assert required_speed_mps(100.0, 1.0, 2.5, 8.0) == 8.0  # impossible: as fast as allowed
    c, _veh = ready(max_speed_mps=5.0, slot_duration_s=10.0)
    out = c.decide(1, (30.0, 0.0), T0)
    assert out[0].param2 == pytest.approx(required_speed_mps(30.0, 10.0, 2.5, 5.0), rel=1e-6)


def test_speedup_shortens_wall_slots_not_vehicle_speeds() -> None:
    c, _ = ready(speedup=10.0)
    out = c.decide(1, (30.0, 0.0), T0)
    assert out[0].param2 == pytest.approx(required_speed_mps(30.0, 10.0, 2.5, 5.0), rel=1e-6)
    assert c.view()["targets"][0]["scheduled_at"] == "2027-01-15T08:00:01.000Z"


# -- preparing --------------------------------------------------------------------
def test_arming_refused_while_not_ready_is_waited_out_with_reasons() -> None:
    c = FlightController(settings(), ORIGIN, (0.0, 0.0), T0)
    v = ScriptedVehicle()
    v.refuse_arm = ["Arm: Need Position Estimate", "Arm: Gyros inconsistent"]
    run(c, v, c.start(T0), T0)
    feed(c, v, v.heartbeat(), T0)
    feed(c, v, v.position(), T0)
    assert c.state == "preparing" and not v.armed
    assert c.deadline() == pytest.approx(T0 + 2.0)
    out = tick(c, v, T0 + 2.0)
    assert of(out, "COMMAND_LONG", 400) and not v.armed
    out = tick(c, v, T0 + 4.0)
    assert v.armed and of(out, "COMMAND_LONG", 22)
    assert c.reasons == ["Arm: Need Position Estimate", "Arm: Gyros inconsistent"]
    statuses = [e["text"] for e in c.drain_events() if e["type"] == "status"]
    assert "Arm: Need Position Estimate" in statuses


def test_arming_refused_past_the_timeout_fails_with_the_last_reason() -> None:
    c = FlightController(settings(arm_timeout_s=5.0), ORIGIN, (0.0, 0.0), T0)
    v = ScriptedVehicle()
    v.refuse_arm = ["Arm: Need Position Estimate"] * 10
    run(c, v, c.start(T0), T0)
    feed(c, v, v.heartbeat(), T0)
    now = T0
    for _ in range(10):
        now += 2.0
        feed(c, v, v.heartbeat(), now)
        run(c, v, c.poll(now), now)
        if c.state == "failed":
            break
    assert c.state == "failed"
    assert c.reason is not None and c.reason.endswith("Arm: Need Position Estimate")
    assert c.failure is not None and c.failure["kind"] == "refused"
    assert c.failure["result"] == 4


def test_no_heartbeat_times_out() -> None:
    c = FlightController(settings(heartbeat_timeout_s=5.0), ORIGIN, (0.0, 0.0), T0)
    assert c.start(T0) == []
    assert c.poll(T0 + 4.0) == []
    c.poll(T0 + 5.1)
    assert c.state == "failed" and c.failure is not None and c.failure["kind"] == "timeout"


def test_unanswered_command_is_resent_then_fails() -> None:
    c = FlightController(settings(command_retries=2), ORIGIN, (0.0, 0.0), T0)
    v = ScriptedVehicle()
    c.start(T0)
    out = c.receive(v.heartbeat(), T0)  # nothing answered from here on
    assert of(out, "COMMAND_LONG", 176)
    resends = []
    now = T0
    for _ in range(4):
        now += 1.5
        c.receive(v.heartbeat(), now)
        resends += c.poll(now)
    modes = of(resends, "COMMAND_LONG", 176)
    assert [m.confirmation for m in modes] == [1, 2]
    assert c.state == "failed" and "no COMMAND_ACK for SET_MODE GUIDED" in (c.reason or "")


def test_guided_mode_refused_fails_with_the_vehicle_words() -> None:
    c = FlightController(settings(), ORIGIN, (0.0, 0.0), T0)
    v = ScriptedVehicle()
    c.start(T0)
    c.receive(v.heartbeat(), T0)
    c.receive(v.text("Mode change failed: requires position"), T0)
    c.receive(v.ack(176, 4), T0)
    assert c.state == "failed"
    assert (
        c.reason
        == "SET_MODE GUIDED (176) refused with MAV_RESULT 4: Mode change failed: requires position"
    )


# -- flying, waiting, stalled ------------------------------------------------------
def test_every_decision_becomes_the_next_target_and_reached_is_measured() -> None:
    c, v = ready()
    c.decide(1, (20.0, 0.0), T0)
    assert c.state == "flying" and c.slot == 1
    v.at(19.0, 0.0, 30.0)  # 1 m away: inside the 2 m acceptance radius
    feed(c, v, v.position(), T0 + 9.0)
    row = c.view()["targets"][0]
    assert row["reached_at"] == "2027-01-15T08:00:09.000Z"
    assert row["scheduled_at"] == "2027-01-15T08:00:10.000Z"
    assert row["late_s"] == -1.0
    assert row["miss_m"] == pytest.approx(1.0, abs=0.01)
    assert [e["type"] for e in c.drain_events() if e["type"] in ("target", "reached")][-2:] == [
        "target",
        "reached",
    ]


def test_decide_is_idempotent_for_a_flown_slot() -> None:
    c, _ = ready()
    assert c.decide(1, (20.0, 0.0), T0)
    assert c.decide(1, (20.0, 0.0), T0 + 1) == []
    assert c.decide(1, (25.0, 0.0), T0 + 1) == []
    with pytest.raises(BridgeInputError, match="slot"):
        c.decide(9, (0.0, 0.0), T0)
    with pytest.raises(BridgeInputError, match="target_enu_m"):
        c.decide(2, (math.nan, 0.0), T0)


def test_no_decision_waits_then_stalls_and_runs_on_stall() -> None:
    c, v = ready(stall_slots=3, on_stall="rtl")
    run(c, v, c.decide(1, (20.0, 0.0), T0), T0)
    assert c.deadline() == pytest.approx(T0 + 10.0)  # slot 2 is due at t1 + tau
    assert tick(c, v, T0 + 9.9) == [] and c.state == "flying"
    assert tick(c, v, T0 + 10.0) == [] and c.state == "waiting"
    for now in range(12, 40, 2):
        tick(c, v, T0 + now)
    assert tick(c, v, T0 + 39.9) == [] and c.state == "waiting"
    out = tick(c, v, T0 + 40.0)
    assert c.state == "stalled" and "rtl" in (c.reason or "")
    mode = of(out, "COMMAND_LONG", 176)[0]
    assert mode.param2 == 6  # RTL
    # RTL is our own doing, not an override; nothing more is flown.
    feed(c, v, v.heartbeat(), T0 + 41.0)
    assert c.state == "stalled"
    assert c.decide(2, (25.0, 0.0), T0 + 42.0) == []


def test_a_late_decision_after_waiting_is_flown_and_its_lateness_reported() -> None:
    c, v = ready()
    c.decide(1, (20.0, 0.0), T0)
    v.at(20.0, 0.0, 30.0)
    feed(c, v, v.position(), T0 + 8.0)
    tick(c, v, T0 + 10.5)
    tick(c, v, T0 + 12.0)
    assert c.state == "waiting"
    out = c.decide(2, (20.0, 20.0), T0 + 15.0)
    assert c.state == "flying" and of(out, "SET_POSITION_TARGET_GLOBAL_INT")
    # only 5 s are left until slot 2's scheduled time: the speed goes up (capped at max)
    assert out[0].param2 == 5.0
    v.at(20.0, 20.0, 30.0)
    tick(c, v, T0 + 18.0)
    feed(c, v, v.position(), T0 + 23.0)
    row = c.view()["targets"][1]
    assert row["late_s"] == 3.0


def test_end_point_reached_finishes_hover_done() -> None:
    c, v = ready(slots=2)
    c.decide(1, (10.0, 0.0), T0)
    c.decide(2, (10.0, 10.0), T0 + 10.0)
    v.at(10.0, 10.0, 30.0)
    feed(c, v, v.position(), T0 + 19.0)
    states = [e["state"] for e in c.drain_events() if e["type"] == "flight"]
    assert states[-2:] == ["finishing", "done"]
    assert c.deadline() is None


def test_end_point_reached_finishes_land_done_on_disarm() -> None:
    c, v = ready(slots=1, finish="land")
    c.decide(1, (10.0, 0.0), T0)
    v.at(10.0, 0.0, 30.0)
    out = feed(c, v, v.position(), T0 + 9.0)
    assert of(out, "COMMAND_LONG", 176)[0].param2 == 9  # LAND
    assert c.state == "finishing"
    feed(c, v, v.heartbeat(), T0 + 10.0)  # LAND is ours: no override
    assert c.state == "finishing"
    v.armed = False
    feed(c, v, v.heartbeat(), T0 + 30.0)
    assert c.state == "done"


# -- failsafes ----------------------------------------------------------------------
def test_pilot_override_is_never_fought() -> None:
    c, v = ready()
    c.decide(1, (20.0, 0.0), T0)
    v.mode = "LOITER"  # the pilot's switch
    assert feed(c, v, v.heartbeat(), T0 + 2.0) == []
    assert c.state == "overridden" and "LOITER" in (c.reason or "")
    assert c.decide(2, (25.0, 0.0), T0 + 10.0) == []
    assert c.poll(T0 + 100.0) == []
    assert c.abort("hold", T0 + 101.0) == []
    assert c.deadline() is None
    assert c.view()["targets"][-1]["slot"] == 2  # the session's decision is still recorded


def test_link_lost_then_recovery_resends_speed_and_latest_target() -> None:
    c, v = ready()
    c.decide(1, (20.0, 0.0), T0)
    feed(c, v, v.heartbeat(), T0 + 1.0)
    assert c.deadline() == pytest.approx(T0 + 4.0)
    c.poll(T0 + 4.1)
    assert c.state == "link_lost"
    assert c.decide(2, (20.0, 20.0), T0 + 10.0) == []  # recorded, not sent
    out = feed(c, v, v.heartbeat(), T0 + 12.0)
    assert [m.get_type() for m in out[:2]] == ["COMMAND_LONG", "SET_POSITION_TARGET_GLOBAL_INT"]
    assert int(out[0].command) == 178
    assert (out[1].lat_int, out[1].lon_int) == lat_lon_e7(20.0, 20.0)
    assert c.state == "flying" and c.slot == 2


def test_link_recovery_without_new_decision_resends_the_current_target() -> None:
    c, v = ready()
    c.decide(1, (20.0, 0.0), T0)
    c.poll(T0 + 3.1)
    assert c.state == "link_lost"
    out = feed(c, v, v.heartbeat(), T0 + 5.0)
    assert of(out, "COMMAND_LONG", 178) and of(out, "SET_POSITION_TARGET_GLOBAL_INT")
    assert (out[1].lat_int, out[1].lon_int) == lat_lon_e7(20.0, 0.0)
    assert c.state == "flying"


def test_mode_changed_during_link_loss_is_an_override() -> None:
    c, v = ready()
    c.decide(1, (20.0, 0.0), T0)
    c.poll(T0 + 3.1)
    v.mode = "RTL"
    assert feed(c, v, v.heartbeat(), T0 + 5.0) == []
    assert c.state == "overridden"


def test_silently_dropped_target_is_detected() -> None:
    c, v = ready()
    v.echo = False  # the vehicle takes the target without doing anything with it
    out = c.decide(1, (20.0, 0.0), T0)
    run(c, v, out, T0)
    assert c.deadline() == pytest.approx(T0 + 3.0)
    again = tick(c, v, T0 + 3.0)
    assert of(again, "SET_POSITION_TARGET_GLOBAL_INT")  # one re-send for a lost message
    out = tick(c, v, T0 + 6.0)
    assert c.state == "failed" and "silently dropped" in (c.reason or "")
    assert of(out, "COMMAND_LONG", 176)[0].param2 == 5  # hold (LOITER)


def test_echo_of_another_target_does_not_count() -> None:
    c, v = ready()
    out = c.decide(1, (20.0, 0.0), T0)
    v.answer(out[:1])
    wrong = v._wire(
        mavlink.MAVLink_position_target_global_int_message(
            0, 0, 3576, *lat_lon_e7(0.0, 0.0), ORIGIN.alt_m + 30.0, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    c.receive(wrong, T0 + 0.1)
    assert c.deadline() == pytest.approx(T0 + 3.0)


def test_target_too_far_is_never_sent_and_the_flight_holds() -> None:
    c, _v = ready(max_speed_mps=5.0, slot_duration_s=10.0)
    out = c.decide(1, (52.5, 0.0), T0)  # 50 m + 2 m radius is the limit
    assert c.state == "failed" and "more than max_speed_mps" in (c.reason or "")
    assert not of(out, "SET_POSITION_TARGET_GLOBAL_INT")
    assert of(out, "COMMAND_LONG", 176)[0].param2 == 5


def test_target_check_hook_can_refuse() -> None:
    def no_east(prev: tuple[float, float], nxt: tuple[float, float]) -> str | None:
        return "crosses the no-fly zone" if nxt[0] > 10 else None

    c = FlightController(settings(), ORIGIN, (0.0, 0.0), T0, target_check=no_east)
    v = ScriptedVehicle()
    fly_to_ready(c, v, T0)
    assert of(c.decide(1, (5.0, 0.0), T0), "SET_POSITION_TARGET_GLOBAL_INT")
    out = c.decide(2, (15.0, 0.0), T0 + 10)
    assert not of(out, "SET_POSITION_TARGET_GLOBAL_INT")
    assert c.state == "failed" and c.reason == "crosses the no-fly zone"


def test_abort_hands_the_vehicle_back() -> None:
    c, v = ready()
    c.decide(1, (20.0, 0.0), T0)
    out = run(c, v, c.abort("land", T0 + 1), T0 + 1)
    assert of(out, "COMMAND_LONG", 176)[0].param2 == 9
    assert c.state == "aborted"
    assert c.decide(2, (20.0, 5.0), T0 + 10) == []
    with pytest.raises(BridgeInputError, match="action"):
        c.abort("fly away", T0)


def test_px4_override_is_a_mode_other_than_hold() -> None:
    c, v = ready("px4")
    c.decide(1, (20.0, 0.0), T0)
    feed(c, v, v.heartbeat(), T0 + 1)
    assert c.state == "flying"
    v.mode = "POSCTL"
    feed(c, v, v.heartbeat(), T0 + 2)
    assert c.state == "overridden"


def test_decisions_during_preparing_are_flown_once_ready() -> None:
    c = FlightController(settings(), ORIGIN, (0.0, 0.0), T0)
    v = ScriptedVehicle()
    run(c, v, c.start(T0), T0)
    feed(c, v, v.heartbeat(), T0)
    assert c.decide(1, (10.0, 0.0), T0) == []
    feed(c, v, v.heartbeat(), T0)
    v.at(0.0, 0.0, 30.0)
    feed(c, v, v.position(), T0 + 1)
    out = feed(c, v, v.position(), T0 + 2)
    assert c.state == "flying" and c.slot == 1
    assert of(out, "SET_POSITION_TARGET_GLOBAL_INT")


# -- snapshot / restore --------------------------------------------------------------
def test_snapshot_restores_in_another_process_without_flying_twice() -> None:
    c, v = ready()
    c.decide(1, (20.0, 0.0), T0)
    snap = json.loads(json.dumps(c.snapshot()))
    r = FlightController.restore(snap, T0 + 5)
    assert r.state == "flying" and r.slot == 1
    assert r.decide(1, (20.0, 0.0), T0 + 6) == []  # already flown
    # Nothing flown again on re-attach: only the streams are asked for on the new link.
    again = feed(r, v, v.heartbeat(), T0 + 6)
    assert [(int(m.command), m.param1) for m in again] == [(511, 33), (511, 87)]
    out = r.decide(2, (20.0, 20.0), T0 + 10)
    assert of(out, "SET_POSITION_TARGET_GLOBAL_INT")
    assert [t["slot"] for t in r.view()["targets"]] == [1, 2]


def test_restore_finds_the_pilot_in_control() -> None:
    c, v = ready()
    c.decide(1, (20.0, 0.0), T0)
    r = FlightController.restore(c.snapshot(), T0 + 5)
    v.mode = "LOITER"
    feed(r, v, v.heartbeat(), T0 + 6)
    assert r.state == "overridden"


def test_bad_snapshot_and_settings_name_the_field() -> None:
    with pytest.raises(BridgeInputError, match="snapshot"):
        FlightController.restore({"version": 1}, T0)
    with pytest.raises(BridgeInputError, match="max_speed_mps"):
        FlightSettings(altitude_m=30, max_speed_mps=0, slot_duration_s=1, slots=1)
    with pytest.raises(BridgeInputError, match="on_stall"):
        settings(on_stall="panic")
    with pytest.raises(BridgeInputError, match="position_rate_hz"):
        settings(position_rate_hz=2.0)


def test_view_shape() -> None:
    c, _v = ready()
    c.decide(1, (20.0, 0.0), T0)
    view = c.view()
    assert set(view) == {
        "state", "slot", "position_m", "position", "targets", "events", "reason",
        "target_confirmation", "vehicle_limits",
    }  # fmt: skip
    assert view["target_confirmation"] == {"by": "echo", "echo": "streaming", "reason": None}
    assert view["vehicle_limits"] == {
        "max_speed_mps": 10.0, "max_accel_mps2": 2.5, "max_jerk_mps3": 5.0, "max_angle_deg": 45.0,
        "parameters": {"WPNAV_SPEED": 1000.0, "WPNAV_ACCEL": 250.0, "PSC_JERK_XY": 5.0,
                       "ANGLE_MAX": 4500, "GUID_OPTIONS": 0},
    }  # fmt: skip
    assert set(view["targets"][0]) == {
        "slot", "target_m", "sent_at", "reached_at", "scheduled_at", "late_s", "miss_m"
    }  # fmt: skip
    assert view["targets"][0]["sent_at"] == "2027-01-15T08:00:00.000Z"
    assert set(view["position"]) == {"lat_deg", "lon_deg", "alt_m"}
    json.dumps(view)


def test_random_messages_do_not_crash() -> None:
    c, _v = ready()
    c.decide(1, (20.0, 0.0), T0)
    rng = random.Random(4)
    tx, rx = Codec(1, 1), Codec(255, 190)
    for i in range(300):
        msg = rng.choice(
            [
                mavlink.MAVLink_command_ack_message(rng.randint(0, 600), rng.randint(0, 9)),
                mavlink.MAVLink_statustext_message(6, b"x" * rng.randint(0, 50)),
                mavlink.MAVLink_position_target_global_int_message(
                    0,
                    rng.randint(0, 20),
                    0,
                    rng.randint(-(10**9), 10**9),
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                ),
                mavlink.MAVLink_home_position_message(
                    0, 0, rng.randint(0, 10**6), 0, 0, 0, [1, 0, 0, 0], 0, 0, 0
                ),
            ]
        )
        for m in rx.feed(tx.pack(msg)):
            c.receive(m, T0 + i * 0.01)
        c.poll(T0 + i * 0.01)
    assert c.state in ("flying", "failed", "waiting")


def test_restore_while_climbing_does_not_take_off_again() -> None:
    c = FlightController(settings(), ORIGIN, (0.0, 0.0), T0)
    v = ScriptedVehicle()
    run(c, v, c.start(T0), T0)
    feed(c, v, v.heartbeat(), T0)
    sent = feed(c, v, v.position(), T0)
    assert of(sent, "COMMAND_LONG", 22) and c.accepted
    r = FlightController.restore(c.snapshot(), T0 + 2)
    assert r.state == "preparing"
    sent = feed(r, v, v.heartbeat(), T0 + 2)
    v.at(0.0, 0.0, 15.0)
    sent += feed(r, v, v.position(), T0 + 3)
    v.at(0.0, 0.0, 30.0)
    sent += feed(r, v, v.position(), T0 + 9)
    assert not of(sent, "COMMAND_LONG", 22)
    assert of(sent, "SET_POSITION_TARGET_GLOBAL_INT")
    sent = feed(r, v, v.position(), T0 + 9.5)
    assert r.state == "ready"


# -- issue 19: a booting vehicle, a mode change before arming ------------------------
def test_a_booting_vehicle_is_waited_for_and_nothing_is_asked_meanwhile() -> None:
    c = FlightController(settings(boot_timeout_s=30.0), ORIGIN, (0.0, 0.0), T0)
    v = ScriptedVehicle()
    v.system_status = 1  # MAV_STATE_BOOT
    assert run(c, v, c.start(T0), T0) == []
    assert feed(c, v, v.heartbeat(), T0) == []
    assert c.state == "preparing"
    assert c.reason == "waiting for the vehicle to boot (HEARTBEAT system_status BOOT)"
    assert tick(c, v, T0 + 10.0) == []
    v.system_status = 3
    sent = feed(c, v, v.heartbeat(), T0 + 11.0)
    assert of(sent, "COMMAND_LONG", 176) and of(sent, "COMMAND_LONG", 400)
    assert c.reason is None and v.mode == "GUIDED" and v.armed


def test_a_vehicle_booting_too_long_fails_without_a_command() -> None:
    c = FlightController(settings(boot_timeout_s=5.0), ORIGIN, (0.0, 0.0), T0)
    v = ScriptedVehicle()
    v.system_status = 1
    run(c, v, c.start(T0), T0)
    feed(c, v, v.heartbeat(), T0)
    assert tick(c, v, T0 + 6.0) == []
    assert c.state == "failed" and "still booting after 5 s" in (c.reason or "")
    assert v.sent == []


def test_a_mode_change_before_arming_is_no_override_and_guided_is_asked_again() -> None:
    c = FlightController(settings(command_retries=2), ORIGIN, (0.0, 0.0), T0)
    v = ScriptedVehicle()
    v.refuse_arm = ["Arm: System not initialised"] * 10
    run(c, v, c.start(T0), T0)
    feed(c, v, v.heartbeat(), T0)  # GUIDED accepted; arming refused
    feed(c, v, v.heartbeat(), T0)  # GUIDED confirmed
    for attempt in range(1, 3):
        v.mode = "STABILIZE"  # e.g. the end of ArduCopter's boot
        out = feed(c, v, v.heartbeat(), T0 + attempt)
        assert c.state == "preparing", c.reason
        assert of(out, "COMMAND_LONG", 176) and v.mode == "GUIDED"
        feed(c, v, v.heartbeat(), T0 + attempt)
    statuses = [e["text"] for e in c.drain_events() if e["type"] == "status"]
    assert "mode changed to STABILIZE before arming: GUIDED asked again" in statuses
    v.mode = "STABILIZE"
    feed(c, v, v.heartbeat(), T0 + 3)
    assert c.state == "failed"
    assert c.reason is not None and "did not stay in GUIDED" in c.reason
    assert c.failure is not None and "Arm: System not initialised" in c.failure["reasons"]
    assert not of(v.sent[-1:], "COMMAND_LONG", 176)  # and nothing more asked


def test_a_mode_change_after_arming_is_an_override() -> None:
    c = FlightController(settings(), ORIGIN, (0.0, 0.0), T0)
    v = ScriptedVehicle()
    run(c, v, c.start(T0), T0)
    feed(c, v, v.heartbeat(), T0)
    feed(c, v, v.heartbeat(), T0)
    assert v.armed and not c.accepted  # armed, the take-off not yet acknowledged
    v.mode = "LOITER"
    assert feed(c, v, v.heartbeat(), T0 + 1) == []
    assert c.state == "overridden"


def test_without_echoes_a_target_is_confirmed_by_motion_then_a_still_vehicle_fails() -> None:
    c = FlightController(settings(), ORIGIN, (0.0, 0.0), T0)
    v = ScriptedVehicle()
    v.echo = False
    fly_to_ready(c, v, T0)
    feed(c, v, v.position(), T0 + 3.1)  # no echo at all within echo_timeout_s of the first
    assert c.view()["target_confirmation"]["by"] == "motion"
    run(c, v, c.decide(1, (20.0, 0.0), T0 + 4), T0 + 4)
    v.at(1.5, 0.0, 30.0)
    feed(c, v, v.position(), T0 + 5)  # 1.5 m closer: confirmed
    assert tick(c, v, T0 + 8) == [] and c.state == "flying"  # past the echo time: fine
    run(c, v, c.decide(2, (20.0, 20.0), T0 + 10), T0 + 10)
    feed(c, v, v.position(), T0 + 11)  # the vehicle does not move
    again = tick(c, v, T0 + 13.1)
    assert of(again, "SET_POSITION_TARGET_GLOBAL_INT")  # one re-send
    out = tick(c, v, T0 + 16.2)
    assert c.state == "failed" and "no motion towards it" in (c.reason or "")
    assert of(out, "COMMAND_LONG", 176)  # left holding (LOITER)
