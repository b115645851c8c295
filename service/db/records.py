"""The plain frozen records the repository returns (nothing ORM-bound leaves it)."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Any

from service.db.base import aware
from service.db.models import PlanRow, UploadRow


@dataclass(frozen=True)
class PlanRecord:
    """A stored plan."""

    id: str
    created_at: datetime
    method: str
    request: dict[str, Any]
    result: dict[str, Any]


@dataclass(frozen=True)
class SessionRecord:
    """A stored online session (``last_slot``: the last decided slot, 0 before any).

    ``config`` may be shared with other readers (see :mod:`service.db.cache`): read-only.
    """

    pk: int
    id: str
    created_at: datetime
    config: dict[str, Any]
    slots: int
    status: str
    last_slot: int


@dataclass(frozen=True)
class DecisionRecord:
    """One decided slot; ``total_rate_bps_hz`` is cumulative up to this slot."""

    slot: int
    body_sha256: str
    breaking_point_m: list[float]
    power_w: list[float]
    rates_bps_hz: list[float]
    slot_rate_bps_hz: float
    total_rate_bps_hz: float
    end_miss_m: float
    #: Issue 21 (sessions with kinematics): {"velocity_mps", "trajectory"}; None without.
    kinematics: dict[str, Any] | None = None
    #: Issue 25 (fleet sessions): {"uavs": [{"name", "breaking_point_m", "power_w",
    #: "rates_bps_hz", "propulsion_power_w"}], "association": [G names], "min_separation_m"};
    #: stored in the ``kinematics`` JSON column under the key ``"fleet"`` (fleet sessions have
    #: no kinematics), so no revision is needed.  The top-level fields hold the first UAV's
    #: breaking point, each group's power from its server and the fleet's rates.
    fleet: dict[str, Any] | None = None

    def stored_kinematics(self) -> dict[str, Any] | None:
        """The ``kinematics`` column's value."""
        return {"fleet": self.fleet} if self.fleet is not None else self.kinematics

    def row_values(self, session_pk: int, decided_at: Any) -> dict[str, Any]:
        """The ``session_slots`` row's columns but the body (``body``, or ``body_json``
        where the body is JSON text already), as every writer of a decision stores them."""
        return {
            "session_pk": session_pk,
            "slot": self.slot,
            "body_sha256": self.body_sha256,
            "breaking_point_m": self.breaking_point_m,
            "power_w": self.power_w,
            "rates_bps_hz": self.rates_bps_hz,
            "slot_rate_bps_hz": self.slot_rate_bps_hz,
            "total_rate_bps_hz": self.total_rate_bps_hz,
            "end_miss_m": self.end_miss_m,
            "kinematics": self.stored_kinematics(),
            "decided_at": decided_at,
        }


@dataclass(frozen=True)
class UploadRecord:
    """One mission upload attempt."""

    id: str
    created_at: datetime
    vehicle: str
    plan_id: str
    outcome: str
    origin: dict[str, Any]
    report: dict[str, Any]


def decision_record(row: Any) -> DecisionRecord:
    """A decision from a ``session_slots`` row (ORM object or selected columns)."""
    return DecisionRecord(
        slot=row.slot,
        body_sha256=row.body_sha256,
        breaking_point_m=list(row.breaking_point_m),
        power_w=list(row.power_w),
        rates_bps_hz=list(row.rates_bps_hz),
        slot_rate_bps_hz=row.slot_rate_bps_hz,
        total_rate_bps_hz=row.total_rate_bps_hz,
        end_miss_m=row.end_miss_m,
        kinematics=None if _fleet(row.kinematics) else row.kinematics,
        fleet=row.kinematics["fleet"] if _fleet(row.kinematics) else None,
    )


def _fleet(column: Any) -> bool:
    return isinstance(column, dict) and "fleet" in column


def plan_record(row: PlanRow) -> PlanRecord:
    """A plan from its row."""
    return PlanRecord(
        row.id, aware(row.created_at), row.method, dict(row.request), dict(row.result)
    )


def upload_record(row: UploadRow) -> UploadRecord:
    """An upload attempt from its row."""
    return UploadRecord(
        row.id,
        aware(row.created_at),
        row.vehicle,
        row.plan_id,
        row.outcome,
        dict(row.origin),
        dict(row.report),
    )
