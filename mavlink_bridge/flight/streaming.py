"""Trajectory guidance inside the flight controller: the setpoint stream and the flown positions.

:class:`StreamingController` sits between
:class:`~mavlink_bridge.flight.base.FlightControllerBase` and
:class:`~mavlink_bridge.flight.controller.FlightController`: the controller
calls its hooks (a decision's trajectory segment, q[0] reached, each poll,
the finish) and everything of ``guidance="trajectory"`` lives here.

* From the moment q[0] is reached (state ``ready``) the flight streams
  ``SET_POSITION_TARGET_GLOBAL_INT`` frame 6, type_mask 3072, every
  ``1 / (setpoint_rate_hz * speedup)`` wall seconds: a hover at q[0] until
  slot 1 is decided, then the commanded state of
  :class:`~mavlink_bridge.flight.trajectory.SetpointStream` at plan time
  ``(now - t1) * speedup``.
* ArduPilot flies the stream in GUIDED.  PX4 needs the stream before OFFBOARD
  can be engaged: it is streamed (a hover at q[0]) for
  :data:`OFFBOARD_LEAD_S` first, then ``MAV_CMD_DO_SET_MODE`` OFFBOARD is
  sent; OFFBOARD is the control mode from then on (leaving it is an override).
* Every setpoint is checked (:func:`~mavlink_bridge.flight.trajectory.check_setpoint`)
  from the last one sent; a failing one is not sent: ``failed``, LOITER / Hold.
* After a gap of more than :data:`STREAM_RESTART_S` (2 vehicle s; a lost
  link: the vehicle may be near its GUID_TIMEOUT of 3 s) it restarts from the
  vehicle's reported position and velocity; a shorter gap (a busy machine: at
  speedup 10 one vehicle second is 100 ms of wall time) is stepped over, since the
  vehicle's input moved on with the last setpoint's velocity and acceleration.
* Confirmation (ArduPilot; PX4 has no echo and is confirmed by its ACKs): the vehicle
  echoes ``POSITION_TARGET_GLOBAL_INT`` (asked for as in position guidance).  An echo
  that matches a setpoint sent within the last ``echo_timeout_s`` confirms the stream.
  No matching echo for ``echo_timeout_s``: once a grace (one lost echo), then the
  stream was dropped: ``failed`` (kind ``dropped``), LOITER.  A vehicle that refuses
  or never sends the echo (``echo_state`` ``unavailable``, as for position targets) is
  confirmed by its motion instead: it is within :func:`stream_track_tolerance_m` of a
  setpoint sent within the window, or it moved :data:`STREAM_MOTION_M` closer to the
  latest one since the window began.
* The finish (``hover``): the stream stops; ArduPilot gets a position-only
  target at the end point (it holds there), PX4 is put in Hold.

Every flight (either guidance) records the positions it receives once q[0] is
reached (:attr:`StreamingController.flown`, wall time and [east, north, up]):
the service computes the flown rate and the tracking error from them.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, Self

from mavlink_bridge.codec import Message
from mavlink_bridge.encoding import Origin
from mavlink_bridge.errors import BridgeInputError
from mavlink_bridge.flight.base import FlightControllerBase
from mavlink_bridge.flight.encoding import echo_matches, position_target
from mavlink_bridge.flight.limits import LimitsCheck
from mavlink_bridge.flight.settings import FlightSettings, FlightState, TargetCheck
from mavlink_bridge.flight.trajectory import (
    Limits,
    Segment,
    Setpoint,
    SetpointStream,
    check_segment,
    check_setpoint,
    clip_norm,
    trajectory_target,
)
from mavlink_bridge.flight.transit import TransitPlanner

__all__ = ["FLOWN_KEPT", "OFFBOARD_LEAD_S", "StreamingController"]

OFFBOARD_LEAD_S = 1.0  # wall seconds of stream before PX4 is asked for OFFBOARD
FLOWN_KEPT = 100_000  # positions kept for the flown rate (2.8 h at 10 Hz)
# A stream silent this long (vehicle seconds; ArduCopter's GUID_TIMEOUT is 3 s) restarts
# from the vehicle's reported state; a shorter gap (a busy machine) is stepped over.  It was
# 1 s: on a loaded machine at speedup 10 a 100 ms stall of the flight's thread restarted
# the stream from the vehicle's (stale) reported position, and from behind a plan that
# cruises near V_max the commanded state could not catch up again (bench_flight.py).
STREAM_RESTART_S = 2.0
STREAMING_STATES = frozenset({FlightState.READY, FlightState.FLYING, FlightState.WAITING})
# Echo confirmation of the stream: setpoints sent within the last echo_timeout_s are kept
# (at most this many) for matching; without echoes, the vehicle confirms the stream by
# being within STREAM_TRACK_S of flight at V_max (or the acceptance radius) of one of
# them, or by getting STREAM_MOTION_M closer to the latest one.
STREAM_SENT_KEPT = 4096
STREAM_TRACK_S = 1.0
STREAM_MOTION_M = 1.0


def stream_track_tolerance_m(settings: FlightSettings) -> float:
    """How near a sent setpoint the vehicle must be to confirm the stream without echoes."""
    return max(settings.acceptance_radius_m, STREAM_TRACK_S * settings.max_speed_mps)


class StreamingController(FlightControllerBase):
    """Trajectory guidance and the flown positions (hooks of the flight controller)."""

    def __init__(
        self,
        settings: FlightSettings,
        origin: Origin,
        start_enu_m: tuple[float, float],
        now: float,
        *,
        target_check: TargetCheck | None = None,
        transit_planner: TransitPlanner | None = None,
        limits_check: LimitsCheck | None = None,
    ) -> None:
        super().__init__(
            settings, origin, start_enu_m, now, target_check=target_check,
            transit_planner=transit_planner, limits_check=limits_check,
        )  # fmt: skip
        s = self.settings
        self.trajectory_guidance = s.guidance == "trajectory"
        self.plan_limits: Limits | None = None
        if s.max_accel_mps2 is not None:
            self.plan_limits = Limits(s.max_speed_mps, s.max_accel_mps2, s.max_jerk_mps3)
        self.stream: SetpointStream | None = (
            SetpointStream(self.plan_limits, s.slot_duration_s)
            if self.trajectory_guidance and self.plan_limits is not None
            else None
        )
        self._segments: dict[int, Segment] = {}
        self._streaming = False
        self._stream_next: float | None = None
        self._stream_home: tuple[float, float] = self.start_enu_m
        self._offboard_at: float | None = None
        self._offboard = False
        self.setpoints_sent = 0
        self.flown: list[tuple[float, float, float, float]] = []  # wall s, east, north, up
        # Echo confirmation (ArduPilot): (wall s, lat_e7, lon_e7, east, north) sent lately.
        self._stream_sent: deque[tuple[float, int, int, float, float]] = deque(
            maxlen=STREAM_SENT_KEPT
        )
        self._stream_echo_deadline: float | None = None
        self._stream_echo_missed = False
        self._stream_window_distance_m: float | None = None
        self.stream_confirmed_at: float | None = None

    # -- hooks called by the controller ------------------------------------------
    def _fail(
        self,
        reason: str,
        now: float,
        *,
        kind: str = "refused",
        hold: bool = True,
        command: int | None = None,
        result: int | None = None,
    ) -> list[Message]:  # pragma: no cover - the controller's
        raise NotImplementedError

    @property
    def _period_s(self) -> float:
        return 1.0 / (self.settings.setpoint_rate_hz * self.settings.speedup)

    def _plan_time(self, now: float) -> float | None:
        return None if self.t1 is None else (now - self.t1) * self.settings.speedup

    def _take_segment(
        self, slot: int, target_m: tuple[float, float], trajectory: Any
    ) -> str | None:
        """A decision's trajectory segment: parsed and checked (a reason to refuse it, or None).

        Raises
        ------
        BridgeInputError
            A malformed ``trajectory``.
        """
        if trajectory is None or self.plan_limits is None:
            return None
        tau = self.settings.slot_duration_s
        segment = Segment.from_json(trajectory, (slot - 1) * tau)
        reason = check_segment(segment, self.plan_limits, target_m, tau)
        if reason is not None:
            return f"slot {slot}: {reason}"
        self._segments[slot] = segment
        return None

    def _stream_fly(self, slot: int, target_m: tuple[float, float], now: float) -> None:
        """Slot ``slot``'s target is the one flown now: the stream follows its segment."""
        if self.stream is None:
            return
        self.stream.decide(slot, target_m, self._segments.pop(slot, None), self._plan_time(now))
        for old in [k for k in self._segments if k < slot]:
            del self._segments[old]

    def _stream_start(self, now: float) -> list[Message]:
        """q[0] reached: start the stream (a hover at the vehicle's position)."""
        if self.stream is None or self._streaming:
            return []
        self._streaming = True
        if self.position_m is not None:
            self._stream_home = (self.position_m[0], self.position_m[1])
        self._stream_next = now
        self._offboard = not self.px4
        self._offboard_at = now + OFFBOARD_LEAD_S if self.px4 else None
        self._event("status", now, text="trajectory guidance: setpoint stream started")
        return []

    def _stream_deadline(self) -> float | None:
        if not self._streaming or self._state not in STREAMING_STATES:
            return None
        return self._stream_next

    def _stream_tick(self, now: float) -> list[Message]:
        """Send the setpoint due now (and PX4's switch to OFFBOARD once streamed)."""
        stream = self.stream
        if (
            stream is None
            or not self._streaming
            or self._state not in STREAMING_STATES
            or self._stream_next is None
        ):
            return []
        if self._stream_echo_deadline is not None and now >= self._stream_echo_deadline:
            failed = self._stream_echo_missing(now)
            if failed:
                return failed
        if now < self._stream_next:
            return []
        period = self._period_s
        # On time: the next one a period after this one's due time; behind: a period from now.
        behind = now - self._stream_next > period / 2
        self._stream_next = now + period if behind else self._stream_next + period
        out: list[Message] = []
        t_s = self._plan_time(now)
        if not self._offboard or t_s is None:
            setpoint = Setpoint(0.0, self._stream_home, (0.0, 0.0), (0.0, 0.0))
            stream.last = None
        else:
            last = stream.last
            if last is None or t_s - last.t_s > STREAM_RESTART_S:
                # From where the vehicle is, as it moves (a first setpoint, or one after a
                # silence the vehicle may have timed out on).
                velocity = (0.0, 0.0) if last is None else self.velocity_mps
                stream.begin(
                    t_s, self._vehicle_enu(), clip_norm(velocity, self.settings.max_speed_mps)
                )
                assert stream.last is not None
                setpoint = stream.last
            else:
                setpoint, _ = stream.step(t_s)
                if setpoint is last:
                    return []
                assert self.plan_limits is not None
                reason = check_setpoint(last, setpoint, self.plan_limits)
                if reason is not None:
                    self._streaming = False
                    return self._fail(f"setpoint refused at plan time {t_s:.2f} s: {reason}", now,
                                      kind="check")  # fmt: skip
                stream.commit(setpoint)
        message = self._setpoint_message(setpoint, now)
        out.append(message)
        self.setpoints_sent += 1
        if self._offboard and not self.px4:
            self._stream_sent_one(message, setpoint, now)
        if self._offboard_at is not None and now >= self._offboard_at and not self._offboard:
            self._offboard_at = None
            self._offboard = True
            out += self._set_mode("OFFBOARD", "offboard", now)
        return out

    # -- echo confirmation of the stream (ArduPilot) ----------------------------------
    def _stream_sent_one(self, message: Message, setpoint: Setpoint, now: float) -> None:
        """Keep a sent setpoint for the echo match; the first one opens the window."""
        e, n = setpoint.position_m
        self._stream_sent.append((now, int(message.lat_int), int(message.lon_int), e, n))
        if self._stream_echo_deadline is None:
            self._stream_window(now)

    def _stream_window(self, now: float) -> None:
        """A new confirmation window of ``echo_timeout_s`` from ``now``."""
        self._stream_echo_deadline = now + self.settings.echo_timeout_s
        latest = self._stream_sent[-1] if self._stream_sent else None
        self._stream_window_distance_m = (
            None
            if latest is None or self.position_m is None
            else math.dist(self.position_m[:2], latest[3:])
        )

    def _stream_recent(self, now: float) -> list[tuple[float, int, int, float, float]]:
        horizon = now - self.settings.echo_timeout_s
        while self._stream_sent and self._stream_sent[0][0] < horizon:
            self._stream_sent.popleft()
        return list(self._stream_sent)

    def _stream_confirmed(self, now: float) -> None:
        self.stream_confirmed_at = now
        self._stream_echo_missed = False
        self._stream_window(now)

    def _stream_echo(self, msg: Message, now: float) -> bool:
        """An echo while streaming: True when it is the stream's (then it is handled here)."""
        if not self._streaming or self._stream_echo_deadline is None:
            return False
        alt_amsl = self._home_amsl() + self.settings.altitude_m
        for _, lat_e7, lon_e7, _, _ in self._stream_recent(now):
            if echo_matches(msg, lat_e7, lon_e7, alt_amsl):
                self._stream_confirmed(now)
                break
        return True

    def _stream_motion(self, now: float) -> None:
        """Without echoes: a position near a recent setpoint (or closing on the latest one)."""
        if (
            self.echo_state != "unavailable"
            or self._stream_echo_deadline is None
            or self.position_m is None
        ):
            return
        recent = self._stream_recent(now)
        if not recent:
            return
        here = self.position_m[:2]
        near = min(math.dist(here, r[3:]) for r in recent)
        start = self._stream_window_distance_m
        latest = math.dist(here, recent[-1][3:])
        if start is None:
            self._stream_window_distance_m = latest
        if near <= stream_track_tolerance_m(self.settings) or (
            start is not None and start - latest >= STREAM_MOTION_M
        ):
            self._stream_confirmed(now)

    def _stream_echo_missing(self, now: float) -> list[Message]:
        """No confirmation within ``echo_timeout_s``: a grace once, then ``failed`` (dropped)."""
        s = self.settings
        if self.echo_state in ("unknown", "requested"):
            # Not one echo on this link although asked for: the vehicle does not send them
            # (as for position targets); the stream is confirmed by its motion from now.
            self._echo_unavailable("no POSITION_TARGET_GLOBAL_INT came although asked for", now)
        if not self._stream_echo_missed:
            self._stream_echo_missed = True
            self._stream_window(now)
            self._stream_motion(now)
            return []
        self._stream_echo_deadline = None
        self._streaming = False
        if self.echo_state == "unavailable":
            why = (
                f"the vehicle stayed farther than {stream_track_tolerance_m(s):g} m from every "
                f"setpoint for {2 * s.echo_timeout_s:g} s; target echoes unavailable: "
                f"{self.echo_reason}"
            )
        else:
            why = f"no POSITION_TARGET_GLOBAL_INT echo of it for {2 * s.echo_timeout_s:g} s"
        return self._fail(
            f"setpoint stream not followed by the vehicle ({why}; mode {self._vehicle_mode()})",
            now,
            kind="dropped",
        )

    def _echo_unavailable(self, reason: str, now: float) -> None:  # pragma: no cover
        raise NotImplementedError  # the controller's

    def _vehicle_enu(self) -> tuple[float, float]:
        if self.position_m is None:
            return self._stream_home
        return self.position_m[0], self.position_m[1]

    def _setpoint_message(self, setpoint: Setpoint, now: float) -> Message:
        lat_e7, lon_e7 = self._geodetic_e7(*setpoint.position_m)
        return trajectory_target(
            self.target_system or 1,
            self.target_component,
            lat_e7,
            lon_e7,
            self.settings.altitude_m,
            setpoint.velocity_mps,
            setpoint.acceleration_mps2,
            time_boot_ms=int((now - self.created_at) * 1000),
        )

    def _stream_stop(self, now: float, hover_at: tuple[float, float] | None) -> list[Message]:
        """The stream ends; with ``hover_at`` the vehicle is left holding there."""
        if not self._streaming:
            return []
        self._streaming = False
        self._stream_next = None
        self._stream_echo_deadline = None
        if hover_at is None or self.target_system is None:
            return []
        if self.px4:
            return self._set_mode("HOLD", "finish", now)
        lat_e7, lon_e7 = self._geodetic_e7(*hover_at)
        return [
            position_target(
                self.target_system, self.target_component, lat_e7, lon_e7,
                self.settings.altitude_m,
            )
        ]  # fmt: skip

    def _record_flown(self, now: float) -> None:
        if self.position_m is None or not (self._q0_reached or self._slot > 0):
            return
        e, n, u = self.position_m
        self.flown.append((now, e, n, u))
        if len(self.flown) > FLOWN_KEPT:
            del self.flown[: len(self.flown) - FLOWN_KEPT]

    # -- outputs ------------------------------------------------------------------
    def view(self, *, rows: bool = True) -> dict[str, Any]:
        """The base view; trajectory guidance adds ``guidance`` and ``setpoints_sent``."""
        view = super().view(rows=rows)
        if self.trajectory_guidance:
            view["guidance"] = self.settings.guidance
            view["setpoints_sent"] = self.setpoints_sent
        return view

    def snapshot(self, *, rows: bool = True) -> dict[str, Any]:
        """The base snapshot plus the stream (the segments not flown yet, the last setpoint)."""
        snap = super().snapshot(rows=rows)
        if self.stream is not None:
            snap["stream"] = {
                **self.stream.snapshot(self._slot - 1),  # the one flown may be the previous
                "pending": {str(k): s.to_json() for k, s in self._segments.items()},
                "streaming": self._streaming,
                "home": list(self._stream_home),
                "offboard": self._offboard,
                "setpoints_sent": self.setpoints_sent,
            }
        return snap

    @classmethod
    def restore(
        cls,
        snapshot: dict[str, Any],
        now: float,
        *,
        target_check: TargetCheck | None = None,
        transit_planner: TransitPlanner | None = None,
        limits_check: LimitsCheck | None = None,
    ) -> Self:
        """The base restore plus the stream; the stream restarts from the vehicle's position."""
        flight = super().restore(
            snapshot,
            now,
            target_check=target_check,
            transit_planner=transit_planner,
            limits_check=limits_check,
        )
        data = snapshot.get("stream")
        if data is not None and flight.stream is not None:
            try:
                flight.stream.restore(data)
                flight._segments = {int(k): Segment.restore(v) for k, v in data["pending"].items()}
                flight._streaming = bool(data["streaming"])
                flight._stream_home = (data["home"][0], data["home"][1])
                flight._offboard = bool(data["offboard"])
                flight.setpoints_sent = int(data["setpoints_sent"])
            except (KeyError, TypeError, ValueError, IndexError) as exc:
                why = f"not a stream snapshot: {exc!r}"
                raise BridgeInputError("snapshot.stream", why) from exc
            flight.stream.last = None  # a new link: start again from where the vehicle is
            # The echo check starts afresh with the setpoints sent on the new link.
            if flight._streaming:
                flight._stream_next = now
        return flight
