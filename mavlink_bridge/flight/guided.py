"""A live guided flight driven over an open :class:`~mavlink_bridge.link.VehicleLink`.

:class:`GuidedFlight` is the thin driver of a
:class:`~mavlink_bridge.flight.controller.FlightController`: a background thread feeds
it every message the link receives (through
:meth:`VehicleLink.add_listener`), calls ``poll`` at its deadlines (bounded
waits), sends what it returns over the same link (no second connection) and
hands every telemetry event and state change to ``on_event``.
"""

from __future__ import annotations

import bisect
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from mavlink_bridge.codec import Message
from mavlink_bridge.encoding import Origin
from mavlink_bridge.errors import BridgeError, TransferTimeoutError, VehicleRefusedError
from mavlink_bridge.flight.base import FlightChanges
from mavlink_bridge.flight.controller import (
    TERMINAL_STATES,
    FlightController,
    FlightSettings,
    FlightState,
    TargetCheck,
)
from mavlink_bridge.flight.limits import LimitsCheck
from mavlink_bridge.flight.transit import TransitPlanner
from mavlink_bridge.link import VehicleLink

__all__ = ["GuidedFlight"]

EventCallback = Callable[[dict[str, Any]], None]
log = logging.getLogger(__name__)
MAX_WAIT_S = 0.05  # the driver loop wakes at least this often


class GuidedFlight:
    """Fly one online session on ``link``.

    Parameters
    ----------
    link : VehicleLink
        An open link (owned by the caller; :meth:`close` does not close it).
    settings : FlightSettings
    origin : Origin
    start_enu_m : (float, float)
        q[0].
    on_event : callable, optional
        Called with every event dict of :meth:`FlightController.drain_events`
        (state changes are ``type: "flight"`` events), in order, from the
        driver thread or from the thread calling :meth:`decide` /
        :meth:`abort`.  It must be quick and must not raise.
    target_check : callable, optional
        Passed to the controller.
    transit_planner : callable, optional
        Passed to the controller: the planned hop to q[0] and way home
        (:mod:`mavlink_bridge.flight.transit`).
    limits_check : callable, optional
        Passed to the controller: the vehicle's limits read before arming
        (:class:`~mavlink_bridge.flight.limits.VehicleLimits`) -> a reason to
        refuse the flight, or None (default: the plan's speed against the
        vehicle's, and GUID_OPTIONS bit 6).
    clock : callable, optional
        Wall clock (``time.time``).
    controller : FlightController, optional
        An existing controller (:meth:`resume` passes the restored one).
    """

    def __init__(
        self,
        link: VehicleLink,
        settings: FlightSettings,
        origin: Origin,
        start_enu_m: tuple[float, float],
        *,
        on_event: EventCallback | None = None,
        target_check: TargetCheck | None = None,
        clock: Callable[[], float] | None = None,
        controller: FlightController | None = None,
        transit_planner: TransitPlanner | None = None,
        limits_check: LimitsCheck | None = None,
    ) -> None:
        self.link = link
        self._clock = clock or time.time
        self.controller = controller or FlightController(
            settings,
            origin,
            start_enu_m,
            self._clock(),
            target_check=target_check,
            transit_planner=transit_planner,
            limits_check=limits_check,
        )
        self._on_event = on_event
        self._inbox: queue.SimpleQueue[Message] = queue.SimpleQueue()
        self._lock = threading.RLock()
        self._changed = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._started = False

    @classmethod
    def resume(
        cls,
        link: VehicleLink,
        snapshot: dict[str, Any],
        *,
        on_event: EventCallback | None = None,
        target_check: TargetCheck | None = None,
        clock: Callable[[], float] | None = None,
        transit_planner: TransitPlanner | None = None,
        limits_check: LimitsCheck | None = None,
    ) -> GuidedFlight:
        """Re-attach to a flight from :meth:`snapshot` (after a restart); already running.

        Nothing is sent on re-attaching: the vehicle holds its last target,
        and the next decided slot is flown as usual.
        """
        now = (clock or time.time)()
        controller = FlightController.restore(
            snapshot,
            now,
            target_check=target_check,
            transit_planner=transit_planner,
            limits_check=limits_check,
        )
        flight = cls(
            link,
            controller.settings,
            controller.origin,
            controller.start_enu_m,
            on_event=on_event,
            clock=clock,
            controller=controller,
        )
        flight._started = True
        flight._run_thread()
        return flight

    # -- driving ----------------------------------------------------------------
    def _run_thread(self) -> None:
        self.link.add_listener(self._inbox.put)
        self._thread = threading.Thread(target=self._loop, name="guided-flight", daemon=True)
        self._thread.start()

    def _send(self, out: list[Message]) -> None:
        for msg in out:
            try:
                self.link.send(msg)
            except BridgeError as exc:  # the controller sees the silence as link_lost
                log.warning("guided flight: send failed: %s", exc)
                return

    def _after(self, out: list[Message]) -> None:
        """Send ``out``, hand the events over, wake the waiters (lock held)."""
        self._send(out)
        for event in self.controller.drain_events():
            if self._on_event is not None:
                try:
                    self._on_event(event)
                except Exception:  # a listener's bug must not stop the flight
                    log.exception("guided flight: on_event failed")
        self._changed.notify_all()

    def _loop(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                deadline = self.controller.deadline()
            now = self._clock()
            wait = MAX_WAIT_S if deadline is None else min(max(deadline - now, 0.0), MAX_WAIT_S)
            try:
                msg: Message | None = self._inbox.get(timeout=wait)
            except queue.Empty:
                msg = None
            with self._lock:
                out: list[Message] = []
                while msg is not None:
                    out += self.controller.receive(msg, self._clock())
                    try:
                        msg = self._inbox.get_nowait()
                    except queue.Empty:
                        msg = None
                out += self.controller.poll(self._clock())
                self._after(out)

    def start(self) -> None:
        """Start the flight (GUIDED, arm, take off, q[0]) and the driver thread."""
        with self._lock:
            if self._started:
                return
            self._started = True
            self._run_thread()
            self._after(self.controller.start(self._clock()))

    def _wait(self, done: Callable[[], bool], timeout_s: float) -> dict[str, Any]:
        end = time.monotonic() + timeout_s
        with self._lock:
            while True:
                c = self.controller
                if c.state is FlightState.FAILED and c.failure is not None:
                    raise self._error(c.failure)
                if done():
                    return c.view()
                if c.state in TERMINAL_STATES:
                    raise VehicleRefusedError(
                        f"flight ended while waiting: {c.state} ({c.reason})", list(c.reasons)
                    )
                left = end - time.monotonic()
                if left <= 0:
                    last = f"; vehicle said: {c.reasons[-1]}" if c.reasons else ""
                    raise TransferTimeoutError(
                        f"flight still {c.state} after {timeout_s:g} s{last}"
                    )
                self._changed.wait(min(left, 0.1))

    @staticmethod
    def _error(failure: dict[str, Any]) -> BridgeError:
        reason = str(failure.get("reason"))
        if failure.get("kind") == "timeout":
            return TransferTimeoutError(reason)
        return VehicleRefusedError(
            reason,
            list(failure.get("reasons") or []),
            failure.get("command"),
            failure.get("result"),
        )

    def wait_accepted(self, timeout_s: float) -> dict[str, Any]:
        """Block until the vehicle accepted control (bounded); return :meth:`view`.

        Accepted: GUIDED set (ArduPilot), arming accepted and, with
        ``takeoff``, NAV_TAKEOFF acknowledged.  Arming refusals while the
        vehicle is not ready are waited out for ``settings.arm_timeout_s``.

        Raises
        ------
        VehicleRefusedError
            The vehicle refused (``reasons`` = its STATUSTEXTs; the message
            ends with the last one).
        TransferTimeoutError
            No HEARTBEAT / no COMMAND_ACK in time (or ``timeout_s`` passed).
        """
        return self._wait(lambda: self.controller.accepted, timeout_s)

    def wait_ready(self, timeout_s: float) -> dict[str, Any]:
        """Block until the flight left ``preparing`` (bounded); return :meth:`view`.

        Raises
        ------
        VehicleRefusedError
            The vehicle refused (its STATUSTEXT reasons / COMMAND_ACK result).
        TransferTimeoutError
            It did not answer in time.
        """
        return self._wait(lambda: self.controller.state is not FlightState.PREPARING, timeout_s)

    def wait_state(self, states: set[str], timeout_s: float) -> dict[str, Any]:
        """Block until the state is one of ``states`` (bounded); return :meth:`view`.

        Raises
        ------
        TransferTimeoutError
            Not reached in ``timeout_s``.
        """
        end = time.monotonic() + timeout_s
        with self._lock:
            while self.controller.state not in states:
                left = end - time.monotonic()
                if left <= 0:
                    raise TransferTimeoutError(
                        f"flight {self.controller.state}, not {sorted(states)}, "
                        f"after {timeout_s:g} s"
                    )
                self._changed.wait(min(left, 0.1))
            return self.controller.view()

    def decide(
        self,
        slot: int,
        target_enu_m: tuple[float, float],
        trajectory: dict[str, Any] | None = None,
    ) -> None:
        """Fly slot ``slot``'s decided target at once (idempotent per slot).

        ``trajectory``: the slot's planned segment (trajectory guidance).

        Raises
        ------
        BridgeInputError
            A slot outside 1..N, a malformed target or trajectory.
        """
        with self._lock:
            self._after(self.controller.decide(slot, target_enu_m, self._clock(), trajectory))

    def flown(self, since: int = 0) -> list[tuple[float, float, float, float]]:
        """The positions flown from index ``since`` on: (wall s, east, north, up) (thread-safe)."""
        with self._lock:
            return self.controller.flown[since:]

    def motion(self) -> dict[str, Any]:
        """:meth:`FlightController.motion` (thread-safe)."""
        with self._lock:
            return self.controller.motion()

    def flown_after(self, wall_s: float) -> list[tuple[float, float, float, float]]:
        """The positions flown from the last one before ``wall_s`` on (thread-safe): what a
        caller that keeps the figures of earlier positions reads (not the whole record)."""
        with self._lock:
            flown = self.controller.flown
            return flown[max(bisect.bisect_left(flown, (wall_s,)) - 1, 0) :]

    def abort(self, action: str = "hold", reason: str | None = None) -> None:
        """Give the vehicle back with ``"hold"``, ``"rtl"`` or ``"land"`` (``reason``: why)."""
        with self._lock:
            self._after(self.controller.abort(action, self._clock(), reason))

    @property
    def state(self) -> str:
        """The controller's state."""
        with self._lock:
            return str(self.controller.state)

    def view(self) -> dict[str, Any]:
        """:meth:`FlightController.view` (thread-safe)."""
        with self._lock:
            return self.controller.view()

    def snapshot(self) -> dict[str, Any]:
        """:meth:`FlightController.snapshot` (thread-safe)."""
        with self._lock:
            return self.controller.snapshot()

    @property
    def slot(self) -> int:
        """The last slot whose target was sent (thread-safe; the view is not built)."""
        with self._lock:
            return self.controller.slot

    def outputs(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """The view and the snapshot at one instant; the changes noted so far are
        forgotten (:meth:`changes` reports those after it) (thread-safe)."""
        with self._lock:
            self.controller.take_changed()
            return self.controller.view(), self.controller.snapshot()

    def changes(self, extra: Iterable[int] = ()) -> FlightChanges:
        """:meth:`FlightController.changes` (thread-safe)."""
        with self._lock:
            return self.controller.changes(extra)

    def close(self) -> None:
        """Stop the driver thread (the link stays open; the vehicle keeps its target)."""
        self._stop.set()
        self.link.remove_listener(self._inbox.put)
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def __enter__(self) -> GuidedFlight:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
