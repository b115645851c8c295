"""A live guided flight driven over an open :class:`~mavlink_bridge.link.VehicleLink`.

:class:`GuidedFlight` is the thin driver of a
:class:`~mavlink_bridge.flight.FlightController`: a background thread feeds
it every message the link receives (through
:meth:`VehicleLink.add_listener`), calls ``poll`` at its deadlines (bounded
waits), sends what it returns over the same link (no second connection) and
hands every telemetry event and state change to ``on_event``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from mavlink_bridge.encoding import Origin
from mavlink_bridge.flight import FlightController, FlightSettings, TargetCheck
from mavlink_bridge.link import VehicleLink

__all__ = ["GuidedFlight"]

EventCallback = Callable[[dict[str, Any]], None]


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
        Called (from the driver thread) with every event dict of
        :meth:`FlightController.drain_events`; state changes are ``type:
        "flight"`` events.  It must not block.
    target_check : callable, optional
        Passed to the controller.
    clock : callable, optional
        Wall clock (``time.time``).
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
    ) -> None:
        raise NotImplementedError

    @classmethod
    def resume(
        cls,
        link: VehicleLink,
        snapshot: dict[str, Any],
        *,
        on_event: EventCallback | None = None,
        target_check: TargetCheck | None = None,
        clock: Callable[[], float] | None = None,
    ) -> GuidedFlight:
        """Re-attach to a flight from :meth:`snapshot` (after a restart); already running."""
        raise NotImplementedError

    def start(self) -> None:
        """Start the flight (GUIDED, arm, take off, q[0]) and the driver thread."""
        raise NotImplementedError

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
        LinkError
            The link broke.
        """
        raise NotImplementedError

    def wait_ready(self, timeout_s: float) -> dict[str, Any]:
        """Block until the flight left ``preparing`` (bounded); return :meth:`view`.

        Raises
        ------
        VehicleRefusedError
            The vehicle refused (its STATUSTEXT reasons / COMMAND_ACK result).
        TransferTimeoutError
            It did not answer in time.
        """
        raise NotImplementedError

    def decide(self, slot: int, target_enu_m: tuple[float, float]) -> None:
        """Fly slot ``slot``'s decided target (idempotent per slot)."""
        raise NotImplementedError

    def abort(self, action: str = "hold") -> None:
        """Give the vehicle back with ``"hold"``, ``"rtl"`` or ``"land"``."""
        raise NotImplementedError

    @property
    def state(self) -> str:
        """The controller's state."""
        raise NotImplementedError

    def view(self) -> dict[str, Any]:
        """:meth:`FlightController.view` (thread-safe)."""
        raise NotImplementedError

    def snapshot(self) -> dict[str, Any]:
        """:meth:`FlightController.snapshot` (thread-safe)."""
        raise NotImplementedError

    def close(self) -> None:
        """Stop the driver thread (the link stays open; the vehicle keeps its target)."""
        raise NotImplementedError
