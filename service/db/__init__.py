"""Persistence: SQLAlchemy 2 models and the repository the API uses."""

from service.db.flights import (
    ClaimRecord,
    FlightRecord,
    FlightStatus,
    FlightStore,
    NewFlight,
    SessionFlyingError,
    VehicleClaimedError,
    WholeSaveNeeded,
)
from service.db.repository import (
    DecisionRecord,
    PlanRecord,
    Repository,
    SessionRecord,
    SlotTakenError,
    UploadRecord,
    make_engine,
)

__all__ = [
    "ClaimRecord",
    "DecisionRecord",
    "FlightRecord",
    "FlightStatus",
    "FlightStore",
    "NewFlight",
    "PlanRecord",
    "Repository",
    "SessionFlyingError",
    "SessionRecord",
    "SlotTakenError",
    "UploadRecord",
    "VehicleClaimedError",
    "WholeSaveNeeded",
    "make_engine",
]
