"""The vehicle's limits read before arming: both ArduCopter spellings, PX4, silence, refusals."""

from __future__ import annotations

import pytest

from mavlink_bridge.codec import Message
from mavlink_bridge.flight import FlightController
from mavlink_bridge.flight.limits import LIMITS_TIMEOUT_S, LimitsReader, VehicleLimits, refusal
from tests.mavlink_bridge.bridge_helpers import ORIGIN
from tests.mavlink_bridge.flight.flight_helpers import ScriptedVehicle, feed, of, run, settings

T0 = 1_000_000.0
ARDUCOPTER_47 = {
    "WP_SPD": (12.0, 9),
    "WP_ACC": (3.0, 9),
    "PSC_JERK_NE": (6.0, 9),
    "ATC_ANGLE_MAX": (35.0, 9),
    "GUID_OPTIONS": (0.0, 6),
}


def requested(out: list[Message]) -> list[str]:
    return [str(m.param_id) for m in out if m.get_type() == "PARAM_REQUEST_READ"]


def start(v: ScriptedVehicle, **kw: object) -> tuple[FlightController, list[Message]]:
    c = FlightController(settings(**kw), ORIGIN, (0.0, 0.0), T0)
    sent = run(c, v, c.start(T0), T0)
    sent += feed(c, v, v.heartbeat(), T0)
    return c, sent


def test_arducopter_46_names_read_in_si() -> None:
    v = ScriptedVehicle()
    c, sent = start(v)
    names = requested(sent)
    assert {"WPNAV_SPEED", "WP_SPD", "WPNAV_ACCEL", "WP_ACC", "PSC_JERK_XY", "PSC_NE_JERK",
            "PSC_JERK_NE", "ANGLE_MAX", "ATC_ANGLE_MAX", "GUID_OPTIONS"} == set(names)  # fmt: skip
    assert c.view()["vehicle_limits"] == {
        "max_speed_mps": 10.0,
        "max_accel_mps2": 2.5,
        "max_jerk_mps3": 5.0,
        "max_angle_deg": 45.0,
        "parameters": {
            "WPNAV_SPEED": 1000.0,
            "WPNAV_ACCEL": 250.0,
            "PSC_JERK_XY": 5.0,
            "ANGLE_MAX": 4500,
            "GUID_OPTIONS": 0,
        },
    }
    assert of(sent, "COMMAND_LONG", 400)  # then armed at once: everything answered
    texts = [e["text"] for e in c.view()["events"] if e["type"] == "status"]
    assert any(t.startswith("vehicle limits read: WPNAV_SPEED=1000") for t in texts)


def test_arducopter_47_names_read_in_si() -> None:
    v = ScriptedVehicle()
    v.params = dict(ARDUCOPTER_47)
    c, sent = start(v)
    limits = c.view()["vehicle_limits"]
    assert (limits["max_speed_mps"], limits["max_accel_mps2"]) == (12.0, 3.0)
    assert (limits["max_jerk_mps3"], limits["max_angle_deg"]) == (6.0, 35.0)
    assert set(limits["parameters"]) == set(ARDUCOPTER_47)
    assert of(sent, "COMMAND_LONG", 400)


def test_px4_names() -> None:
    v = ScriptedVehicle("px4")
    c, sent = start(v)
    assert set(requested(sent)) == {"MPC_XY_VEL_MAX", "MPC_ACC_HOR", "MPC_JERK_AUTO",
                                    "MPC_TILTMAX_AIR"}  # fmt: skip
    limits = c.view()["vehicle_limits"]
    assert limits["max_speed_mps"] == 12.0 and limits["max_jerk_mps3"] == 4.0
    assert of(sent, "COMMAND_LONG", 400)


def test_a_vehicle_answering_none_is_flown_after_the_timeout_with_nulls() -> None:
    v = ScriptedVehicle()
    v.params = {}
    c, sent = start(v)
    assert c.view()["vehicle_limits"] is None  # not read yet
    assert not of(sent, "COMMAND_LONG", 400)  # arming waits for the read
    deadline = c.deadline()
    assert deadline is not None and deadline <= T0 + LIMITS_TIMEOUT_S
    half = T0 + LIMITS_TIMEOUT_S / 2
    resent = run(c, v, c.poll(half), half)
    assert set(requested(resent)) == set(requested(sent))  # asked once more half-way
    assert not of(resent, "COMMAND_LONG", 400)
    end = T0 + LIMITS_TIMEOUT_S
    out = run(c, v, c.poll(end), end)
    assert of(out, "COMMAND_LONG", 400)  # bounded: arms at the timeout
    assert c.view()["vehicle_limits"] == {
        "max_speed_mps": None,
        "max_accel_mps2": None,
        "max_jerk_mps3": None,
        "max_angle_deg": None,
        "parameters": {},
    }
    texts = [e["text"] for e in c.view()["events"] if e["type"] == "status"]
    assert any(t.startswith("vehicle limits unknown: none of") for t in texts)


def test_plan_faster_than_the_vehicle_is_refused_before_arming() -> None:
    v = ScriptedVehicle()
    v.params["WPNAV_SPEED"] = (400.0, 9)
    c, sent = start(v, max_speed_mps=5.0)
    assert str(c.state) == "failed"
    assert c.failure is not None and "exceeds the vehicle's speed limit 4 m/s" in c.reason
    assert not of(sent, "COMMAND_LONG", 400)  # never armed
    assert not of(sent, "COMMAND_LONG", 22)


def test_guid_options_bit_6_is_refused() -> None:
    v = ScriptedVehicle()
    v.params["GUID_OPTIONS"] = (64.0 + 8.0, 6)
    c, sent = start(v)
    assert str(c.state) == "failed"
    assert "GUID_OPTIONS 72 (bit 6" in str(c.reason)
    assert not of(sent, "COMMAND_LONG", 400)


def test_limits_check_hook_replaces_the_default() -> None:
    v = ScriptedVehicle()
    c = FlightController(
        settings(),
        ORIGIN,
        (0.0, 0.0),
        T0,
        limits_check=lambda lim: refusal(lim, 5.0, max_accel_mps2=3.0),
    )
    run(c, v, c.start(T0), T0)
    feed(c, v, v.heartbeat(), T0)
    assert "uav.max_accel_mps2 3 exceeds the vehicle's acceleration limit 2.5" in str(c.reason)


def test_limits_survive_a_snapshot() -> None:
    v = ScriptedVehicle()
    c, _ = start(v)
    restored = FlightController.restore(c.snapshot(), T0 + 1)
    assert restored.view()["vehicle_limits"] == c.view()["vehicle_limits"]


@pytest.mark.parametrize(
    ("limits", "speed", "accel", "refused"),
    [
        (VehicleLimits(max_speed_mps=10.0, max_accel_mps2=2.5), 10.0, 2.5, None),
        (VehicleLimits(max_speed_mps=10.0), 10.5, None, "speed"),
        (VehicleLimits(max_speed_mps=10.0, max_accel_mps2=2.5), 5.0, 3.0, "acceleration"),
        (VehicleLimits(), 50.0, 50.0, None),  # nothing answered: nothing checked
        (VehicleLimits(parameters={"GUID_OPTIONS": 64}), 1.0, None, "GUID_OPTIONS"),
        (VehicleLimits(parameters={"GUID_OPTIONS": 63}), 1.0, None, None),
    ],
)
def test_refusal_rules(
    limits: VehicleLimits, speed: float, accel: float | None, refused: str | None
) -> None:
    reason = refusal(limits, speed, accel)
    if refused is None:
        assert reason is None
    else:
        assert reason is not None and refused in reason


def test_reader_ignores_names_it_did_not_ask_and_ends_once() -> None:
    reader = LimitsReader(timeout_s=2.0)
    out = reader.start("ardupilot", 1, 1, 0.0)
    assert len(out) == 10
    assert reader.start("ardupilot", 1, 1, 0.0) == []  # idempotent
    assert reader.poll(0.5) == ([], False)
    assert len(reader.poll(1.0)[0]) == 10  # the re-send half-way
    assert reader.poll(2.0) == ([], True)
    assert reader.poll(3.0) == ([], False) and reader.deadline() is None
