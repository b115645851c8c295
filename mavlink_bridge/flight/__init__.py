"""The live flight: a sans-IO controller and the driver that flies it over a link.

:mod:`mavlink_bridge.flight.controller` (:class:`FlightController`, every
transition) builds on :mod:`~mavlink_bridge.flight.base` (what it keeps, its
view and snapshot), :mod:`~mavlink_bridge.flight.settings`,
:mod:`~mavlink_bridge.flight.targets` and :mod:`~mavlink_bridge.flight.encoding`
(the ArduPilot and PX4 messages); :mod:`mavlink_bridge.flight.guided`
(:class:`GuidedFlight`) drives it over an open :class:`~mavlink_bridge.link.VehicleLink`.

The controller's public names are importable from here, as they were from
the former ``mavlink_bridge.flight`` module.

Why here: the flight builds on the codec, the encoding and the link; only
the service imports it.  Dependencies point one way.
"""

from mavlink_bridge.flight.controller import (
    ABORT_ACTIONS,
    ACTIVE_STATES,
    FINISH_ACTIONS,
    HISTORY,
    SNAPSHOT_VERSION,
    STALL_ACTIONS,
    TERMINAL_STATES,
    FlightController,
    FlightSettings,
    FlightState,
    PlanTiming,
    TargetCheck,
    iso,
    mode_name,
    required_speed_mps,
)
from mavlink_bridge.flight.guided import GuidedFlight

__all__ = [
    "ABORT_ACTIONS",
    "ACTIVE_STATES",
    "FINISH_ACTIONS",
    "HISTORY",
    "SNAPSHOT_VERSION",
    "STALL_ACTIONS",
    "TERMINAL_STATES",
    "FlightController",
    "FlightSettings",
    "FlightState",
    "GuidedFlight",
    "PlanTiming",
    "TargetCheck",
    "iso",
    "mode_name",
    "required_speed_mps",
]
