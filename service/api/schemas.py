"""Pydantic models of the HTTP contract (they are what ``/docs`` and ``/openapi.json`` show).

Request models check types and shapes strictly (no string-to-number coercion,
finite numbers only) and refuse unknown keys (``extra="forbid"``, which the
OpenAPI document shows as ``additionalProperties: false``); the planner then
checks the semantics (track lengths, reachability, ...) and names the field the
same way.  Field names and units are those of the planner's request/result schema.

A request model derives from :class:`StrictIn`: a new field is declared on the
model (and, for the planner's requests, in the planner's key set next to the
parser that reads it, see :mod:`planner.strict`); nothing else is needed.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializerFunctionWrapHandler,
    model_serializer,
    model_validator,
)
from pydantic_core import PydanticCustomError

from planner.strict import unknown_key_message

Point = Annotated[list[float], Field(min_length=2, max_length=2, description="[east_m, north_m]")]
PositiveFloat = Annotated[float, Field(gt=0)]
NonNegativeFloat = Annotated[float, Field(ge=0)]


#: Error type of an unknown key; ``ctx["key"]`` is the key (``service.api.errors`` appends
#: it to the location, so ``field`` is the key's own path).
UNKNOWN_FIELD = "unknown_field"


class StrictIn(BaseModel):
    """Strict input: numbers are numbers, finite; an unknown key is a 422 naming it.

    The check runs before the fields are validated, so the answer names the key
    and the nearest known one (``solvr: unknown field; did you mean solver?``).
    """

    model_config = ConfigDict(strict=True, allow_inf_nan=False, extra="forbid")

    @classmethod
    def allowed_keys(cls) -> frozenset[str]:
        """The keys this model accepts (field names and their aliases), built once per class
        (issue 24: a slot update checks about twenty objects)."""
        keys = cls.__dict__.get("_allowed_keys_cache")
        if keys is None:
            names = set(cls.model_fields)
            names.update(f.alias for f in cls.model_fields.values() if f.alias)
            keys = frozenset(names)
            type.__setattr__(cls, "_allowed_keys_cache", keys)
        assert isinstance(keys, frozenset)
        return keys

    @model_validator(mode="before")
    @classmethod
    def _refuse_unknown_keys(cls, data: Any) -> Any:
        if isinstance(data, dict):
            allowed = cls.allowed_keys()
            for key in data:
                if key not in allowed:
                    raise PydanticCustomError(
                        UNKNOWN_FIELD,
                        "{message}",
                        {"key": str(key), "message": unknown_key_message(str(key), allowed)},
                    )
        return data


class _Out(BaseModel):
    model_config = ConfigDict(extra="allow")


class Propulsion(StrictIn):
    """Rotary-wing parameters of Zeng, Xu, Zhang (TWC 2019), SI units; defaults: their Table I."""

    weight_n: PositiveFloat = 20.0
    air_density_kg_m3: PositiveFloat = 1.225
    rotor_radius_m: PositiveFloat = 0.4
    rotor_disc_area_m2: PositiveFloat = 0.503
    blade_angular_velocity_rad_s: PositiveFloat = 300.0
    tip_speed_mps: PositiveFloat = 120.0
    rotor_solidity: PositiveFloat = 0.05
    fuselage_drag_ratio: PositiveFloat = 0.6
    induced_power_correction: NonNegativeFloat = 0.1
    profile_drag_coefficient: PositiveFloat = 0.012


#: Issue 12: ``uav.altitude_m`` is a number, or a range ``{"min": m, "max": m}`` (then also
#: ``max_climb_mps``, ``start_altitude_m``, ``end_altitude_m``); the planner checks both forms
#: and names the field (a pydantic union would name its branches in the error path).
AltitudeIn = Annotated[
    Any,
    Field(
        description='H in metres, or {"min": m, "max": m} for a chosen altitude per point',
        json_schema_extra={
            "anyOf": [
                {"type": "number", "exclusiveMinimum": 0},
                {
                    "type": "object",
                    "description": '{"min": m, "max": m}',
                    "properties": {
                        "min": {"type": "number", "exclusiveMinimum": 0},
                        "max": {"type": "number", "exclusiveMinimum": 0},
                    },
                    "required": ["min", "max"],
                    "additionalProperties": False,
                },
            ]
        },
    ),
]
#: Issue 12: with an altitude range only; the planner checks them (numbers, finite, > 0).
AltitudeOption = Annotated[Any, Field(default=None, description="with an altitude range only")]


class Uav(StrictIn):
    start_m: Point
    end_m: Point
    altitude_m: AltitudeIn
    max_speed_mps: PositiveFloat
    max_power_w: PositiveFloat
    propulsion: Propulsion | None = Field(default=None, description="rotary-wing parameters")
    energy_budget_j: PositiveFloat | None = Field(
        default=None, description="most propulsion energy the plan may use (global, asm)"
    )
    max_climb_mps: AltitudeOption = None
    start_altitude_m: AltitudeOption = None
    end_altitude_m: AltitudeOption = None
    # Issue 21: kinematics (the planner checks them and names the field).
    max_accel_mps2: PositiveFloat | None = Field(default=None, description="A, m/s^2")
    max_jerk_mps3: PositiveFloat | None = Field(default=None, description="J, m/s^3 (with A)")
    start_velocity_mps: Point | None = Field(default=None, description="[e, n], default [0, 0]")
    end_velocity_mps: Point | None = Field(
        default=None, description="[e, n], default [0, 0]; null: free"
    )


class FleetUavIn(Uav):
    """Issue 25: one UAV of a fleet (``uavs``): a name and every field of ``uav``."""

    name: Annotated[str, Field(min_length=1, max_length=64, description="unique in the fleet")]


#: Issue 25: ``fleet.association`` is ``"auto"`` or ``{GROUP: UAV_NAME}``; the planner checks
#: the names and names the field (``fleet.association.<group>``).
AssociationIn = Annotated[
    Any,
    Field(
        default="auto",
        description='"auto" (the planner chooses) or {GROUP: UAV_NAME, ...}, every group once',
        json_schema_extra={
            "anyOf": [
                {"const": "auto"},
                {"description": "{GROUP: UAV_NAME}", "additionalProperties": {"type": "string"}},
            ]
        },
    ),
]


class FleetIn(StrictIn):
    """Issue 25: how a fleet shares the band, keeps apart and shares the groups out."""

    bands: Literal["orthogonal", "shared"] = "orthogonal"
    min_separation_m: PositiveFloat = Field(
        default=10.0, description="least distance of any two UAVs at any time, m"
    )
    association: AssociationIn = "auto"
    reassociate: bool = Field(default=False, description="the association may change per slot")


class Horizon(StrictIn):
    duration_s: PositiveFloat
    slots: Annotated[int, Field(ge=1)]


class Los(StrictIn):
    """Al-Hourani et al. (2014) parameters: P_LoS = 1 / (1 + a exp(-b (theta_deg - a)))."""

    a: PositiveFloat
    b: PositiveFloat
    eta_los_db: NonNegativeFloat
    eta_nlos_db: NonNegativeFloat


class Channel(StrictIn):
    ref_gain_db: float
    noise_power_dbw: float
    model: Literal["free_space", "probabilistic_los"] = Field(
        default="free_space", description="free_space (the paper's) or probabilistic_los"
    )
    environment: Literal["suburban", "urban", "dense_urban", "highrise"] | None = Field(
        default=None, description="probabilistic_los: (a, b, eta_LoS, eta_NLoS) by name"
    )
    los: Los | None = Field(default=None, description="probabilistic_los: the four numbers")


class PlanUser(StrictIn):
    name: Annotated[str, Field(min_length=1)] | None = None
    position_m: Point | None = Field(default=None, description="fixed position (one of the two)")
    track_m: list[Point | None] | None = Field(
        default=None, description="one position per slot; null: the user is absent in that slot"
    )


class PlanGroup(StrictIn):
    name: Annotated[str, Field(min_length=1)]
    min_rate_bps_hz: NonNegativeFloat
    users: Annotated[list[PlanUser], Field(min_length=1)]


class Solver(StrictIn):
    method: Literal["global", "asm", "paper"] = "global"
    max_iterations: Annotated[int, Field(ge=1)] | None = None
    rate_model: Literal["breaking_points", "path"] = Field(
        default="breaking_points",
        description="what global and asm maximise: the breaking-point rates or the path averages",
    )


class NoFlyZone(StrictIn):
    """A zone to stay out of: ``polygon_m`` (simple polygon) or ``center_m`` + ``radius_m``."""

    name: Annotated[str, Field(min_length=1)] | None = None
    polygon_m: list[Point] | None = Field(default=None, description="vertices, metres")
    center_m: Point | None = None
    radius_m: PositiveFloat | None = None


class AirspaceIn(StrictIn):
    """The allowed airspace: stay inside ``boundary_m``, out of every ``no_fly`` zone, and at
    least ``margin_m`` from both (README, section Airspace)."""

    boundary_m: list[Point] | None = Field(default=None, description="simple polygon, metres")
    no_fly: list[NoFlyZone] | None = None
    margin_m: NonNegativeFloat = 0.0


class PlanRequest(StrictIn):
    """The planner's request schema (``skycast plan`` input): ``uav``, or ``uavs`` (issue 25:
    a fleet, with ``fleet``); the planner refuses both or neither, naming the field."""

    uav: Uav | None = None
    uavs: list[FleetUavIn] | None = Field(default=None, description="a fleet (issue 25)")
    fleet: FleetIn | None = None
    horizon: Horizon
    channel: Channel
    groups: Annotated[list[PlanGroup], Field(min_length=1)]
    solver: Solver | None = None
    airspace: AirspaceIn | None = None


class Iteration(_Out):
    iteration: int
    total_rate_bps_hz: float


class PlanOut(_Out):
    """A stored plan: its id, then the planner's result fields."""

    id: str
    created_at: datetime
    status: str
    method: str
    # A fleet plan (issue 25) has no top-level path, power or altitude: its ``uavs`` do.
    breaking_points_m: list[list[float]] | None = None
    power_w: list[list[float]] | None = None
    rates_bps_hz: list[list[float]]
    total_rate_bps_hz: float
    upper_bound_bps_hz: float | None = None
    optimality_gap: float | None = None
    slot_duration_s: float
    altitude_m: float | None = None
    groups: list[str]
    iterations: list[Iteration]
    solve_time_s: float
    notes: list[str] = []
    airspace_clearance_m: float | None = Field(
        default=None, description="smallest distance of the path to a zone or the boundary"
    )
    airspace: dict[str, Any] | None = Field(default=None, description="the request's, normalised")
    propulsion_energy_j: float | None = None
    propulsion_power_w: list[float] | None = None
    # ``altitudes_m`` (N+1 values) passes through (extra keys) when the altitude is a range.
    # Issue 25, a fleet plan: per UAV its path, powers and rates; who serves whom.
    uavs: list[dict[str, Any]] | None = Field(
        default=None, description="fleet: name, breaking_points_m, power_w, rates_bps_hz, ..."
    )
    association: list[list[str]] | None = Field(
        default=None, description="fleet: N x G, the serving UAV's name"
    )
    min_separation_m: float | None = Field(
        default=None, description="fleet: least distance of any two UAVs over the horizon"
    )
    fleet: dict[str, Any] | None = Field(default=None, description="fleet: the options")

    # Unannotated on purpose: a return annotation would replace the model's response schema.
    @model_serializer(mode="wrap")
    def _one_shape(self, handler: SerializerFunctionWrapHandler):  # type: ignore[no-untyped-def]
        """A plan has one shape: a single UAV's keys or a fleet's, never the other's nulls."""
        data = handler(self)
        for key in (*_FLEET_ONLY, *_SINGLE_ONLY):
            if key in data and data[key] is None:
                del data[key]
        return data


#: Issue 25: the PlanOut keys of one shape only (dropped from the other when null).
_FLEET_ONLY = ("uavs", "association", "min_separation_m", "fleet")
_SINGLE_ONLY = ("breaking_points_m", "power_w", "altitude_m")


class PlanSummary(_Out):
    id: str
    created_at: datetime
    method: str
    status: str
    slots: int
    groups: list[str]
    total_rate_bps_hz: float
    solve_time_s: float
    uavs: list[str] | None = Field(default=None, description="a fleet plan's UAV names")

    @model_serializer(mode="wrap")
    def _one_shape(self, handler: SerializerFunctionWrapHandler):  # type: ignore[no-untyped-def]
        """A single UAV's summary has no ``uavs`` key (as before issue 25)."""
        data = handler(self)
        if data.get("uavs") is None:
            data.pop("uavs", None)
        return data


class PlanPage(_Out):
    """A page of plans, newest first."""

    items: list[PlanSummary]
    total: int
    limit: int
    offset: int
    next_offset: int | None


class SessionGroup(StrictIn):
    name: Annotated[str, Field(min_length=1)]
    min_rate_bps_hz: NonNegativeFloat
    users: list[PlanUser] | None = Field(
        default=None, description="accepted, not used for decisions"
    )


class RosterEntry(StrictIn):
    """Which group a reporting user belongs to (issue 23)."""

    user: Annotated[str, Field(min_length=1, max_length=128)]
    group: Annotated[str, Field(min_length=1)]


class SessionRequest(StrictIn):
    """An online session: the platform, the groups' minimum rates and the policy.

    Issue 23: ``clock: "wall"`` makes the session decide each slot at its deadline from the
    users' reported positions (docs/feeds.md); the other clock fields go with it only.
    Issue 25: ``uavs`` (named UAVs) and ``fleet`` in place of ``uav`` make a fleet session.
    """

    uav: Uav | None = Field(default=None, description="one UAV (or uavs, a fleet)")
    uavs: Annotated[list[FleetUavIn], Field(min_length=1)] | None = Field(
        default=None, description="issue 25: a fleet of named UAVs (instead of uav)"
    )
    fleet: FleetIn | None = Field(default=None, description="issue 25: with uavs only")
    horizon: Horizon
    channel: Channel
    groups: Annotated[list[SessionGroup], Field(min_length=1)]
    policy: Literal["greedy", "receding"] = "greedy"
    reachability: bool = True
    airspace: AirspaceIn | None = None
    clock: Literal["client", "wall"] = Field(
        default="client", description="client: slots posted by a client; wall: decided at deadlines"
    )
    start_at: str | None = Field(default=None, description="wall: t0, ISO-8601 UTC")
    lead_s: NonNegativeFloat | None = Field(
        default=None, description="wall: t0 = creation + lead_s (default one slot)"
    )
    clock_speedup: Annotated[float, Field(gt=0, le=1000)] | None = Field(
        default=None, description="wall: divides the slot duration (tests, demos)"
    )
    roster: list[RosterEntry] | None = Field(default=None, description="wall: user to group")
    unknown_users: Annotated[str, Field(min_length=1)] | None = Field(
        default=None, description='wall: "ignore" (default) or the group unlisted users join'
    )
    max_age_s: PositiveFloat | None = Field(
        default=None, description="wall: oldest fix that counts, wall seconds (default 2 tau)"
    )
    max_accuracy_m: PositiveFloat | None = Field(
        default=None, description="wall: worst reported accuracy that counts (default 50)"
    )
    origin: OriginIn | None = Field(default=None, description="wall: the local frame's anchor")


class FleetPosition(_Out):
    name: str
    position_m: list[float]


class SessionCreated(_Out):
    id: str
    slot: int
    position_m: list[float]
    slots: int
    policy: str
    groups: list[str]
    status: str
    uavs: list[FleetPosition] | None = Field(
        default=None, description="a fleet: every UAV at its start (position_m: the first's)"
    )


class SlotUser(StrictIn):
    name: Annotated[str, Field(min_length=1)] | None = None
    position_m: Point


class SlotGroup(StrictIn):
    name: Annotated[str, Field(min_length=1)]
    users: list[SlotUser] = []


class SlotUpdate(StrictIn):
    """The users' positions at slot ``slot``; a group left out is empty in this slot."""

    slot: Annotated[int, Field(ge=1)]
    groups: list[SlotGroup] = []


class FleetSlotUav(_Out):
    name: str
    breaking_point_m: list[float]
    power_w: list[float]
    rates_bps_hz: list[float]


class SlotDecisionOut(_Out):
    """One slot's decision; ``total_rate_bps_hz`` is cumulative over the session."""

    slot: int
    breaking_point_m: list[float] | None = Field(default=None, description="absent for a fleet")
    power_w: list[float] | None = Field(default=None, description="absent for a fleet")
    rates_bps_hz: list[float]
    total_rate_bps_hz: float
    slot_rate_bps_hz: float
    end_miss_m: float
    uavs: list[FleetSlotUav] | None = Field(default=None, description="a fleet: every UAV")
    association: list[str] | None = Field(default=None, description="a fleet: UAV per group")
    min_separation_m: float | None = Field(
        default=None, description="a fleet: least distance of two UAVs along this slot's chords"
    )
    propulsion_power_w: float | None = None
    propulsion_energy_j: float | None = None
    airspace_clearance_m: float | None = Field(
        default=None, description="this slot's segment's smallest distance to a zone or boundary"
    )


class FleetSessionUav(_Out):
    name: str
    breaking_points_m: list[list[float]]
    power_w: list[list[float]]


class SessionOut(_Out):
    """A session's whole history, in the plan result's shape."""

    id: str
    status: str
    slot: int
    slots: int
    policy: str
    groups: list[str]
    breaking_points_m: list[list[float]]
    power_w: list[list[float]]
    rates_bps_hz: list[list[float]]
    total_rate_bps_hz: float
    slot_duration_s: float
    altitude_m: float
    created_at: datetime
    propulsion_power_w: list[float] = []
    propulsion_energy_j: float = 0.0
    airspace: dict[str, Any] | None = None
    airspace_clearance_m: float | None = Field(
        default=None, description="the flown path's smallest distance to a zone or boundary"
    )
    slot_clearance_m: list[float | None] = Field(default=[], description="per decided slot (m)")
    uavs: list[FleetSessionUav] | None = Field(default=None, description="a fleet: every UAV")
    association: list[list[str]] | None = Field(
        default=None, description="a fleet: the UAV serving each group, per decided slot"
    )
    slot_outcomes: list[dict[str, Any]] | None = Field(
        default=None,
        description="a wall session: each decided slot's outcome (slot, kind decided, degraded "
        "or skipped, reason, unmet_groups, waived_groups, detail)",
    )


class SessionSummary(_Out):
    """One active session in ``GET /v1/sessions``."""

    id: str
    created_at: datetime
    status: str
    slot: int
    slots: int
    policy: str
    groups: list[str]


class SessionPage(_Out):
    """A page of active sessions, newest first."""

    items: list[SessionSummary]
    total: int
    limit: int
    offset: int
    next_offset: int | None


class OriginIn(StrictIn):
    """The geodetic anchor of the local frame; ``alt_m`` (AMSL) is required, never 0 by default."""

    lat_deg: Annotated[float, Field(ge=-90, le=90)]
    lon_deg: Annotated[float, Field(ge=-180, le=180)]
    alt_m: Annotated[float, Field(ge=-1e5, le=1e5)]


class MissionUpload(StrictIn):
    """Which stored plan to fly, anchored where."""

    plan_id: Annotated[str, Field(min_length=1, max_length=64)]
    origin: OriginIn
    takeoff: bool = True
    finish: Literal["hover", "land", "rtl"] = "hover"
    include_home: bool = True
    fence: bool = Field(
        default=True,
        description="upload the plan's airspace as the vehicle's geofence first (when it has one)",
    )
    replace_active: bool = Field(
        default=False,
        description="replace the mission of a vehicle that is armed and flying one (else 409)",
    )
    allow_origin_offset: bool = Field(
        default=False,
        description="accept an origin farther than SKYCAST_MAX_ORIGIN_OFFSET_M from the "
        "vehicle's home (else 409)",
    )


class StartRequest(StrictIn):
    arm: bool = True


class FlightOrigin(OriginIn):
    """Geodetic anchor of the session's east-north frame."""

    alt_m: Annotated[float, Field(ge=-1e5, le=1e5)]


class FlightRequest(StrictIn):
    """Fly an online session live on a configured vehicle, slot by slot.

    A fleet (issue 25) gives ``vehicles`` (UAV name -> vehicle name, every UAV once,
    the vehicles distinct) instead of ``vehicle``.
    """

    vehicle: Annotated[str, Field(min_length=1, max_length=64)] | None = None
    vehicles: (
        dict[
            Annotated[str, Field(min_length=1, max_length=64)],
            Annotated[str, Field(min_length=1, max_length=64)],
        ]
        | None
    ) = Field(
        default=None,
        description="a fleet's flight: its vehicle per UAV name (every UAV exactly once, the "
        "vehicles distinct), instead of vehicle",
    )
    origin: FlightOrigin
    takeoff: bool = True
    finish: Literal["hover", "land", "rtl"] = "hover"
    acceptance_radius_m: Annotated[float, Field(gt=0, le=1000)] = 2.0
    on_stall: Literal["hold", "rtl", "land"] = "hold"
    stall_slots: Annotated[int, Field(ge=1, le=1000)] = 3
    speedup: Annotated[float, Field(gt=0, le=1000)] = 1.0
    fence: Literal["enable", "upload_only", "none"] | bool = Field(
        default="enable",
        description="with an airspace in the session: enable (upload the airspace as the "
        "vehicle's geofence, enable it and read it back before take-off; a read-back that "
        "does not show it enabled refuses the flight), upload_only (upload, read back, "
        "never enable or refuse), none (leave the vehicle's fence alone); true and false "
        "(the former boolean) mean enable and none",
    )
    guidance: Literal["trajectory", "position"] | None = Field(
        default=None,
        description="trajectory: stream the planned trajectory (position + velocity + "
        "acceleration setpoints, type_mask 3072); position: one position target per slot. "
        "Default: trajectory when the session or plan has kinematics (uav.max_accel_mps2), "
        "else position; trajectory without kinematics is 422",
    )
    setpoint_rate_hz: float = Field(
        default=10.0, ge=2, le=50, description="trajectory guidance: setpoints per vehicle second"
    )

    @property
    def fence_mode(self) -> str:
        """``fence`` as one of enable / upload_only / none (the booleans of 0.1.0 mapped)."""
        if isinstance(self.fence, bool):
            return "enable" if self.fence else "none"
        return self.fence


class AbortRequest(StrictIn):
    """The operator takes the vehicle back."""

    action: Literal["hold", "rtl", "land"] = "hold"


class GeoPosition(_Out):
    lat_deg: float
    lon_deg: float
    alt_m: float


class FlightTarget(_Out):
    """One slot's target: when it was sent, scheduled and reached (ISO 8601 UTC)."""

    slot: int
    target_m: list[float]
    sent_at: str | None = None
    reached_at: str | None = None
    scheduled_at: str | None = None
    late_s: float | None = None
    miss_m: float | None = None


class TargetConfirmation(_Out):
    """How the vehicle confirms the targets it is sent."""

    by: Literal["echo", "motion", "ack"] | None = Field(
        default=None,
        description="echo: POSITION_TARGET_GLOBAL_INT (ArduPilot); motion: the vehicle's "
        "motion towards the target, where echoes are unavailable; ack: the COMMAND_ACK "
        "(PX4); null before the vehicle is known",
    )
    echo: Literal["unknown", "requested", "streaming", "unavailable"] = "unknown"
    reason: str | None = Field(default=None, description="why echoes are unavailable")


class FenceOut(_Out):
    """The vehicle's geofence as read back before take-off (PARAM_REQUEST_READ)."""

    mode: Literal["enable", "upload_only"]
    enabled: bool = Field(description="the read-back shows a fence that acts on a breach")
    type: int | None = Field(default=None, description="FENCE_TYPE (null on PX4)")
    action: int | None = Field(default=None, description="FENCE_ACTION (PX4: GF_ACTION)")
    parameters: dict[str, float] = Field(default_factory=dict, description="as read")
    reason: str | None = Field(default=None, description="why it is not enabled")


class TransitOut(_Out):
    """A planned transit (the hop to q[0], the way home): its path and the leg flown."""

    kind: Literal["hop", "home"]
    path_m: list[list[float]]
    length_m: float
    leg: int
    legs: int


class VehicleLimitsOut(_Out):
    """The vehicle's limits as read before take-off (SI units; null: not answered)."""

    max_speed_mps: float | None = None
    max_accel_mps2: float | None = None
    max_jerk_mps3: float | None = None
    max_angle_deg: float | None = None
    parameters: dict[str, float] = Field(
        default_factory=dict,
        description="every parameter that answered, by name, as the vehicle sent it "
        "(WPNAV_SPEED in cm/s, WP_SPD in m/s, ...); empty when none answered",
    )


class FlightOut(_Out):
    """A live flight (``GET /v1/sessions/{id}/flight``)."""

    id: str
    session: str
    state: str
    vehicle: str
    slot: int
    position_m: list[float] | None = None
    position: GeoPosition | None = None
    targets: list[FlightTarget]
    events: list[dict[str, Any]]
    reason: str | None = None
    target_confirmation: TargetConfirmation | None = None
    fence: FenceOut | None = Field(
        default=None, description="the geofence read back; null without airspace or fence none"
    )
    transits: dict[str, TransitOut] | None = Field(
        default=None,
        description="planned transits (hop, home) of a flight with an airspace; null without",
    )
    vehicle_limits: VehicleLimitsOut | None = Field(
        default=None,
        description="the vehicle's limits read before take-off; null before the read "
        "ended (or for flights stored before issue 21)",
    )
    planned_rate_bps_hz: float | None = Field(
        default=None, description="sum of the flown slots' decided rates (issue 21)"
    )
    path_rate_bps_hz: float | None = Field(
        default=None, description="sum of their rates averaged along the planned path"
    )
    flown_rate_bps_hz: float | None = Field(
        default=None, description="sum of their rates averaged along the path flown"
    )
    tracking_error_m: dict[str, float] | None = Field(
        default=None, description="rms and max of flown minus planned position"
    )


class FleetFlightOut(_Out):
    """A fleet's live flight (issue 25): one of today's flights per UAV."""

    id: str
    session: str | None = None
    plan: str | None = None
    state: str = Field(description="the worst of the members' states, or holding")
    fleet: Literal[True] = True
    reason: str | None = None
    flights: dict[str, FlightOut] = Field(description="UAV name -> its vehicle's flight")
    coordinator: str | None = None
    released_slot: int | None = None
    min_segment_distance_m: float | None = None


class UploadOut(_Out):
    """The verified-upload report, as stored."""

    id: str
    created_at: datetime
    vehicle: str
    plan_id: str
    outcome: str
    items_sent: int
    verified: bool
    opaque_id: int
    elapsed_s: float
    fence_items_sent: int = Field(default=0, description="geofence items uploaded (0: none)")
    fence_verified: bool | None = Field(
        default=None, description="geofence read back and matched; null when none was uploaded"
    )


class VehicleOut(_Out):
    """Link status, heartbeat age and mission progress of a configured vehicle."""

    name: str
    connection: str
    connected: bool
    heartbeat_age_s: float | None = None
    link_error: str | None = None
    last_upload: dict[str, Any] | None = None
    controlled_by: str | None = Field(
        default=None, description="the session whose live flight controls the vehicle"
    )
    flight: dict[str, Any] | None = Field(
        default=None, description="that flight: id, session, state"
    )
    position_m: list[float] | None = Field(
        default=None,
        description="[east_m, north_m] of the position in the frame of the last upload's origin",
    )


class VehicleList(_Out):
    items: list[VehicleOut]


class ErrorOut(_Out):
    """Every error answer."""

    error: str
    detail: str


SessionRequest.model_rebuild()
