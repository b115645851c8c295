"""Bridge-owned exceptions.

Every failure the bridge reports is a :class:`BridgeError`.  A vehicle's
``MISSION_ACK`` error code becomes the subclass of :class:`MissionResultError`
named after it (``MAV_MISSION_NO_SPACE`` -> :class:`MissionNoSpaceError`), so callers
can catch exactly the case they handle; :func:`error_for_result` does the
mapping.  A dependency's exception (a socket error, a pymavlink parse error) is
re-raised as one of these ``from`` the original.

Bad input (a malformed plan result, an origin out of range) is
:class:`BridgeInputError`, which is also a :class:`ValueError` and names the
offending field.
"""

from __future__ import annotations


class BridgeError(Exception):
    """Base class of every error raised by :mod:`mavlink_bridge`."""


class BridgeInputError(BridgeError, ValueError):
    """A plan result or mission argument is malformed.

    Parameters
    ----------
    field : str
        Dotted path of the culprit, e.g. ``"breaking_points_m[3]"``.
    message : str
        What is wrong with it.
    """

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


class LinkError(BridgeError):
    """The MAVLink connection could not be opened, or broke."""


class TransferTimeoutError(BridgeError):
    """The peer did not answer within the configured timeouts and retries."""


class NoHeartbeatError(TransferTimeoutError):
    """No HEARTBEAT from an autopilot arrived within the allowed time."""


class VehicleNotReadyError(TransferTimeoutError):
    """The autopilot kept reporting ``MAV_STATE_BOOT`` past the allowed time."""


class TransferCancelledError(BridgeError):
    """The transfer was cancelled locally (``cancel()``)."""


class ProtocolError(BridgeError):
    """The peer broke the mission protocol (e.g. an ACK before the last item)."""


class VerificationMismatchError(BridgeError):
    """The mission read back from the vehicle differs from the one sent.

    Parameters
    ----------
    differences : list of str
        One human-readable line per differing item or field.
    """

    def __init__(self, differences: list[str]) -> None:
        shown = "; ".join(differences[:5])
        more = f" (+{len(differences) - 5} more)" if len(differences) > 5 else ""
        super().__init__(f"read-back differs from the uploaded mission: {shown}{more}")
        self.differences = list(differences)


class CommandFailedError(BridgeError):
    """A ``COMMAND_LONG`` was answered with a result other than ACCEPTED.

    Parameters
    ----------
    command : int
        The ``MAV_CMD`` id.
    result : int
        The ``MAV_RESULT`` code from ``COMMAND_ACK``.
    """

    def __init__(self, command: int, result: int, name: str) -> None:
        super().__init__(f"command {name} ({command}) rejected with MAV_RESULT {result}")
        self.command = command
        self.result = result


class VehicleRefusedError(BridgeError):
    """The vehicle refused to do what a flight needs (arm, mode, take off, a target).

    Parameters
    ----------
    message : str
        What was refused, with the vehicle's own words.
    reasons : list of str, optional
        The vehicle's STATUSTEXT reasons, oldest first (e.g. ``"Arm: Need
        Position Estimate"``).
    command : int, optional
        The ``MAV_CMD`` id refused.
    result : int, optional
        The ``MAV_RESULT`` of its COMMAND_ACK.
    """

    def __init__(
        self,
        message: str,
        reasons: list[str] | None = None,
        command: int | None = None,
        result: int | None = None,
    ) -> None:
        super().__init__(message)
        self.reasons = list(reasons or [])
        self.command = command
        self.result = result


class MissionResultError(BridgeError):
    """The vehicle answered with a ``MISSION_ACK`` carrying an error code.

    Subclasses exist for each ``MAV_MISSION_RESULT`` error; ``code`` is the
    numeric value and ``name`` the enum name.
    """

    code: int = -1
    name: str = "MAV_MISSION_UNKNOWN"

    def __init__(self, detail: str = "") -> None:
        text = f"vehicle answered {self.name} ({self.code})"
        super().__init__(f"{text}: {detail}" if detail else text)
        self.detail = detail


class MissionError(MissionResultError):
    """MAV_MISSION_ERROR: generic error / not accepting mission commands."""

    code, name = 1, "MAV_MISSION_ERROR"


class MissionUnsupportedFrameError(MissionResultError):
    """MAV_MISSION_UNSUPPORTED_FRAME: coordinate frame not supported."""

    code, name = 2, "MAV_MISSION_UNSUPPORTED_FRAME"


class MissionUnsupportedError(MissionResultError):
    """MAV_MISSION_UNSUPPORTED: command or mission type not supported."""

    code, name = 3, "MAV_MISSION_UNSUPPORTED"


class MissionNoSpaceError(MissionResultError):
    """MAV_MISSION_NO_SPACE: the mission does not fit on the vehicle."""

    code, name = 4, "MAV_MISSION_NO_SPACE"


class MissionInvalidError(MissionResultError):
    """MAV_MISSION_INVALID: one of the parameters has an invalid value."""

    code, name = 5, "MAV_MISSION_INVALID"


class MissionInvalidParam1Error(MissionResultError):
    """MAV_MISSION_INVALID_PARAM1."""

    code, name = 6, "MAV_MISSION_INVALID_PARAM1"


class MissionInvalidParam2Error(MissionResultError):
    """MAV_MISSION_INVALID_PARAM2."""

    code, name = 7, "MAV_MISSION_INVALID_PARAM2"


class MissionInvalidParam3Error(MissionResultError):
    """MAV_MISSION_INVALID_PARAM3."""

    code, name = 8, "MAV_MISSION_INVALID_PARAM3"


class MissionInvalidParam4Error(MissionResultError):
    """MAV_MISSION_INVALID_PARAM4."""

    code, name = 9, "MAV_MISSION_INVALID_PARAM4"


class MissionInvalidParam5XError(MissionResultError):
    """MAV_MISSION_INVALID_PARAM5_X (latitude)."""

    code, name = 10, "MAV_MISSION_INVALID_PARAM5_X"


class MissionInvalidParam6YError(MissionResultError):
    """MAV_MISSION_INVALID_PARAM6_Y (longitude)."""

    code, name = 11, "MAV_MISSION_INVALID_PARAM6_Y"


class MissionInvalidParam7Error(MissionResultError):
    """MAV_MISSION_INVALID_PARAM7 (altitude)."""

    code, name = 12, "MAV_MISSION_INVALID_PARAM7"


class MissionInvalidSequenceError(MissionResultError):
    """MAV_MISSION_INVALID_SEQUENCE: item received out of sequence."""

    code, name = 13, "MAV_MISSION_INVALID_SEQUENCE"


class MissionDeniedError(MissionResultError):
    """MAV_MISSION_DENIED: not accepting commands (e.g. another transfer runs)."""

    code, name = 14, "MAV_MISSION_DENIED"


class MissionOperationCancelledError(MissionResultError):
    """MAV_MISSION_OPERATION_CANCELLED: the vehicle gave up on the transfer."""

    code, name = 15, "MAV_MISSION_OPERATION_CANCELLED"


_BY_CODE: dict[int, type[MissionResultError]] = {
    cls.code: cls
    for cls in (
        MissionError,
        MissionUnsupportedFrameError,
        MissionUnsupportedError,
        MissionNoSpaceError,
        MissionInvalidError,
        MissionInvalidParam1Error,
        MissionInvalidParam2Error,
        MissionInvalidParam3Error,
        MissionInvalidParam4Error,
        MissionInvalidParam5XError,
        MissionInvalidParam6YError,
        MissionInvalidParam7Error,
        MissionInvalidSequenceError,
        MissionDeniedError,
        MissionOperationCancelledError,
    )
}


def error_for_result(code: int, detail: str = "") -> MissionResultError:
    """Return the typed error for a non-zero ``MAV_MISSION_RESULT``.

    Parameters
    ----------
    code : int
        ``MISSION_ACK.type``.
    detail : str, optional
        Context appended to the message (operation, seq, status text).

    Returns
    -------
    MissionResultError
        An instance of the subclass for ``code``; an unknown code gives the
        base class with ``code`` set on the instance.
    """
    cls = _BY_CODE.get(code)
    if cls is not None:
        return cls(detail)
    err = MissionResultError(detail)
    err.code = code
    err.name = f"MAV_MISSION_RESULT_{code}"
    err.args = (f"vehicle answered unknown MAV_MISSION_RESULT {code}: {detail}",)
    return err
