"""The MAVLink mission protocol as sans-IO state machines (both sides).

Nothing here touches a socket or reads a clock: every method takes the
decoded message and/or ``now`` (seconds, any monotonic origin) and returns the
messages to send.  A driver feeds received messages to :meth:`receive`, calls
:meth:`poll` when :attr:`deadline` passes, and sends what they return.

* :class:`MissionClient` is the ground side: upload, download, clear, set
  current, cancel (MAVLink "Mission Protocol", mavlink.io).
* :class:`MissionServer` is the vehicle side, used by the mock autopilot; its
  :class:`ServerConfig` selects ArduPilot's behaviour (asks with the deprecated
  MISSION_REQUEST, seq 0 is home, storage rewrites items) or PX4's.
* :class:`CommandClient` sends one ``COMMAND_LONG`` and waits for its ACK.

Timeouts follow the spec's defaults (:class:`TransferSettings`): 1.5 s for an
answer to MISSION_COUNT / MISSION_REQUEST_LIST / the final item, 0.25 s per
item while downloading, 5 retries; each timeout resends the last message.
Out-of-sequence items and ``MAV_MISSION_INVALID_SEQUENCE`` answers are
recoverable, as the spec says; any other ``MISSION_ACK`` error ends the
operation with the typed error from :func:`~mavlink_bridge.errors.error_for_result`.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field, replace

from mavlink_bridge import codec
from mavlink_bridge.codec import Message
from mavlink_bridge.encoding import MissionItem
from mavlink_bridge.errors import (
    BridgeError,
    BridgeInputError,
    CommandFailedError,
    ProtocolError,
    TransferCancelledError,
    TransferTimeoutError,
    error_for_result,
)
from mavlink_bridge.fence.items import (
    ARDUPILOT_MAX_POLYGON_VERTICES,
    FENCE_COMMANDS,
    FENCE_POLYGON_COMMANDS,
    MAV_MISSION_TYPE_FENCE,
    fence_items_result,
    fence_limits_hint,
)

MAV_MISSION_ACCEPTED = 0
MAV_MISSION_ERROR = 1
MAV_MISSION_UNSUPPORTED_FRAME = 2
MAV_MISSION_UNSUPPORTED = 3
MAV_MISSION_NO_SPACE = 4
MAV_MISSION_INVALID_PARAM1 = 6
MAV_MISSION_INVALID_PARAM5_X = 10
MAV_MISSION_INVALID_PARAM6_Y = 11
MAV_MISSION_INVALID_SEQUENCE = 13
MAV_MISSION_DENIED = 14
MAV_MISSION_OPERATION_CANCELLED = 15
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5
MAV_SEVERITY_WARNING = 4
POSITIONAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
# Commands whose x/y/z are not a position (ArduPilot stores no location for them).
NON_POSITIONAL_COMMANDS = frozenset({20, 176, 177, 178, 181, 183, 184, 189, 200, 203, 206, 208})


@dataclass(frozen=True)
class TransferSettings:
    """Timeouts and retries of the mission and command protocols.

    Attributes
    ----------
    timeout_s : float
        Wait for the answer to MISSION_COUNT, MISSION_REQUEST_LIST,
        MISSION_CLEAR_ALL, the next request during an upload, the final ACK
        and COMMAND_ACK before resending (spec default 1.5 s).
    item_timeout_s : float
        Wait for each item while downloading before re-requesting it (0.25 s).
    retries : int
        Resends after the first attempt before giving up with
        :class:`~mavlink_bridge.errors.TransferTimeoutError` (5).
    mission_type : int
        ``MAV_MISSION_TYPE`` carried in every message (0 = mission).
    heartbeat_timeout_s : float
        How long a driver waits for the first autopilot HEARTBEAT.
    ready_timeout_s : float
        How long a driver waits for ``system_status`` to leave BOOT.
    busy_retries : int
        Uploads retried after a NO_SPACE answer while the vehicle was booting.
    system_id, component_id : int
        Our own MAVLink address (a GCS: 255/190).
    """

    timeout_s: float = 1.5
    item_timeout_s: float = 0.25
    retries: int = 5
    mission_type: int = 0
    heartbeat_timeout_s: float = 5.0
    ready_timeout_s: float = 10.0
    busy_retries: int = 3
    system_id: int = 255
    component_id: int = 190

    def __post_init__(self) -> None:
        for name in ("timeout_s", "item_timeout_s", "heartbeat_timeout_s", "ready_timeout_s"):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0:
                raise BridgeInputError(f"settings.{name}", f"must be > 0, got {value!r}")
        if self.retries < 0 or self.busy_retries < 0:
            raise BridgeInputError("settings.retries", "must be >= 0")


@dataclass(frozen=True)
class TransferResult:
    """Outcome of a successful :class:`MissionClient` operation.

    Attributes
    ----------
    operation : str
        ``"upload"``, ``"download"``, ``"clear"`` or ``"set_current"``.
    items : tuple of MissionItem
        Downloaded items (empty for other operations).
    opaque_id : int
        From the final MISSION_ACK (upload) or MISSION_COUNT (download); 0 if
        the vehicle gives none.
    resends : int
        Messages resent after a timeout.
    """

    operation: str
    items: tuple[MissionItem, ...] = ()
    opaque_id: int = 0
    resends: int = 0


class _Timer:
    """A deadline with a retry budget."""

    def __init__(self) -> None:
        self.deadline: float | None = None
        self.tries = 0
        self.resends = 0

    def arm(self, now: float, timeout_s: float, *, fresh: bool, counts: bool = True) -> None:
        if fresh:
            self.tries = 0
        self.tries += counts
        self.deadline = now + timeout_s

    def expired(self, now: float) -> bool:
        return self.deadline is not None and now >= self.deadline


class MissionClient:
    """Ground side of the mission protocol for one target vehicle.

    Parameters
    ----------
    target_system, target_component : int
        The autopilot's address (messages from anyone else are ignored).
    settings : TransferSettings, optional
    """

    def __init__(
        self,
        target_system: int = 1,
        target_component: int = 1,
        settings: TransferSettings | None = None,
    ) -> None:
        self.target_system = target_system
        self.target_component = target_component
        self.settings = settings or TransferSettings()
        self.operation: str | None = None
        self.phase = "idle"
        self.result: TransferResult | None = None
        self.error: BridgeError | None = None
        self.status_texts: list[str] = []
        self._timer = _Timer()
        self._items: tuple[MissionItem, ...] = ()
        self._received: list[MissionItem] = []
        self._count = 0
        self._opaque_id = 0
        self._last_sent: Message | None = None
        self._highest_sent = -1
        self._set_seq = 0

    # -- state ---------------------------------------------------------------
    @property
    def busy(self) -> bool:
        """True while an operation runs."""
        return self.operation is not None and self.result is None and self.error is None

    @property
    def done(self) -> bool:
        """True once the operation succeeded or failed."""
        return self.result is not None or self.error is not None

    @property
    def deadline(self) -> float | None:
        """When :meth:`poll` must next be called, or None."""
        return self._timer.deadline if self.busy else None

    @property
    def all_items_sent(self) -> bool:
        """True once every item of the upload went out at least once."""
        return self.operation == "upload" and self._highest_sent >= self._count - 1

    @property
    def resends(self) -> int:
        """Messages resent after a timeout so far."""
        return self._timer.resends

    @property
    def progress(self) -> tuple[int, int]:
        """(items transferred so far, total items)."""
        done = self._highest_sent + 1 if self.operation == "upload" else len(self._received)
        return done, self._count

    # -- starting operations -------------------------------------------------
    def _begin(self, operation: str, phase: str, msg: Message, now: float) -> list[Message]:
        if self.busy:
            raise ProtocolError(f"cannot start {operation}: {self.operation} in progress")
        self.operation, self.phase = operation, phase
        self.result, self.error = None, None
        self._timer = _Timer()
        self.status_texts = []
        return self._send(msg, now, self.settings.timeout_s, fresh=True)

    def upload(self, items: Sequence[MissionItem], now: float) -> list[Message]:
        """Start uploading ``items``; returns the MISSION_COUNT to send."""
        mission_type = self.settings.mission_type
        for index, item in enumerate(items):
            if item.seq != index:
                raise BridgeInputError(f"items[{index}].seq", f"is {item.seq}, expected {index}")
            if item.mission_type != mission_type:
                raise BridgeInputError(
                    f"items[{index}].mission_type",
                    f"is {item.mission_type}, expected {mission_type}",
                )
        self._items = tuple(items)
        self._count = len(items)
        self._highest_sent = -1
        count = codec.mission_count(
            self.target_system, self.target_component, self._count, mission_type
        )
        return self._begin("upload", "count", count, now)

    def download(self, now: float) -> list[Message]:
        """Start downloading the vehicle's mission; returns MISSION_REQUEST_LIST."""
        self._received, self._count, self._opaque_id = [], 0, 0
        msg = codec.mavlink.MAVLink_mission_request_list_message(
            self.target_system, self.target_component, self.settings.mission_type
        )
        return self._begin("download", "list", msg, now)

    def clear(self, now: float) -> list[Message]:
        """Start clearing the vehicle's mission; returns MISSION_CLEAR_ALL."""
        msg = codec.mavlink.MAVLink_mission_clear_all_message(
            self.target_system, self.target_component, self.settings.mission_type
        )
        return self._begin("clear", "ack", msg, now)

    def set_current(self, seq: int, now: float) -> list[Message]:
        """Start setting the current item; done when MISSION_CURRENT reports ``seq``."""
        self._set_seq = seq
        msg = codec.mavlink.MAVLink_mission_set_current_message(
            self.target_system, self.target_component, seq
        )
        return self._begin("set_current", "current", msg, now)

    def cancel(self, now: float) -> list[Message]:
        """Abandon the running operation; tells the vehicle with OPERATION_CANCELLED."""
        if not self.busy:
            return []
        self._fail(TransferCancelledError(f"{self.operation} cancelled in phase {self.phase}"))
        return [self._ack(MAV_MISSION_OPERATION_CANCELLED)]

    # -- helpers -------------------------------------------------------------
    def _send(self, msg: Message, now: float, timeout_s: float, *, fresh: bool) -> list[Message]:
        self._last_sent = msg
        self._timer.arm(now, timeout_s, fresh=fresh)
        return [msg]

    def _ack(self, result: int) -> Message:
        return codec.mission_ack(
            self.target_system, self.target_component, result, self.settings.mission_type
        )

    def _fail(self, error: BridgeError) -> None:
        self.error = error
        self.phase = "failed"
        self._timer.deadline = None

    def _succeed(self, **kwargs: object) -> None:
        assert self.operation is not None
        self.result = TransferResult(self.operation, resends=self._timer.resends, **kwargs)  # type: ignore[arg-type]
        self.phase = "done"
        self._timer.deadline = None

    def _from_target(self, msg: Message) -> bool:
        if msg.get_srcSystem() != self.target_system:
            return False
        if msg.get_srcComponent() != self.target_component:
            return False
        target = getattr(msg, "target_system", 0)
        return target in (0, self.settings.system_id)

    # -- events ----------------------------------------------------------------
    def receive(self, msg: Message, now: float) -> list[Message]:
        """Handle one decoded message; returns what to send in reply."""
        if not self.busy or not self._from_target(msg):
            return []
        kind = msg.get_type()
        if kind == "STATUSTEXT":
            self.status_texts.append(str(msg.text))
            return []
        if kind == "MISSION_CURRENT":
            if self.operation == "set_current" and msg.seq == self._set_seq:
                self._succeed()
            return []
        if getattr(msg, "mission_type", 0) != self.settings.mission_type:
            return []
        if kind == "MISSION_ACK":
            return self._on_ack(msg)
        if self.operation == "upload" and kind in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
            return self._on_request(int(msg.seq), now)
        if self.operation == "download":
            if kind == "MISSION_COUNT":
                return self._on_count(msg, now)
            if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
                return self._on_item(msg, now)
        return []

    def _on_ack(self, msg: Message) -> list[Message]:
        code = int(msg.type)
        where = f"{self.operation} ({self.phase}, {self.progress[0]}/{self._count} items)"
        if code == MAV_MISSION_INVALID_SEQUENCE:
            return []  # recoverable: the vehicle re-requests what it expects
        if code != MAV_MISSION_ACCEPTED:
            texts = f"; vehicle said: {' / '.join(self.status_texts)}" if self.status_texts else ""
            hint = ""
            if self.operation == "upload" and self.settings.mission_type == MAV_MISSION_TYPE_FENCE:
                if code == MAV_MISSION_NO_SPACE:
                    hint = "; " + fence_limits_hint(self._items)
                elif code == MAV_MISSION_UNSUPPORTED:
                    hint = (
                        "; the vehicle takes no fence through the mission protocol "
                        "(mission_type 1): upload without it (--no-fence, \"fence\": false)"
                    )
                elif code == MAV_MISSION_INVALID_PARAM1:
                    hint = (
                        f"; a polygon may have at most {ARDUPILOT_MAX_POLYGON_VERTICES} "
                        "vertices on ArduPilot (param1 is the vertex count)"
                    )
            self._fail(error_for_result(code, where + texts + hint))
            return []
        if self.operation == "upload":
            if not self.all_items_sent:
                self._fail(ProtocolError(f"MISSION_ACK ACCEPTED arrived too early during {where}"))
            else:
                self._succeed(opaque_id=codec.opaque_id_of(msg))
        elif self.operation == "clear":
            self._succeed()
        return []

    def _on_request(self, seq: int, now: float) -> list[Message]:
        if not 0 <= seq < self._count:
            return []  # stale or bogus: the vehicle will re-request what it needs
        fresh = seq > self._highest_sent
        self._highest_sent = max(self._highest_sent, seq)
        self.phase = "items" if self._highest_sent < self._count - 1 else "ack"
        item = codec.item_to_message(self._items[seq], self.target_system, self.target_component)
        # A re-request proves the vehicle is alive: it re-arms the timer without
        # spending a retry (retries count our own timeouts only).
        self._last_sent = item
        self._timer.arm(now, self.settings.timeout_s, fresh=fresh, counts=fresh)
        return [item]

    def _on_count(self, msg: Message, now: float) -> list[Message]:
        if self.phase != "list":
            return []  # duplicate answer to a resent MISSION_REQUEST_LIST
        self._count = int(msg.count)
        self._opaque_id = codec.opaque_id_of(msg)
        if self._count == 0:
            self._succeed(items=(), opaque_id=self._opaque_id)
            return [self._ack(MAV_MISSION_ACCEPTED)]
        self.phase = "items"
        return self._request(0, now, fresh=True)

    def _request(self, seq: int, now: float, *, fresh: bool) -> list[Message]:
        msg = codec.mavlink.MAVLink_mission_request_int_message(
            self.target_system, self.target_component, seq, self.settings.mission_type
        )
        return self._send(msg, now, self.settings.item_timeout_s, fresh=fresh)

    def _on_item(self, msg: Message, now: float) -> list[Message]:
        if self.phase != "items" or int(msg.seq) != len(self._received):
            return []  # out of sequence: dropped, the timeout re-requests
        self._received.append(codec.item_from_message(msg))
        if len(self._received) < self._count:
            return self._request(len(self._received), now, fresh=True)
        self._succeed(items=tuple(self._received), opaque_id=self._opaque_id)
        return [self._ack(MAV_MISSION_ACCEPTED)]

    def poll(self, now: float) -> list[Message]:
        """Handle timeouts: resend the last message or fail after the retries."""
        if not self.busy or not self._timer.expired(now) or self._last_sent is None:
            return []
        if self._timer.tries > self.settings.retries:
            waited = {
                "count": "MISSION_REQUEST after MISSION_COUNT",
                "list": "MISSION_COUNT",
                "items": "the next item/request",
                "ack": "the final MISSION_ACK",
                "current": "MISSION_CURRENT",
            }.get(self.phase, "an answer")
            self._fail(
                TransferTimeoutError(
                    f"{self.operation}: no {waited} after {self._timer.tries} attempts "
                    f"({self.progress[0]}/{self._count} items done)"
                )
            )
            return []
        self._timer.resends += 1
        timeout = (
            self.settings.item_timeout_s
            if self.phase == "items" and self.operation == "download"
            else self.settings.timeout_s
        )
        return self._send(self._last_sent, now, timeout, fresh=False)


class CommandClient:
    """Send one ``COMMAND_LONG`` and wait for its ``COMMAND_ACK`` (sans-IO).

    Resends with ``confirmation`` incremented on each timeout; IN_PROGRESS
    extends the wait; any other non-ACCEPTED result fails with
    :class:`~mavlink_bridge.errors.CommandFailedError`.
    """

    def __init__(
        self,
        command: int,
        params: Sequence[float],
        *,
        target_system: int = 1,
        target_component: int = 1,
        settings: TransferSettings | None = None,
        name: str = "",
    ) -> None:
        self.command = command
        self.params = list(params) + [0.0] * (7 - len(params))
        self.target_system = target_system
        self.target_component = target_component
        self.settings = settings or TransferSettings()
        self.name = name or str(command)
        self.error: BridgeError | None = None
        self.accepted = False
        self._timer = _Timer()
        self._confirmation = 0

    @property
    def done(self) -> bool:
        """True once acknowledged or failed."""
        return self.accepted or self.error is not None

    @property
    def deadline(self) -> float | None:
        """When :meth:`poll` must next be called."""
        return None if self.done else self._timer.deadline

    def start(self, now: float) -> list[Message]:
        """Return the first COMMAND_LONG."""
        self._timer.arm(now, self.settings.timeout_s, fresh=True)
        return [self._message()]

    def _message(self) -> Message:
        return codec.mavlink.MAVLink_command_long_message(
            self.target_system,
            self.target_component,
            self.command,
            self._confirmation,
            *self.params,
        )

    def receive(self, msg: Message, now: float) -> list[Message]:
        """Handle one message; only the matching COMMAND_ACK matters."""
        if self.done or msg.get_type() != "COMMAND_ACK" or msg.command != self.command:
            return []
        if msg.get_srcSystem() != self.target_system:
            return []
        if msg.result == MAV_RESULT_ACCEPTED:
            self.accepted = True
        elif msg.result == MAV_RESULT_IN_PROGRESS:
            self._timer.arm(now, self.settings.timeout_s, fresh=True)
        else:
            self.error = CommandFailedError(self.command, int(msg.result), self.name)
        return []

    def poll(self, now: float) -> list[Message]:
        """Resend on timeout; fail after the retries."""
        if self.done or not self._timer.expired(now):
            return []
        if self._timer.tries > self.settings.retries:
            self.error = TransferTimeoutError(
                f"no COMMAND_ACK for {self.name} after {self._timer.tries} attempts"
            )
            return []
        self._confirmation = min(self._confirmation + 1, 255)
        self._timer.arm(now, self.settings.timeout_s, fresh=False)
        return [self._message()]


# ---------------------------------------------------------------------------
# Vehicle side
# ---------------------------------------------------------------------------


def ardupilot_stored(item: MissionItem) -> MissionItem:
    """Return ``item`` as ArduPilot stores and reports it back.

    ``*_INT`` frames become their float twins (6 -> 3, 5 -> 0, 11 -> 10),
    commands without a position come back in frame 0 with x = y = z = 0,
    altitude is kept in centimetres, NaN params become 0, a waypoint's hold
    is whole seconds, and ``current`` / ``autocontinue`` are 0 / 1.
    """
    params = [
        0.0 if math.isnan(p) else codec.float32(p)
        for p in (item.param1, item.param2, item.param3, item.param4)
    ]
    if item.command == 16:
        params[0] = float(int(params[0]))
    if item.command in NON_POSITIONAL_COMMANDS:
        frame, x, y, z = 0, 0, 0, 0.0
    else:
        frame = codec.FLOAT_FRAME_OF_INT.get(item.frame, item.frame)
        x, y, z = item.x, item.y, codec.float32(round(item.z * 100.0) / 100.0)
    return replace(
        item,
        frame=frame,
        current=0,
        autocontinue=1,
        param1=params[0],
        param2=params[1],
        param3=params[2],
        param4=params[3],
        x=x,
        y=y,
        z=z,
    )


def ardupilot_fence_stored(item: MissionItem) -> MissionItem:
    """Return a fence item as ArduPilot stores and reports it back.

    ArduPilot keeps the type, latitude/longitude and the vertex count (a
    uint8) or radius (a float) of each fence item; a download reports them in
    frame 0 with z, param2-4, ``current`` and ``autocontinue`` all 0.
    """
    param1 = codec.float32(item.param1)
    if item.command in FENCE_POLYGON_COMMANDS:
        param1 = float(int(param1))
    return replace(
        item,
        frame=0,
        current=0,
        autocontinue=0,
        param1=param1,
        param2=0.0,
        param3=0.0,
        param4=0.0,
        z=0.0,
    )


FENCE_FRAMES = frozenset({0, 3, 5, 6, 10, 11})


def fence_item_result(item: MissionItem) -> int:
    """Validate one fence item as ArduPilot does (``MAV_MISSION_RESULT``)."""
    if item.frame not in FENCE_FRAMES:
        return MAV_MISSION_UNSUPPORTED_FRAME
    if not math.isfinite(item.param1):
        return MAV_MISSION_INVALID_PARAM1
    if item.command not in FENCE_COMMANDS:
        return MAV_MISSION_UNSUPPORTED
    if item.command in FENCE_POLYGON_COMMANDS and not (
        0 <= item.param1 <= ARDUPILOT_MAX_POLYGON_VERTICES
    ):
        return MAV_MISSION_INVALID_PARAM1
    if abs(item.x) > 900_000_000:
        return MAV_MISSION_INVALID_PARAM5_X
    if abs(item.y) > 1_800_000_000:
        return MAV_MISSION_INVALID_PARAM6_Y
    return MAV_MISSION_ACCEPTED


@dataclass
class ServerConfig:
    """How a :class:`MissionServer` behaves.

    Attributes
    ----------
    request_int : bool
        Ask for items with MISSION_REQUEST_INT (PX4) instead of the deprecated
        MISSION_REQUEST (ArduPilot).
    home_at_seq0 : bool
        Report the current home as seq 0 (ArduPilot).
    store : callable or None
        Rewrites each accepted item as the flight stack stores it.
    capacity : int
        Largest accepted MISSION_COUNT; beyond it NO_SPACE.
    rerequest_interval_s, upload_timeout_s : float
        ArduPilot re-sends its request after 1 s of silence and cancels the
        upload after 8 s.
    mission_type : int
        The ``MAV_MISSION_TYPE`` this server stores (0 mission, 1 fence, 2
        rally); messages of other types are ignored, so one server per type
        can share a link.
    item_check : callable or None
        Validates each received item (a ``MAV_MISSION_RESULT``); None uses the
        mission's positional checks.
    items_check : callable or None
        Validates the complete upload before it is committed (a reason, or
        None); a reason answers MAV_MISSION_ERROR with a STATUSTEXT.
    """

    request_int: bool = False
    home_at_seq0: bool = True
    store: Callable[[MissionItem], MissionItem] | None = ardupilot_stored
    capacity: int = 700
    rerequest_interval_s: float = 1.0
    upload_timeout_s: float = 8.0
    mission_type: int = 0
    item_check: Callable[[MissionItem], int] | None = None
    items_check: Callable[[list[MissionItem]], str | None] | None = None

    @classmethod
    def for_flavor(cls, flavor: str, **overrides: object) -> ServerConfig:
        """Return the config of ``"ardupilot"`` or ``"px4"``."""
        if flavor == "ardupilot":
            return cls(**overrides)  # type: ignore[arg-type]
        if flavor == "px4":
            base: dict[str, object] = {"request_int": True, "home_at_seq0": False, "store": None}
            return cls(**{**base, **overrides})  # type: ignore[arg-type]
        raise BridgeInputError("flavor", f"must be 'ardupilot' or 'px4', got {flavor!r}")

    @classmethod
    def fence_for_flavor(cls, flavor: str, **overrides: object) -> ServerConfig:
        """Return the fence server's config (``mission_type`` 1, no home item).

        ArduPilot rewrites items as :func:`ardupilot_fence_stored`; both
        flavours validate items with :func:`fence_item_result` and refuse a
        fence whose polygons disagree with their vertex counts.
        """
        fence: dict[str, object] = {
            "mission_type": MAV_MISSION_TYPE_FENCE,
            "home_at_seq0": False,
            "item_check": fence_item_result,
            "items_check": fence_items_result,
        }
        if flavor == "ardupilot":
            fence["store"] = ardupilot_fence_stored
        return cls.for_flavor(flavor, **{**fence, **overrides})


Outgoing = tuple[Hashable, Message]
"""A message to send and the link to send it on (the one the peer used)."""


@dataclass
class _Upload:
    peer: tuple[int, int]
    link: Hashable
    count: int
    staging: list[MissionItem] = field(default_factory=list)
    last_receive_s: float = 0.0
    last_request_s: float = 0.0


class MissionServer:
    """Vehicle side of the mission protocol (what the mock autopilot runs).

    Parameters
    ----------
    config : ServerConfig
    home : callable returning MissionItem
        The home item reported at seq 0 (zeros until the vehicle has a fix).
    """

    def __init__(self, config: ServerConfig, home: Callable[[], MissionItem]) -> None:
        self.config = config
        self.home = home
        self.ready = True
        self.items: list[MissionItem] = []
        self.opaque_id = 0
        self.error_ack: tuple[int, int | None] | None = None
        self.on_item: Callable[[int], None] | None = None
        self.on_mission_changed: Callable[[], None] | None = None
        self.upload: _Upload | None = None

    @property
    def receiving(self) -> bool:
        """True while an upload is in progress."""
        return self.upload is not None

    def stored_items(self) -> list[MissionItem]:
        """The mission as a download reports it (home at seq 0 for ArduPilot)."""
        items = list(self.items)
        if self.config.home_at_seq0 and items:
            items[0] = replace(self.home(), seq=0)
        return items

    def _ack(
        self, link: Hashable, peer: tuple[int, int], result: int, opaque_id: int = 0
    ) -> Outgoing:
        return link, codec.mission_ack(
            peer[0], peer[1], result, self.config.mission_type, opaque_id
        )

    def _request(self, up: _Upload, seq: int, now: float) -> Outgoing:
        up.last_request_s = now
        cls = (
            codec.mavlink.MAVLink_mission_request_int_message
            if self.config.request_int
            else codec.mavlink.MAVLink_mission_request_message
        )
        return up.link, cls(up.peer[0], up.peer[1], seq, self.config.mission_type)

    def receive(self, msg: Message, now: float, link: Hashable = None) -> list[Outgoing]:
        """Handle one message from a ground station on ``link``."""
        kind = msg.get_type()
        if not kind.startswith("MISSION_") or kind in ("MISSION_CURRENT", "MISSION_SET_CURRENT"):
            return []
        if getattr(msg, "mission_type", 0) != self.config.mission_type:
            return []
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "MISSION_COUNT":
            return self._on_count(int(msg.count), peer, link, now)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._on_item(msg, peer, link, now)
        if kind == "MISSION_REQUEST_LIST":
            if self.receiving:
                return [self._ack(link, peer, MAV_MISSION_DENIED)]
            count = codec.mission_count(
                peer[0], peer[1], len(self.items), self.config.mission_type, self.opaque_id
            )
            return [(link, count)]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if self.receiving:
                return [self._ack(link, peer, MAV_MISSION_DENIED)]
            items = self.stored_items()
            if not 0 <= msg.seq < len(items):
                return [self._ack(link, peer, MAV_MISSION_INVALID_SEQUENCE)]
            item = items[msg.seq]
            to_msg = codec.item_to_message if kind.endswith("_INT") else codec.item_to_float_message
            return [(link, to_msg(item, peer[0], peer[1]))]
        if kind == "MISSION_CLEAR_ALL":
            if self.receiving:
                return [self._ack(link, peer, MAV_MISSION_ERROR)]
            self.items, self.opaque_id = [], 0
            if self.on_mission_changed:
                self.on_mission_changed()
            return [self._ack(link, peer, MAV_MISSION_ACCEPTED)]
        return []  # MISSION_ACK from a GCS: ArduPilot has no explicit cancel

    def _on_count(
        self, count: int, peer: tuple[int, int], link: Hashable, now: float
    ) -> list[Outgoing]:
        if self.upload is not None and self.upload.peer != peer:
            return [self._ack(link, peer, MAV_MISSION_DENIED)]
        self.upload = None
        capacity = self.config.capacity if self.ready else 0
        if count > capacity:
            text = codec.mavlink.MAVLink_statustext_message(
                MAV_SEVERITY_WARNING, f"Only {capacity} items are supported".encode()
            )
            return [self._ack(link, peer, MAV_MISSION_NO_SPACE), (link, text)]
        if self.error_ack is not None and self.error_ack[1] is None:
            return [self._ack(link, peer, self.error_ack[0])]
        if count == 0:
            self._commit([])
            return [self._ack(link, peer, MAV_MISSION_ACCEPTED, self.opaque_id)]
        self.upload = _Upload(peer, link, count, last_receive_s=now)
        return [self._request(self.upload, 0, now)]

    def _on_item(
        self, msg: Message, peer: tuple[int, int], link: Hashable, now: float
    ) -> list[Outgoing]:
        up = self.upload
        if up is None:
            return [self._ack(link, peer, MAV_MISSION_ERROR)]
        if int(msg.seq) != len(up.staging):
            return [self._ack(link, peer, MAV_MISSION_INVALID_SEQUENCE)]
        if peer != up.peer:
            return [self._ack(link, peer, MAV_MISSION_DENIED)]
        item = codec.item_from_message(msg)
        result = (self.config.item_check or self._validate)(item)
        if result == MAV_MISSION_ACCEPTED and self.error_ack and self.error_ack[1] == item.seq:
            result = self.error_ack[0]
        if result != MAV_MISSION_ACCEPTED:
            self.upload = None
            return [self._ack(link, peer, result)]
        up.staging.append(self.config.store(item) if self.config.store else item)
        up.last_receive_s = now
        if self.on_item:
            self.on_item(item.seq)
        if len(up.staging) < up.count:
            return [self._request(up, len(up.staging), now)]
        self.upload = None
        problem = self.config.items_check(up.staging) if self.config.items_check else None
        if problem is not None:
            text = codec.mavlink.MAVLink_statustext_message(
                MAV_SEVERITY_WARNING, f"Rejected: {problem}"[:50].encode()
            )
            return [self._ack(link, peer, MAV_MISSION_ERROR), (link, text)]
        self._commit(up.staging)
        return [self._ack(link, peer, MAV_MISSION_ACCEPTED, self.opaque_id)]

    @staticmethod
    def _validate(item: MissionItem) -> int:
        if item.command in NON_POSITIONAL_COMMANDS:
            return MAV_MISSION_ACCEPTED
        if item.frame not in POSITIONAL_FRAMES:
            return MAV_MISSION_UNSUPPORTED_FRAME
        if abs(item.x) > 900_000_000:
            return MAV_MISSION_INVALID_PARAM5_X
        if abs(item.y) > 1_800_000_000:
            return MAV_MISSION_INVALID_PARAM6_Y
        return MAV_MISSION_ACCEPTED

    def _commit(self, items: list[MissionItem]) -> None:
        self.items = items
        digest = zlib.crc32(
            repr([(i.command, i.x, i.y, i.z, i.param1, i.param2) for i in items]).encode()
        )
        self.opaque_id = (digest or 1) if items else 0
        if self.on_mission_changed:
            self.on_mission_changed()

    def poll(self, now: float) -> list[Outgoing]:
        """Re-request the expected item after a silence; cancel after the upload timeout."""
        up = self.upload
        if up is None:
            return []
        if now - up.last_receive_s > self.config.upload_timeout_s:
            self.upload = None
            return [self._ack(up.link, up.peer, MAV_MISSION_OPERATION_CANCELLED)]
        if now - up.last_request_s > self.config.rerequest_interval_s:
            return [self._request(up, len(up.staging), now)]
        return []
