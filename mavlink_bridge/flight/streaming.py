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
* After a gap of more than :data:`STREAM_RESTART_S` (1 vehicle s; a lost
  link) it restarts from the vehicle's reported position and velocity.
* The finish (``hover``): the stream stops; ArduPilot gets a position-only
  target at the end point (it holds there), PX4 is put in Hold.

Every flight (either guidance) records the positions it receives once q[0] is
reached (:attr:`StreamingController.flown`, wall time and [east, north, up]):
the service computes the flown rate and the tracking error from them.
"""

from __future__ import annotations

from typing import Any, Self

from mavlink_bridge.codec import Message
from mavlink_bridge.encoding import Origin
from mavlink_bridge.errors import BridgeInputError
from mavlink_bridge.flight.base import FlightControllerBase
from mavlink_bridge.flight.encoding import position_target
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
# from the vehicle's reported state; a shorter gap (a busy machine) is stepped over.
STREAM_RESTART_S = 1.0
STREAMING_STATES = frozenset({FlightState.READY, FlightState.FLYING, FlightState.WAITING})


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
            or now < self._stream_next
        ):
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
        out.append(self._setpoint_message(setpoint, now))
        self.setpoints_sent += 1
        if self._offboard_at is not None and now >= self._offboard_at and not self._offboard:
            self._offboard_at = None
            self._offboard = True
            out += self._set_mode("OFFBOARD", "offboard", now)
        return out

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
    def view(self) -> dict[str, Any]:
        """The base view; trajectory guidance adds ``guidance`` and ``setpoints_sent``."""
        view = super().view()
        if self.trajectory_guidance:
            view["guidance"] = self.settings.guidance
            view["setpoints_sent"] = self.setpoints_sent
        return view

    def snapshot(self) -> dict[str, Any]:
        """The base snapshot plus the stream (the segments not flown yet, the last setpoint)."""
        snap = super().snapshot()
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
            if flight._streaming:
                flight._stream_next = now
        return flight
