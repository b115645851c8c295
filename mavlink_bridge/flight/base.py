"""What a live flight's controller knows and says: its state, its messages, its outputs.

:class:`FlightControllerBase` holds everything
:class:`mavlink_bridge.flight.controller.FlightController` learns and keeps (the vehicle
as its messages describe it, the commands awaiting an answer, the decided
slots and their targets, the events), builds the commands it sends, and
gives its outputs: :meth:`~FlightControllerBase.view`, the events and the
:meth:`~FlightControllerBase.snapshot` that another process resumes from.
The transitions (inputs, deadlines, failsafes) are all in
:mod:`mavlink_bridge.flight.controller`; nothing here changes the flight's state
except :meth:`~FlightControllerBase.restore`, which rebuilds it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, fields
from typing import Any, Self

from mavlink_bridge.codec import Message
from mavlink_bridge.encoding import Origin
from mavlink_bridge.errors import BridgeInputError
from mavlink_bridge.flight.encoding import (
    MAV_CMD_DO_SET_MODE,
    Command,
    change_speed,
    geodetic_e7,
    mode_key,
    mode_name,
    mode_params,
    new_command,
    position_target,
    reposition,
)
from mavlink_bridge.flight.limits import LimitsCheck, LimitsReader
from mavlink_bridge.flight.settings import FlightSettings, FlightState, TargetCheck
from mavlink_bridge.flight.targets import Target, iso, point
from mavlink_bridge.flight.transit import Transit, TransitPlanner

__all__ = ["HISTORY", "SNAPSHOT_VERSION", "FlightChanges", "FlightControllerBase"]

HISTORY = 50  # events kept in the view
SNAPSHOT_VERSION = 1


@dataclass
class FlightChanges:
    """What changed since :meth:`FlightControllerBase.changes` was last asked, in a size that
    does not grow with the flight (what a store writes on every event).

    ``view`` and ``snapshot`` are :meth:`~FlightControllerBase.view` and
    :meth:`~FlightControllerBase.snapshot` with ``None`` in place of what grows by slot
    (``targets``; the snapshot's ``targets`` and ``decisions``); ``targets`` (the view's
    rows), ``records`` (the snapshot's) and ``decisions`` hold those of the slots that
    changed, by slot.
    """

    view: dict[str, Any]
    snapshot: dict[str, Any]
    targets: dict[int, dict[str, Any]]
    records: dict[int, dict[str, Any]]
    decisions: dict[int, list[float]]


class FlightControllerBase:
    """The state and the outputs of a :class:`~mavlink_bridge.flight.controller.FlightController`.

    Parameters are those of :class:`~mavlink_bridge.flight.controller.FlightController`.
    """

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
        if not isinstance(settings, FlightSettings):
            raise BridgeInputError("settings", "must be a FlightSettings")
        if not isinstance(origin, Origin):
            raise BridgeInputError("origin", "must be an Origin(lat_deg, lon_deg, alt_m)")
        self.settings = settings
        self.origin = origin
        self.start_enu_m = point(start_enu_m, "start_enu_m")
        self.target_check = target_check
        # Planned transits (the hop to q[0], the way home): mavlink_bridge.flight.transit.
        self.transit_planner = transit_planner
        self._transit: Transit | None = None
        self._transits: dict[str, dict[str, Any]] = {}  # kind -> the planned path (view)
        self.home_m: tuple[float, float] | None = None  # HOME_POSITION, else the launch point
        # The latest FENCE_STATUS: breach_status, breach_count, breach_type (None: none heard).
        self.fence_status: dict[str, int] | None = None
        # The vehicle's limits, read before arming (mavlink_bridge.flight.limits).
        self.limits = LimitsReader()
        self.limits_check = limits_check
        self.created_at = now
        self._state = FlightState.PREPARING
        self._phase = "idle"  # preparing: idle, connect, mode, arm, takeoff, climb, q0
        self._phase_since = now
        self._reason: str | None = None
        self.failure: dict[str, Any] | None = None
        # The vehicle, as learnt from its messages.
        self.target_system: int | None = None
        self.target_component = 1
        self.autopilot: str | None = None  # "ardupilot" | "px4"
        self.custom_mode: int | None = None
        self.armed = False
        self.last_heartbeat: float | None = None
        self.home_amsl_m: float | None = None
        self.position: dict[str, float] | None = None  # lat_deg, lon_deg, alt_m, relative_alt_m
        self.position_m: tuple[float, float, float] | None = None  # east, north, up
        self.velocity_mps: tuple[float, float] = (0.0, 0.0)  # east, north (GLOBAL_POSITION_INT)
        # The vehicle's clock (GLOBAL_POSITION_INT time_boot_ms, wall s) and its offset to ours.
        self._boot_seen_s: float | None = None
        self._clock_offset_s: float | None = None
        self.reasons: list[str] = []
        self.system_status: int | None = None  # HEARTBEAT system_status (MAV_STATE)
        # POSITION_TARGET_GLOBAL_INT on this link: "unknown" (not asked yet),
        # "requested", "streaming" (one came), "unavailable" (then targets
        # are confirmed by the vehicle's motion towards them; echo_reason why).
        self.echo_state = "unknown"
        self.echo_reason: str | None = None
        self._sent_target_m: tuple[float, float] | None = None
        self._commanded: tuple[tuple[float, float], float] | None = None  # target, speed
        self._sent_distance_m: float | None = None
        self._first_target_at: float | None = None  # on this link (for the echo probe)
        self._telemetry_on_heartbeat = False  # a restored flight asks its new link again
        # Control.
        self._mode_attempts = 0  # SET_MODE sent again after the mode changed before arming
        self._control_armed = (
            False  # armed by (or for) this flight: from now a mode change overrides
        )
        self._control_modes: frozenset[str] = frozenset()
        self._mode_confirmed = False
        self._pending: dict[int, Command] = {}
        self._arm_started: float | None = None
        self._next_arm: float | None = None
        self._accepted = False
        self._resume_state: FlightState | None = None
        self._hold_pending = False
        # Slots.
        self.t1: float | None = None
        self.decisions: dict[int, tuple[float, float]] = {}
        self.targets: dict[int, Target] = {}
        self._touched: set[int] = set()  # slots changed since changes() (Target.track)
        self._slot = 0  # last slot whose target was sent
        self._current: Target | None = None  # the target being flown (slot >= 1)
        self._q0_sent_at: float | None = None
        self._q0_reached = False
        self._echo_deadline: float | None = None
        self._echo_resent = False
        self._finish_deadline: float | None = None
        self._events: list[dict[str, Any]] = []
        self._history: list[dict[str, Any]] = []

    # ------------------------------------------------------------------------
    # properties
    # ------------------------------------------------------------------------
    @property
    def state(self) -> FlightState:
        """The current :class:`FlightState`."""
        return self._state

    @property
    def slot(self) -> int:
        """The last slot whose target was sent (0 before slot 1)."""
        return self._slot

    @property
    def reason(self) -> str | None:
        """Why the flight is stalled / failed / overridden / aborted (None otherwise)."""
        return self._reason

    def motion(self) -> dict[str, Any]:
        """Issue 25: where the vehicle is ([east, north] m, None before its first position),
        the target it was last sent and at what speed (trajectory guidance: the slot's
        target at ``max_speed_mps``), for a fleet's separation by telemetry."""
        here = None if self.position_m is None else (self.position_m[0], self.position_m[1])
        target, speed = self._commanded or (None, None)
        if getattr(self, "_streaming", False) and self._current is not None:
            target, speed = self._current.target_m, self.settings.max_speed_mps
        return {"position_m": here, "target_m": target, "speed_mps": speed}

    @property
    def accepted(self) -> bool:
        """True once the vehicle took control: GUIDED, armed, take-off acknowledged."""
        return self._accepted

    @property
    def px4(self) -> bool:
        """The vehicle is a PX4 (HEARTBEAT autopilot 12)."""
        return self.autopilot == "px4"

    # ------------------------------------------------------------------------
    # geometry and messages
    # ------------------------------------------------------------------------
    def _geodetic_e7(self, east_m: float, north_m: float) -> tuple[int, int]:
        return geodetic_e7(self.origin, east_m, north_m)

    def _home_amsl(self) -> float:
        if self.home_amsl_m is not None:
            return self.home_amsl_m
        if self.position is not None:
            return self.position["alt_m"] - self.position["relative_alt_m"]
        return self.origin.alt_m

    def _distance_to(self, target_m: tuple[float, float]) -> float | None:
        if self.position_m is None:
            return None
        e, n, u = self.position_m
        return math.dist((e, n, u), (target_m[0], target_m[1], self.settings.altitude_m))

    def _command(self, cmd: Command) -> list[Message]:
        self._pending[cmd.command] = cmd
        return [self._command_message(cmd)]

    def _command_message(self, cmd: Command) -> Message:
        return cmd.message(self.target_system or 1, self.target_component)

    def _set_mode(self, mode: str, purpose: str, now: float) -> list[Message]:
        """Command a mode (a name of :data:`COPTER_MODES`, or hold/rtl/land for PX4)."""
        self._control_modes = frozenset({self._mode_key(mode)})
        self._mode_confirmed = False
        return self._command(
            new_command(
                MAV_CMD_DO_SET_MODE, mode_params(mode, self.px4), f"SET_MODE {mode}", purpose, now
            )
        )

    def _mode_key(self, mode: str) -> str:
        return mode_key(mode, self.px4)

    def _vehicle_mode(self) -> str | None:
        if self.custom_mode is None:
            return None
        return mode_name(self.autopilot or "ardupilot", self.custom_mode)

    def _speed_and_target(
        self, target_m: tuple[float, float], speed_mps: float, now: float
    ) -> tuple[list[Message], int, int]:
        """The guided-control encoding of one target (speed first, then the position)."""
        lat_e7, lon_e7 = self._geodetic_e7(*target_m)
        alt = self.settings.altitude_m
        self._commanded = (target_m, speed_mps)  # issue 25: the fleet's lag prediction
        if self.px4:
            z = self._home_amsl() + alt
            out = self._command(reposition(speed_mps, lat_e7, lon_e7, z, now))
            return out, lat_e7, lon_e7
        out = self._command(change_speed(speed_mps, now))
        out.append(
            position_target(self.target_system or 1, self.target_component, lat_e7, lon_e7, alt)
        )
        self._echo_deadline = now + self.settings.echo_timeout_s
        # Where the vehicle was from it: the motion check's start (no echoes).
        self._sent_target_m, self._sent_distance_m = target_m, self._distance_to(target_m)
        if self._first_target_at is None:
            self._first_target_at = now
        return out, lat_e7, lon_e7

    def _target_confirmation(self) -> dict[str, Any]:
        """How sent targets are confirmed: ``by`` echo / motion / ack (PX4), and why."""
        by: str | None
        if self.autopilot is None:
            by = None
        elif self.px4:
            by = "ack"
        else:
            by = "motion" if self.echo_state == "unavailable" else "echo"
        return {"by": by, "echo": self.echo_state, "reason": self.echo_reason}

    def _hold_mode(self) -> str:
        return "HOLD" if self.px4 else "LOITER"

    def _action_mode(self, action: str) -> str:
        return {"hold": self._hold_mode(), "rtl": "RTL", "land": "LAND"}[action]

    def _event(self, kind: str, now: float, **fields: Any) -> None:
        event = {"type": kind, "time": iso(now), **fields}
        self._events.append(event)
        if kind != "position":
            self._history = [*self._history[-(HISTORY - 1) :], event]

    def drain_events(self) -> list[dict[str, Any]]:
        """Telemetry events since the last call; each has a ``type``.

        ``position`` (every GLOBAL_POSITION_INT), ``flight`` (a state change),
        ``target`` (a target sent), ``reached`` (a target reached), ``status``
        (a STATUSTEXT or a note from the controller).
        """
        events, self._events = self._events, []
        return events

    # ------------------------------------------------------------------------
    # outputs
    # ------------------------------------------------------------------------
    def _track(self, target: Target) -> None:
        """Keep ``target`` as its slot's record; its changes are noted for :meth:`changes`."""
        self.targets[target.slot] = target
        target.track(self._touched)

    def changes(self, extra: Iterable[int] = ()) -> FlightChanges:
        """The view and snapshot without their slot collections, and the rows of the slots
        changed since the last call (with those of ``extra``, slots the caller wants too).

        The cost does not grow with the flight: a store writes this on every event.
        """
        slots = self.take_changed() | set(extra)
        targets = {n: self.targets[n] for n in sorted(slots) if n in self.targets}
        return FlightChanges(
            view=self.view(rows=False),
            snapshot=self.snapshot(rows=False),
            targets={n: t.row() for n, t in targets.items()},
            records={n: t.snapshot() for n, t in targets.items()},
            decisions={n: list(self.decisions[n]) for n in sorted(slots) if n in self.decisions},
        )

    def take_changed(self) -> set[int]:
        """The slots whose target or decision changed since the last call (then forgotten)."""
        changed = set(self._touched)
        self._touched.clear()  # cleared in place: the targets hold this set
        return changed

    def view(self, *, rows: bool = True) -> dict[str, Any]:
        """The ``GET .../flight`` body minus what only the service knows.

        ``rows=False``: ``targets`` is None (:meth:`changes`).
        """
        position = None
        if self.position is not None:
            position = {k: self.position[k] for k in ("lat_deg", "lon_deg", "alt_m")}
        return {
            "state": str(self._state),
            "slot": self._slot,
            "position_m": (
                None
                if self.position_m is None
                else [round(self.position_m[0], 3), round(self.position_m[1], 3)]
            ),
            "position": position,
            "targets": [self.targets[n].row() for n in sorted(self.targets)] if rows else None,
            "events": list(self._history),
            "reason": self._reason,
            "target_confirmation": self._target_confirmation(),
            **self._transit_view(),
            "vehicle_limits": self.limits.view(),
        }

    def _transit_view(self) -> dict[str, Any]:
        """``transits`` in the view, only for a flight with a transit planner."""
        if self.transit_planner is None:
            return {}
        transits = dict(self._transits)
        if self._transit is not None:
            transits[self._transit.kind] = self._transit.view()
        return {"transits": transits}

    def snapshot(self, *, rows: bool = True) -> dict[str, Any]:
        """Everything needed to resume this flight in another process (JSON-able).

        ``rows=False``: ``decisions`` and ``targets`` are None (:meth:`changes`).
        """
        s = self.settings
        return {
            "version": SNAPSHOT_VERSION,
            "settings": {f.name: getattr(s, f.name) for f in fields(s)},
            "origin": [self.origin.lat_deg, self.origin.lon_deg, self.origin.alt_m],
            "start_enu_m": list(self.start_enu_m),
            "created_at": self.created_at,
            "state": str(self._state),
            "phase": self._phase,
            "reason": self._reason,
            "failure": self.failure,
            "target_system": self.target_system,
            "target_component": self.target_component,
            "autopilot": self.autopilot,
            "home_amsl_m": self.home_amsl_m,
            "control_modes": sorted(self._control_modes),
            "accepted": self._accepted,
            "resume_state": None if self._resume_state is None else str(self._resume_state),
            "t1": self.t1,
            "slot": self._slot,
            "decisions": ({str(k): list(v) for k, v in self.decisions.items()} if rows else None),
            "targets": [t.snapshot() for t in self.targets.values()] if rows else None,
            "history": list(self._history),
            "reasons": list(self.reasons),
            "vehicle_limits": self.limits.view(),
            **self._transit_snapshot(),
        }

    def _transit_snapshot(self) -> dict[str, Any]:
        if self.transit_planner is None:
            return {}
        return {
            "transit": None if self._transit is None else self._transit.snapshot(),
            "transits": dict(self._transits),
            "home_m": None if self.home_m is None else list(self.home_m),
        }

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
        """Rebuild a controller from :meth:`snapshot` (the vehicle held its target meanwhile).

        Nothing is sent on restore: the vehicle keeps flying (or holding) the
        last target; the next decided slot is flown as usual.  The vehicle
        must still be in the control mode when its first HEARTBEAT arrives,
        or the flight is ``overridden``.
        """
        try:
            if snapshot.get("version") != SNAPSHOT_VERSION:
                raise BridgeInputError("snapshot.version", f"expected {SNAPSHOT_VERSION}")
            settings = FlightSettings(**snapshot["settings"])
            origin = Origin(*snapshot["origin"])
            flight = cls(
                settings,
                origin,
                tuple(snapshot["start_enu_m"]),
                snapshot["created_at"],
                target_check=target_check,
                transit_planner=transit_planner,
                limits_check=limits_check,
            )
            flight._state = FlightState(snapshot["state"])
            flight._phase = snapshot["phase"]
            flight._phase_since = now
            flight._reason = snapshot["reason"]
            flight.failure = snapshot["failure"]
            flight.target_system = snapshot["target_system"]
            flight.target_component = snapshot["target_component"]
            flight.autopilot = snapshot["autopilot"]
            flight.home_amsl_m = snapshot["home_amsl_m"]
            flight._control_modes = frozenset(snapshot["control_modes"])
            flight._mode_confirmed = True
            flight._accepted = snapshot["accepted"]
            resume = snapshot["resume_state"]
            flight._resume_state = None if resume is None else FlightState(resume)
            flight.t1 = snapshot["t1"]
            flight._slot = snapshot["slot"]
            flight.decisions = {int(k): (v[0], v[1]) for k, v in snapshot["decisions"].items()}
            for row in snapshot["targets"]:
                flight._track(Target.from_snapshot(row))
            flight._current = flight.targets.get(flight._slot)
            flight._history = list(snapshot["history"])
            flight.reasons = list(snapshot["reasons"])
            if snapshot.get("transit") is not None:
                flight._transit = Transit.from_snapshot(snapshot["transit"])
            flight._transits = dict(snapshot.get("transits") or {})
            home = snapshot.get("home_m")
            flight.home_m = None if home is None else (float(home[0]), float(home[1]))
            flight.limits.restore(snapshot.get("vehicle_limits"))  # absent before issue 21
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise BridgeInputError("snapshot", f"not a FlightController snapshot: {exc!r}") from exc
        # The link is judged afresh: one link timeout from now.
        flight.last_heartbeat = now if flight.target_system is not None else None
        # A new link: the streams the flight reads are asked for on it again.
        flight._telemetry_on_heartbeat = True
        flight._control_armed = flight._accepted
        if flight._state is FlightState.PREPARING and flight._phase not in ("idle", "connect"):
            # Re-run the preparation from the top: every step is idempotent.
            flight._phase = "connect"
            flight._mode_confirmed = False
            flight.last_heartbeat = None
        flight._event("status", now, text="flight resumed from a snapshot")
        return flight
