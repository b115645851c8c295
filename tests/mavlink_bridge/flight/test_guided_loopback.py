"""GuidedFlight over real loopback sockets against the mock autopilot."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import pytest

from mavlink_bridge import MockAutopilot, VehicleLink
from mavlink_bridge.errors import VehicleRefusedError
from mavlink_bridge.flight import FlightSettings, GuidedFlight
from tests.mavlink_bridge.bridge_helpers import FAST, ORIGIN

Factory = Callable[..., MockAutopilot]
POINTS = [(0.0, 0.0), (20.0, 0.0), (20.0, 20.0), (0.0, 20.0), (0.0, 0.0)]
SPEEDUP = 10.0


def flight_settings(**kw: Any) -> FlightSettings:
    base: dict[str, Any] = {
        "altitude_m": 10.0,
        "max_speed_mps": 5.0,
        "slot_duration_s": 10.0,
        "slots": len(POINTS) - 1,
        "speedup": SPEEDUP,
        "position_rate_hz": 10.0,
        "link_timeout_s": 2.0,
    }
    return FlightSettings(**{**base, **kw})


@pytest.fixture
def fly(mock_factory: Factory) -> Any:
    opened: list[tuple[VehicleLink, GuidedFlight]] = []

    def make(
        flavor: str = "ardupilot",
        mock_kw: dict[str, Any] | None = None,
        speedup: float = SPEEDUP,
        **kw: Any,
    ) -> Any:
        mock = mock_factory(home=ORIGIN, flavor=flavor, speedup=speedup, **(mock_kw or {}))
        link = VehicleLink(mock.connection, settings=FAST)
        events: list[dict[str, Any]] = []
        flight = GuidedFlight(
            link, flight_settings(speedup=speedup, **kw), ORIGIN, POINTS[0], on_event=events.append
        )
        opened.append((link, flight))
        return mock, flight, events

    yield make
    for link, flight in opened:
        flight.close()
        link.close()


def fly_slots(flight: GuidedFlight, slots: range, slot_wall_s: float, t1: float) -> None:
    for n in slots:
        due = t1 + (n - 1) * slot_wall_s
        time.sleep(max(due - time.time(), 0.0))
        flight.decide(n, POINTS[n])


@pytest.mark.parametrize("flavor", ["ardupilot", "px4"])
def test_end_to_end_every_breaking_point_is_reached(fly: Any, flavor: str) -> None:
    # 5x, not 10x: a 6 s leg in a 10 s slot leaves 0.8 s of wall time for this process's own
    # scheduling of each decision (0.4 s at 10x was once too little late in the suite).
    mock, flight, events = fly(flavor, speedup=5.0)
    flight.start()
    flight.wait_accepted(10.0)
    flight.wait_ready(20.0)
    assert flight.state == "ready"
    slot_wall = flight.controller.settings.slot_wall_s
    fly_slots(flight, range(1, len(POINTS)), slot_wall, time.time())
    view = flight.wait_state({"done"}, 10.0)
    targets = view["targets"]
    assert [t["slot"] for t in targets] == [1, 2, 3, 4]
    for t in targets:
        assert t["reached_at"] is not None, t
        assert t["miss_m"] <= 2.0, t
    # the vehicle really is at the end point (seen by the mock itself)
    east, north, up = mock.state()["enu_m"]
    assert abs(east) < 2.0 and abs(north) < 2.0 and abs(up - 10.0) < 0.5
    kinds = {e["type"] for e in events}
    assert {"position", "flight", "target", "reached"} <= kinds
    received = mock.targets_received()
    kind = "SET_POSITION_TARGET_GLOBAL_INT" if flavor == "ardupilot" else "DO_REPOSITION"
    assert all(r["kind"] == kind and r["accepted"] for r in received)
    assert len(received) == 5  # q[0] and one per slot: never streamed


def test_pilot_override_stops_the_flight(fly: Any) -> None:
    mock, flight, _ = fly()
    flight.start()
    flight.wait_ready(20.0)
    flight.decide(1, POINTS[1])
    time.sleep(0.1)
    mock.switch_mode("LOITER")
    view = flight.wait_state({"overridden"}, 5.0)
    assert "LOITER" in view["reason"]
    sent = len(mock.targets_received())
    flight.decide(2, POINTS[2])
    time.sleep(0.3)
    assert len(mock.targets_received()) == sent
    assert mock.state()["mode"] == "LOITER"


def test_link_loss_and_recovery(fly: Any) -> None:
    mock, flight, _ = fly(stall_slots=20)
    flight.start()
    flight.wait_ready(20.0)
    flight.decide(1, POINTS[1])
    mock.go_silent(3.0)
    flight.wait_state({"link_lost"}, 4.0)
    flight.decide(2, POINTS[2])  # recorded while the link is down
    view = flight.wait_state({"flying", "waiting"}, 5.0)
    assert view["slot"] == 2
    want = (flight.controller.targets[2].lat_e7, flight.controller.targets[2].lon_e7)
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        received = mock.targets_received()
        if (received[-1]["lat_e7"], received[-1]["lon_e7"]) == want:
            break
        time.sleep(0.01)
    assert received[-1]["accepted"]
    assert (received[-1]["lat_e7"], received[-1]["lon_e7"]) == want


def test_vehicle_not_armable_surfaces_its_reasons(fly: Any) -> None:
    # Booted (STANDBY) but refusing to arm while its estimator settles, as SITL does.
    _, flight, _ = fly(mock_kw={"ekf_settle_s": 60.0}, arm_timeout_s=1.0, arm_retry_s=0.3)
    flight.start()
    with pytest.raises(VehicleRefusedError, match="Arm: Need Position Estimate") as err:
        flight.wait_accepted(10.0)
    assert "Arm: Need Position Estimate" in err.value.reasons
    assert err.value.result == 4


def test_resume_from_a_snapshot_on_a_new_link(fly: Any) -> None:
    mock, flight, _ = fly()
    flight.start()
    flight.wait_ready(20.0)
    flight.decide(1, POINTS[1])
    snapshot = flight.snapshot()
    flight.close()
    sent = len(mock.targets_received())
    with VehicleLink(mock.connection, settings=FAST) as link:
        resumed = GuidedFlight.resume(link, snapshot)
        try:
            time.sleep(0.3)
            assert len(mock.targets_received()) == sent  # nothing re-sent on re-attach
            resumed.decide(1, POINTS[1])  # already flown: ignored
            resumed.decide(2, POINTS[2])
            assert resumed.state in ("flying", "waiting")
            end = time.monotonic() + 2.0
            while len(mock.targets_received()) == sent and time.monotonic() < end:
                time.sleep(0.01)
            time.sleep(0.1)
            assert len(mock.targets_received()) == sent + 1
        finally:
            resumed.close()


# -- issue 19: what a real ArduCopter does that the mock once did not -------------------
def test_a_flight_started_while_the_vehicle_boots_waits_and_flies(fly: Any) -> None:
    """ArduCopter accepts GUIDED while booting and its end of boot sets STABILIZE again."""
    mock, flight, events = fly(mock_kw={"boot_time_s": 3.0})
    flight.start()  # at once: the mock is still in MAV_STATE_BOOT
    flight.wait_ready(20.0)
    slot_wall = flight.controller.settings.slot_wall_s
    fly_slots(flight, range(1, len(POINTS)), slot_wall, time.time())
    view = flight.wait_state({"done"}, 10.0)
    assert all(t["reached_at"] is not None for t in view["targets"])
    reasons = [e.get("reason") for e in events if e["type"] == "flight"]
    assert "waiting for the vehicle to boot (HEARTBEAT system_status BOOT)" in reasons
    texts = [e["text"] for e in events if e["type"] == "status"]
    assert "ArduPilot Ready" in texts and "vehicle booted" in texts
    # Control was taken after the boot: nothing overrode, GUIDED asked once.
    assert not any("GUIDED asked again" in t for t in texts)
    assert view["target_confirmation"] == {"by": "echo", "echo": "streaming", "reason": None}
    assert mock.state()["mode"] == "GUIDED"  # hovering at the end, as asked


def test_a_real_override_after_arming_still_ends_overridden(fly: Any) -> None:
    mock, flight, _ = fly(mock_kw={"boot_time_s": 1.0})
    flight.start()
    flight.wait_ready(20.0)
    assert mock.state()["armed"] and mock.state()["mode"] == "GUIDED"
    flight.decide(1, POINTS[1])
    time.sleep(0.1)
    mock.switch_mode("LOITER")
    view = flight.wait_state({"overridden"}, 5.0)
    assert view["reason"] == "mode changed to LOITER by someone else"
    time.sleep(0.3)
    assert mock.state()["mode"] == "LOITER"  # never fought


@pytest.mark.parametrize(
    ("target_echo", "why"),
    [
        ("never", "no POSITION_TARGET_GLOBAL_INT came although asked for"),
        ("refused", "SET_MESSAGE_INTERVAL for message 87 refused with MAV_RESULT 2"),
    ],
)
def test_a_vehicle_that_never_streams_the_echo_is_flown_by_its_motion(
    fly: Any, target_echo: str, why: str
) -> None:
    mock, flight, events = fly(mock_kw={"target_echo": target_echo}, echo_timeout_s=1.0)
    flight.start()
    flight.wait_ready(30.0)
    slot_wall = flight.controller.settings.slot_wall_s
    fly_slots(flight, range(1, len(POINTS)), slot_wall, time.time())
    view = flight.wait_state({"done", "failed"}, 15.0)
    assert view["state"] == "done", view["reason"]
    assert view["target_confirmation"] == {"by": "motion", "echo": "unavailable", "reason": why}
    assert all(t["reached_at"] is not None for t in view["targets"])
    texts = [e["text"] for e in events if e["type"] == "status"]
    assert any(t.startswith("target echoes unavailable") for t in texts)
    # Targets sent before the echo was found missing had the echo check (how many
    # depends on the host's pace); every later one is confirmed by motion.
    assert "target confirmed by the vehicle's motion" in texts
    assert all(r["accepted"] for r in mock.targets_received())


def test_a_target_the_vehicle_does_not_fly_fails_by_motion_without_echoes(fly: Any) -> None:
    mock, flight, _ = fly(mock_kw={"target_echo": "refused"}, echo_timeout_s=1.0)
    flight.start()
    flight.wait_ready(30.0)
    # The vehicle ignores targets from now on (outside GUIDED it ignores them silently;
    # here the mock is told to take no target while still reporting GUIDED).
    with mock._lock:
        mock.sim.fly_to = lambda *_args: None  # type: ignore[method-assign]
    flight.decide(1, POINTS[1])
    view = flight.wait_state({"failed"}, 10.0)
    assert "no motion towards it" in view["reason"]
    end = time.monotonic() + 2.0
    while time.monotonic() < end and mock.state()["mode"] != "LOITER":
        time.sleep(0.02)
    assert mock.state()["mode"] == "LOITER"  # left holding
