"""Service errors and the one place where every exception becomes an HTTP answer.

Error bodies share one shape::

    {"error": "<code>", "detail": "<one line, the field path first for 422>", ...}

``invalid_request`` adds ``field`` (dotted path such as
``groups[0].users[1].track_m``) and ``errors`` (all of them); ``infeasible``
adds ``infeasible`` (the planner's diagnosis: ``slots`` with ``slot``,
``groups``, ``required_power_w``, and ``max_common_min_rate_bps_hz``);
vehicle errors add ``kind`` (the bridge's exception class) and, when the
vehicle refused with STATUSTEXT reasons, ``reasons``.  No answer ever
carries a traceback: unexpected exceptions are logged and answered as a
structured 500.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping, Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DBAPIError
from starlette.exceptions import HTTPException as StarletteHTTPException

from mavlink_bridge.errors import BridgeError
from planner import AirspaceInfeasible, Infeasible, InvalidProblem, PlannerError, SolverFailed
from planner.errors import KinematicsInfeasible
from service.api.schemas import UNKNOWN_FIELD
from service.api.tasks import WorkerError

log = logging.getLogger("skycast.errors")


class ServiceError(Exception):
    """Base of the service's own errors: ``status``, ``code`` and a one-line ``detail``."""

    status = 500
    code = "internal_error"

    def __init__(self, detail: str, **extra: Any) -> None:
        super().__init__(detail)
        self.detail = detail
        self.extra = extra

    def body(self) -> dict[str, Any]:
        """The JSON error body."""
        return {"error": self.code, "detail": self.detail, **self.extra}


class NotFoundError(ServiceError):
    """404: no such plan, session or vehicle."""

    status, code = 404, "not_found"


class ConflictError(ServiceError):
    """409: slot order rules (skipped slot, different body for a decided slot)."""

    status, code = 409, "conflict"


class UnauthorizedError(ServiceError):
    """401: missing or wrong bearer token."""

    status, code = 401, "unauthorized"


class ForbiddenError(ServiceError):
    """403: the operation is refused in this server configuration."""

    status, code = 403, "forbidden"


class PayloadTooLargeError(ServiceError):
    """413: request body over ``SKYCAST_MAX_BODY_BYTES``."""

    status, code = 413, "payload_too_large"


class RequestInvalidError(ServiceError):
    """422: a field failed validation; ``field`` is its dotted path."""

    status, code = 422, "invalid_request"

    def __init__(self, field: str, message: str) -> None:
        super().__init__(
            f"{field}: {message}", field=field, errors=[{"field": field, "message": message}]
        )
        self.field = field


class InvalidJsonError(ServiceError):
    """422 ``invalid_json``: the body is not JSON; ``line`` and ``column`` (1-based) say where."""

    status, code = 422, "invalid_json"

    def __init__(self, reason: str, document: str | bytes, position: int) -> None:
        text = document.decode("utf-8", "replace") if isinstance(document, bytes) else document
        line = text.count("\n", 0, position) + 1
        column = position - text.rfind("\n", 0, position)
        super().__init__(
            f"body: not valid JSON: {reason} at line {line} column {column}",
            field="body",
            line=line,
            column=column,
        )

    @classmethod
    def from_decode_error(cls, exc: json.JSONDecodeError) -> InvalidJsonError:
        """From :class:`json.JSONDecodeError` (message, document, character offset)."""
        return cls(exc.msg, exc.doc, exc.pos)


class UnsupportedMediaTypeError(ServiceError):
    """415: a request body that is not declared ``Content-Type: application/json``."""

    status, code = 415, "unsupported_media_type"


class MisconfiguredError(ServiceError):
    """500 ``misconfigured``: the server's configuration, not the request, is wrong.

    Logged once per distinct message (an operator must fix it; repeating it on every
    request would bury it), never answered as 422, which would blame the client.
    """

    status, code = 500, "misconfigured"
    _logged: set[str] = set()  # noqa: RUF012 (class-wide on purpose: once per process)

    def __init__(self, detail: str, **extra: Any) -> None:
        super().__init__(detail, **extra)
        if detail not in MisconfiguredError._logged:
            MisconfiguredError._logged.add(detail)
            log.error("configuration error: %s", detail)


class SolveTimeoutError(ServiceError):
    """504: a plan or slot decision exceeded its time limit."""

    status, code = 504, "timeout"

    def __init__(self, pool: str, limit_s: float, *, queued: bool) -> None:
        what = "waiting for a free solver" if queued else "solving"
        super().__init__(
            f"the {pool} solve did not finish within the {limit_s:g} s limit ({what}); "
            f"the solve was stopped",
            limit_s=limit_s,
        )


class ServiceUnavailableError(ServiceError):
    """503: a solver process or the database is not available right now."""

    status, code = 503, "unavailable"


def is_bridge_kind(exc: BaseException, stem: str) -> bool:
    """True when ``exc`` is a bridge error of the family ``stem`` (``TransferTimeout``, ...).

    Matched by class name along the MRO, with or without the ``Error`` suffix,
    so the service does not break when the bridge renames a subclass.
    """
    return any(cls.__name__ in (stem, f"{stem}Error") for cls in type(exc).__mro__)


def field_path(loc: Sequence[int | str]) -> str:
    """``("body", "groups", 0, "users", 1, "track_m")`` -> ``groups[0].users[1].track_m``."""
    parts = list(loc)
    if parts and parts[0] in ("body", "query", "path", "header"):
        parts = parts[1:]
    out = ""
    for part in parts:
        if isinstance(part, int):
            out += f"[{part}]"
        elif not str(part).startswith("function-"):
            out += f".{part}" if out else str(part)
    return out or "body"


def validation_item(error: Mapping[str, Any]) -> dict[str, str]:
    """One pydantic/FastAPI error as ``{"field", "message"}``; an unknown key names itself."""
    path = field_path(error.get("loc", ()))
    message = str(error.get("msg", "invalid"))
    kind = error.get("type")
    ctx = error.get("ctx") or {}
    if kind == UNKNOWN_FIELD and "key" in ctx:
        path = str(ctx["key"]) if path == "body" else f"{path}.{ctx['key']}"
    elif kind == "extra_forbidden":
        message = "unknown field"
    return {"field": path, "message": message}


def invalid_json_response(
    error: Mapping[str, Any], document: Any
) -> tuple[int, dict[str, Any], dict[str, str]]:
    """FastAPI's ``json_invalid`` error as 422 ``invalid_json`` with line and column."""
    loc = list(error.get("loc", ()))
    position = loc[1] if len(loc) > 1 and isinstance(loc[1], int) else 0
    reason = str((error.get("ctx") or {}).get("error", "JSON decode error"))
    if not isinstance(document, str | bytes):
        document = ""
    err = InvalidJsonError(reason, document, position)
    return err.status, err.body(), {}


def infeasible_body(exc: Infeasible) -> dict[str, Any]:
    """The planner's diagnosis as an error body (``least_energy_j``: the budget is the cause)."""
    body: dict[str, Any] = {
        "error": "infeasible",
        "detail": " ".join(str(exc).split()),
        "infeasible": {
            "slots": [
                {"slot": s.slot, "groups": list(s.groups), "required_power_w": s.required_power_w}
                for s in exc.slots
            ],
            "max_common_min_rate_bps_hz": exc.max_common_min_rate_bps_hz,
        },
    }
    if exc.least_energy_j is not None:
        body["infeasible"]["least_energy_j"] = exc.least_energy_j
    if isinstance(exc, AirspaceInfeasible):  # issue 9: no allowed path fits the horizon
        body["infeasible"]["shortest_path_m"] = (
            exc.shortest_path_m if math.isfinite(exc.shortest_path_m) else None
        )
        body["infeasible"]["max_path_m"] = exc.max_path_m
    if isinstance(exc, KinematicsInfeasible):  # issue 21: what cannot hold
        body["infeasible"]["field"] = exc.field_name
    return body


def error_response(exc: BaseException) -> tuple[int, dict[str, Any], dict[str, str]]:
    """Map any exception to (status, body, headers): the single mapping of the service."""
    if isinstance(exc, ServiceError):
        headers = {"WWW-Authenticate": "Bearer"} if isinstance(exc, UnauthorizedError) else {}
        return exc.status, exc.body(), headers
    if isinstance(exc, InvalidProblem):
        return 422, RequestInvalidError(exc.field, exc.message).body(), {}
    if isinstance(exc, Infeasible):
        return 422, infeasible_body(exc), {}
    if isinstance(exc, SolverFailed):
        # Deterministic for a given request (same input, same solver failure): a
        # retry cannot help, so this is 422 with its own code, not a 5xx.
        return 422, {"error": "solver_failed", "detail": " ".join(str(exc).split())}, {}
    if isinstance(exc, PlannerError):
        return 422, {"error": "planner_error", "detail": " ".join(str(exc).split())}, {}
    if isinstance(exc, WorkerError):
        log.error("planner task failed: %s", exc)
        return 500, {"error": "internal_error", "detail": f"planner failed: {exc}"}, {}
    if isinstance(exc, BridgeError):
        field = getattr(exc, "field", None)
        if isinstance(field, str) and isinstance(exc, ValueError):
            return 422, RequestInvalidError(field, str(getattr(exc, "message", exc))).body(), {}
        status = 502
        if is_bridge_kind(exc, "TransferTimeout"):
            status = 504
        elif is_bridge_kind(exc, "CommandFailed") or is_bridge_kind(exc, "VehicleRefused"):
            status = 409  # the vehicle refused the command in its current state
        vehicle: dict[str, Any] = {
            "error": "vehicle_error",
            "kind": type(exc).__name__,
            "detail": " ".join(str(exc).split()),
        }
        reasons = getattr(exc, "reasons", None)
        if isinstance(reasons, list) and reasons:
            vehicle["reasons"] = [str(r) for r in reasons]  # the vehicle's own STATUSTEXTs
        return status, vehicle, {}
    if isinstance(exc, RequestValidationError):
        raw = list(exc.errors())
        if raw and raw[0].get("type") == "json_invalid":
            return invalid_json_response(raw[0], getattr(exc, "body", None))
        errors = [validation_item(e) for e in raw]
        first = errors[0] if errors else {"field": "body", "message": "invalid request"}
        body: dict[str, Any] = {
            "error": "invalid_request",
            "detail": f"{first['field']}: {first['message']}",
            "field": first["field"],
            "errors": errors,
        }
        return 422, body, {}
    if isinstance(exc, DBAPIError):
        # A locked, full or unreachable database: the request may succeed when retried.
        log.error("database error: %s", " ".join(str(exc.orig).split()))
        return 503, {"error": "unavailable", "detail": "the database is unavailable; retry"}, {}
    if isinstance(exc, StarletteHTTPException):
        code = {
            404: "not_found",
            405: "method_not_allowed",
            401: "unauthorized",
            413: "payload_too_large",
        }.get(exc.status_code, "http_error")
        return exc.status_code, {"error": code, "detail": str(exc.detail)}, dict(exc.headers or {})
    log.error("unexpected %s: %s", type(exc).__name__, exc, exc_info=exc)
    return 500, {"error": "internal_error", "detail": f"internal error ({type(exc).__name__})"}, {}


async def _handle(_request: Request, exc: Exception) -> JSONResponse:
    status, body, headers = error_response(exc)
    return JSONResponse(body, status_code=status, headers=headers or None)


def install_error_handlers(app: FastAPI) -> None:
    """Register :func:`error_response` for every exception type the service can meet."""
    for exc_type in (
        ServiceError,
        PlannerError,
        BridgeError,
        DBAPIError,
        RequestValidationError,
        StarletteHTTPException,
        Exception,
    ):
        app.add_exception_handler(exc_type, _handle)
