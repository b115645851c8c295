"""Blocking vehicle operations over a live link: upload (verified), download, start, status.

:class:`VehicleLink` keeps one connection open: a reader thread takes in every
message (telemetry goes to a :class:`~mavlink_bridge.status.StatusTracker`),
sends a GCS HEARTBEAT once a second, and hands messages to the one operation
running at a time, which drives a sans-IO machine from
:mod:`mavlink_bridge.mission.protocol`.  Every wait is bounded; the module-level
functions open a link, do one thing and close it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import logging
import queue
import threading
import time
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import Protocol

from mavlink_bridge.codec import Message, mavlink
from mavlink_bridge.encoding import MAV_MISSION_TYPE_MISSION, Mission, MissionItem
from mavlink_bridge.errors import (
    BridgeError,
    CommandFailedError,
    LinkError,
    MissionError,
    MissionNoSpaceError,
    MissionResultError,
    NoHeartbeatError,
    TransferTimeoutError,
    VehicleNotReadyError,
    VehicleRefusedError,
    VerificationMismatchError,
)
from mavlink_bridge.fence.items import MAV_MISSION_TYPE_FENCE, MAV_MISSION_TYPE_RALLY, Fence
from mavlink_bridge.mission.protocol import (
    CommandClient,
    MissionClient,
    TransferResult,
    TransferSettings,
)
from mavlink_bridge.mission.verify import UploadReport, compare_items
from mavlink_bridge.status import Position, StatusTracker, VehicleStatus
from mavlink_bridge.transport import MavlinkTransport

MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_MISSION_START = 300
MAV_CMD_REQUEST_MESSAGE = 512
MAVLINK_MSG_ID_HOME_POSITION = 242
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
COPTER_MODE_GUIDED = 4
HEARTBEAT_PERIOD_S = 1.0
ARM_RETRY_S = 2.0
MODE_ATTEMPTS = 3  # SET_MODE GUIDED sent at most this often before arming
MODE_CONFIRM_S = 3.0  # wait for a HEARTBEAT in the mode asked
logger = logging.getLogger(__name__)


class _Machine(Protocol):
    @property
    def done(self) -> bool: ...
    @property
    def deadline(self) -> float | None: ...
    def receive(self, msg: Message, now: float) -> list[Message]: ...
    def poll(self, now: float) -> list[Message]: ...


class _Idle:
    """A machine that only waits (discarding what arrives) until ``until``."""

    def __init__(self, until: float) -> None:
        self.until = until
        self.done = False

    @property
    def deadline(self) -> float | None:
        return self.until

    def receive(self, msg: Message, now: float) -> list[Message]:
        return self.poll(now)

    def poll(self, now: float) -> list[Message]:
        self.done = now >= self.until
        return []


class VehicleLink:
    """A long-lived, thread-safe link to one vehicle.

    Parameters
    ----------
    connection : str
        ``tcp:HOST:PORT``, ``udpin:HOST:PORT`` or ``udpout:HOST:PORT``.
    settings : TransferSettings, optional
    clock : callable, optional
        Monotonic clock in seconds (tests may pass a faster one).
    """

    def __init__(
        self,
        connection: str,
        *,
        settings: TransferSettings | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.settings = settings or TransferSettings()
        self._clock = clock
        self._transport = MavlinkTransport(
            connection, self.settings.system_id, self.settings.component_id
        )
        self._tracker = StatusTracker()
        self._op_lock = threading.Lock()
        self._inbox: queue.SimpleQueue[Message] | None = None
        self._heard = threading.Condition()
        self._stop = threading.Event()
        self._link_error: BridgeError | None = None
        self._listeners: list[Callable[[Message], None]] = []
        self._thread = threading.Thread(
            target=self._reader, name=f"mavlink {connection}", daemon=True
        )
        self._thread.start()

    # -- plumbing ------------------------------------------------------------
    def _send_heartbeat(self) -> None:
        self._transport.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))

    def _reader(self) -> None:
        next_heartbeat = 0.0
        while not self._stop.is_set():
            try:
                if self._clock() >= next_heartbeat:
                    self._send_heartbeat()
                    next_heartbeat = self._clock() + HEARTBEAT_PERIOD_S
                msg = self._transport.recv(0.05)
            except BridgeError as exc:
                self._link_error = exc
                break
            except Exception as exc:  # a pymavlink bug must not leave callers waiting
                self._link_error = LinkError(f"{self._transport.connection}: {exc!r}")
                break
            if msg is None:
                continue
            self._tracker.update(msg, self._clock())
            for listener in self._listeners:
                try:
                    listener(msg)
                except Exception:  # a listener's bug must not take the link down
                    logger.exception("VehicleLink listener %r failed", listener)
            inbox = self._inbox
            if inbox is not None:
                inbox.put(msg)
            with self._heard:
                self._heard.notify_all()
        with self._heard:
            self._heard.notify_all()

    def _check_link(self) -> None:
        if self._link_error is not None:
            raise LinkError(str(self._link_error)) from self._link_error
        if self._stop.is_set():
            raise LinkError("link is closed")

    def _wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        end = self._clock() + timeout_s
        with self._heard:
            while not predicate():
                self._check_link()
                left = end - self._clock()
                if left <= 0:
                    return False
                self._heard.wait(min(left, 0.1))
        return True

    def _target(self) -> tuple[int, int]:
        if not self._wait_for(
            lambda: self._tracker.target is not None, self.settings.heartbeat_timeout_s
        ):
            raise NoHeartbeatError(
                f"no autopilot HEARTBEAT on {self._transport.connection} within "
                f"{self.settings.heartbeat_timeout_s:g} s"
            )
        assert self._tracker.target is not None
        return self._tracker.target

    def _wait_ready(self, timeout_s: float | None = None) -> tuple[int, int]:
        target = self._target()
        timeout_s = self.settings.ready_timeout_s if timeout_s is None else timeout_s
        if not self._wait_for(lambda: not self._tracker.booting(), timeout_s):
            raise VehicleNotReadyError(f"vehicle still in MAV_STATE_BOOT after {timeout_s:g} s")
        return target

    def _run(self, machine: _Machine, first: Sequence[Message], budget_s: float) -> None:
        inbox: queue.SimpleQueue[Message] = queue.SimpleQueue()
        self._inbox = inbox
        try:
            for msg in first:
                self._transport.send(msg)
            end = self._clock() + budget_s
            while not machine.done:
                self._check_link()
                now = self._clock()
                if now > end:
                    raise TransferTimeoutError(f"operation did not finish within {budget_s:.0f} s")
                deadline = machine.deadline
                wait = 0.1 if deadline is None else min(max(deadline - now, 0.0), 0.1)
                try:
                    received: Message | None = inbox.get(timeout=wait)
                except queue.Empty:
                    received = None
                now = self._clock()
                out = machine.receive(received, now) if received is not None else []
                for msg in out + machine.poll(now):
                    self._transport.send(msg)
        finally:
            self._inbox = None

    def _budget(self, count: int) -> float:
        s = self.settings
        return (s.retries + 1) * max(s.timeout_s, 1.0) * (count + 2)

    def _transfer(self, client: MissionClient, first: list[Message], count: int) -> None:
        self._run(client, first, self._budget(count))

    # -- listeners -----------------------------------------------------------
    def add_listener(self, callback: Callable[[Message], None]) -> None:
        """Call ``callback(msg)`` for every message received (from the reader thread).

        The callback must be quick and must not raise; it runs before any
        operation sees the message.
        """
        self._listeners = [*self._listeners, callback]

    def remove_listener(self, callback: Callable[[Message], None]) -> None:
        """Stop calling ``callback`` (no error if it was not registered)."""
        # == rather than is: a bound method is a new object at every access.
        self._listeners = [c for c in self._listeners if c != callback]

    def send(self, msg: Message) -> None:
        """Send one message on the link as it is (thread-safe)."""
        self._check_link()
        self._transport.send(msg)

    @property
    def connection(self) -> str:
        """The connection string this link was opened with."""
        return self._transport.connection

    @property
    def target(self) -> tuple[int, int] | None:
        """(system, component) of the autopilot heard on this link (None before its HEARTBEAT)."""
        return self._tracker.target

    # -- operations ----------------------------------------------------------
    def status(self) -> VehicleStatus:
        """Return the latest :class:`VehicleStatus` (never blocks)."""
        return self._tracker.snapshot(self._clock())

    def wait_heartbeat(self) -> VehicleStatus:
        """Block until an autopilot HEARTBEAT arrives (bounded); return the status."""
        self._target()
        return self.status()

    def home(self, wait_s: float = 1.0) -> Position | None:
        """The vehicle's home position; asked for (``MAV_CMD_REQUEST_MESSAGE``) when not heard.

        Returns None when the vehicle does not report one within ``wait_s``.
        """
        status = self.wait_heartbeat()
        if status.home is not None:
            return status.home
        with contextlib.suppress(BridgeError):
            self.command(MAV_CMD_REQUEST_MESSAGE, [MAVLINK_MSG_ID_HOME_POSITION], "HOME_POSITION")
        end = time.monotonic() + wait_s
        while status.home is None and time.monotonic() < end:
            time.sleep(0.05)
            status = self.status()
        return status.home

    def _settings_for(self, mission_type: int) -> TransferSettings:
        if mission_type == self.settings.mission_type:
            return self.settings
        return dataclasses.replace(self.settings, mission_type=mission_type)

    def download(self, mission_type: int = MAV_MISSION_TYPE_MISSION) -> list[MissionItem]:
        """Download the vehicle's mission (0), fence (1) or rally points (2), as it reports them."""
        with self._op_lock:
            return list(self._download(self._wait_ready(), mission_type).items)

    def _download(
        self, target: tuple[int, int], mission_type: int = MAV_MISSION_TYPE_MISSION
    ) -> TransferResult:
        client = MissionClient(*target, settings=self._settings_for(mission_type))
        self._transfer(client, client.download(self._clock()), 700)
        if client.error is not None:
            raise client.error
        assert client.result is not None
        return client.result

    def clear(self, mission_type: int = MAV_MISSION_TYPE_MISSION) -> None:
        """Clear the vehicle's mission (0), fence (1) or rally points (2)."""
        with self._op_lock:
            client = MissionClient(*self._wait_ready(), settings=self._settings_for(mission_type))
            self._transfer(client, client.clear(self._clock()), 0)
            if client.error is not None:
                raise client.error

    def set_current(self, seq: int) -> None:
        """Make ``seq`` the current mission item (done when MISSION_CURRENT reports it)."""
        with self._op_lock:
            client = MissionClient(*self._wait_ready(), settings=self.settings)
            self._transfer(client, client.set_current(seq, self._clock()), 0)
            if client.error is not None:
                raise client.error

    def upload(self, mission: Mission, fence: Fence | None = None) -> UploadReport:
        """Upload ``mission`` (and ``fence``), read back and verify item by item.

        With a ``fence`` the fence goes first (``mission_type`` 1), verified by
        its own read-back, then the mission; a failing fence upload raises
        before the mission is touched, so a vehicle never gets a new mission
        without the fence that came with it.

        Returns
        -------
        UploadReport
            Only for a verified upload; ``fence_items_sent`` /
            ``fence_verified`` say what the fence upload did (0 / None without
            a fence).

        Raises
        ------
        BridgeError
            The typed error of the vehicle's answer, a timeout, or
            :class:`~mavlink_bridge.errors.VerificationMismatchError` saying what
            differed.
        """
        with self._op_lock:
            start = self._clock()
            target = self._wait_ready()
            fence_report: UploadReport | None = None
            if fence is not None:
                fence_report = self._upload_items(
                    target, list(fence.items), MAV_MISSION_TYPE_FENCE, False, start
                )
            report = self._upload_items(
                target, list(mission.items), MAV_MISSION_TYPE_MISSION, mission.include_home, start
            )
            if fence_report is None:
                return report
            return dataclasses.replace(
                report,
                fence_items_sent=fence_report.items_sent,
                fence_verified=fence_report.verified,
                fence_opaque_id=fence_report.opaque_id,
            )

    def upload_fence(self, fence: Fence) -> UploadReport:
        """Upload only ``fence`` (``mission_type`` 1), read it back and verify it.

        The report's ``items_sent`` / ``verified`` and ``fence_items_sent`` /
        ``fence_verified`` both describe the fence.
        """
        with self._op_lock:
            start = self._clock()
            target = self._wait_ready()
            report = self._upload_items(
                target, list(fence.items), MAV_MISSION_TYPE_FENCE, False, start
            )
            return dataclasses.replace(
                report,
                fence_items_sent=report.items_sent,
                fence_verified=report.verified,
                fence_opaque_id=report.opaque_id,
            )

    def upload_rally(self, items: Sequence[MissionItem]) -> UploadReport:
        """Upload rally points (``mission_type`` 2, e.g. ``MAV_CMD_NAV_RALLY_POINT``), verified."""
        with self._op_lock:
            start = self._clock()
            target = self._wait_ready()
            return self._upload_items(target, list(items), MAV_MISSION_TYPE_RALLY, False, start)

    def _upload_items(
        self,
        target: tuple[int, int],
        items: list[MissionItem],
        mission_type: int,
        ignore_seq0: bool,
        start: float,
    ) -> UploadReport:
        settings = self._settings_for(mission_type)
        unconfirmed: BridgeError | None = None
        attempts, opaque_id, resends = 0, 0, 0
        while True:
            attempts += 1
            client = MissionClient(*target, settings=settings)
            self._transfer(client, client.upload(items, self._clock()), len(items))
            resends += client.resends
            if client.result is not None:
                opaque_id = client.result.opaque_id
                break
            error = client.error
            assert error is not None
            if isinstance(error, MissionNoSpaceError) and attempts <= self.settings.busy_retries:
                time.sleep(0.2)  # let the STATUSTEXT that follows the ACK arrive
                texts = " ".join(self._tracker.snapshot(0.0).status_texts)
                if self._tracker.booting() or "Only 0 items" in texts:
                    self._wait_ready()
                    continue
            # ArduPilot answers a resent last item with MISSION_ERROR once it
            # has completed the upload; a lost final ACK looks the same.  The
            # read-back decides.
            if client.all_items_sent and isinstance(error, (TransferTimeoutError, MissionError)):
                unconfirmed = error
                break
            raise error
        readback = self._verify_download(
            target, settle=unconfirmed is not None, mission_type=mission_type
        )
        diffs = compare_items(items, readback.items, ignore_seq0=ignore_seq0)
        if diffs:
            if unconfirmed is not None:
                diffs.insert(0, f"upload unconfirmed ({unconfirmed})")
            raise VerificationMismatchError(diffs)
        return UploadReport(
            items_sent=len(items),
            verified=True,
            opaque_id=opaque_id or readback.opaque_id,
            elapsed_s=self._clock() - start,
            ack_received=unconfirmed is None,
            attempts=attempts,
            resends=resends + readback.resends,
        )

    def _verify_download(
        self,
        target: tuple[int, int],
        *,
        settle: bool,
        mission_type: int = MAV_MISSION_TYPE_MISSION,
    ) -> TransferResult:
        # MISSION_ACK carries no sequence number: a late answer to a resent item
        # (e.g. ArduPilot's MISSION_ERROR) can land in the read-back.  Let such
        # stragglers pass first, and read once more if the read-back itself
        # failed -- reading is harmless, and only its items decide.
        if settle:
            self._run(
                _Idle(self._clock() + self.settings.timeout_s), [], self.settings.timeout_s + 1
            )
        try:
            return self._download(target, mission_type)
        except (MissionResultError, TransferTimeoutError):
            return self._download(target, mission_type)

    def command(self, command: int, params: Sequence[float], name: str = "") -> None:
        """Send one COMMAND_LONG and wait for ACCEPTED (bounded retries)."""
        with self._op_lock:
            self._command(self._wait_ready(), command, params, name)

    def _command(
        self, target: tuple[int, int], command: int, params: Sequence[float], name: str
    ) -> None:
        client = CommandClient(
            command,
            params,
            target_system=target[0],
            target_component=target[1],
            settings=self.settings,
            name=name,
        )
        self._run(client, client.start(self._clock()), self._budget(0))
        if client.error is not None:
            raise client.error

    def start(
        self,
        *,
        arm: bool = True,
        arm_timeout_s: float = 120.0,
        on_refusal: Callable[[str], None] | None = None,
    ) -> VehicleStatus:
        """Arm and start the uploaded mission.

        ArduPilot (Copter) arms in GUIDED and switches to AUTO itself on
        ``MAV_CMD_MISSION_START``, so the mode is first set to GUIDED; PX4 is
        armed and started directly.  Reached items are reset.

        A vehicle that is not ready yet (still booting, or refusing to arm
        while its EKF settles, as ArduCopter does for about 40 s after boot)
        is waited for, up to ``arm_timeout_s``: the arm command is repeated
        every :data:`ARM_RETRY_S` and each STATUSTEXT reason the vehicle gives
        is passed to ``on_refusal``.

        Raises
        ------
        VehicleRefusedError
            Still refusing after ``arm_timeout_s``; the message ends with the
            vehicle's last reason, ``reasons`` holds them all.
        """
        with self._op_lock:
            target = self._target()
            if self._tracker.booting():
                # ArduCopter's end of boot sets its initial mode again: a mode
                # asked for before that is lost, so nothing is asked until then.
                if on_refusal is not None:
                    on_refusal("vehicle still booting (HEARTBEAT system_status BOOT)")
                if not self._wait_for(lambda: not self._tracker.booting(), arm_timeout_s):
                    raise VehicleRefusedError(
                        f"vehicle still in MAV_STATE_BOOT after {arm_timeout_s:g} s",
                        list(self.status().status_texts),
                    )
            status = self.status()
            if status.autopilot == "ardupilot":
                self._guided_until_confirmed(target)
            self._tracker.reset_progress()
            if arm and not status.armed:
                self._arm_when_ready(target, arm_timeout_s, on_refusal)
            self._command(target, MAV_CMD_MISSION_START, [0, 0], "MISSION_START")
            return self.status()

    def _guided_until_confirmed(self, target: tuple[int, int]) -> None:
        """GUIDED, until a HEARTBEAT says so (a mode change before arming is no override)."""
        for _ in range(MODE_ATTEMPTS):
            self._command(
                target,
                MAV_CMD_DO_SET_MODE,
                [MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_MODE_GUIDED],
                "SET_MODE GUIDED",
            )
            if self._wait_for(lambda: self.status().mode == "GUIDED", MODE_CONFIRM_S):
                return
        raise VehicleRefusedError(
            f"vehicle did not stay in GUIDED after {MODE_ATTEMPTS} accepted SET_MODE "
            f"(mode {self.status().mode})",
            list(self.status().status_texts),
            MAV_CMD_DO_SET_MODE,
        )

    def _texts_after(self, count: int) -> bool:
        return self._tracker.texts_received > count

    def _arm_when_ready(
        self,
        target: tuple[int, int],
        timeout_s: float,
        on_refusal: Callable[[str], None] | None,
    ) -> None:
        end = self._clock() + timeout_s
        reasons: list[str] = []
        while True:
            seen = self._tracker.texts_received
            try:
                self._command(target, MAV_CMD_COMPONENT_ARM_DISARM, [1], "ARM")
                return
            except CommandFailedError as exc:
                # The reason follows (or precedes) the refusal by a few ms.
                self._wait_for(functools.partial(self._texts_after, seen), 0.3)
                new = self._tracker.texts_since(seen)
                for text in new:
                    if on_refusal is not None:
                        on_refusal(text)
                reasons += new
                if self._clock() + ARM_RETRY_S > end:
                    last = f": {reasons[-1]}" if reasons else " (the vehicle gave no reason)"
                    raise VehicleRefusedError(
                        f"vehicle not armable within {timeout_s:g} s: {exc}{last}",
                        reasons,
                        exc.command,
                        exc.result,
                    ) from exc
            self._wait_for(lambda: False, ARM_RETRY_S)

    def wait_reached(
        self, seq: int, timeout_s: float, on_status: Callable[[VehicleStatus], None] | None = None
    ) -> VehicleStatus:
        """Block until MISSION_ITEM_REACHED for ``seq`` (bounded by ``timeout_s``).

        ``on_status`` is called with each new snapshot (about 10 Hz).
        """
        end = self._clock() + timeout_s
        while True:
            self._check_link()
            status = self.status()
            if on_status is not None:
                on_status(status)
            if seq in status.reached_items:
                return status
            if self._clock() > end:
                raise TransferTimeoutError(f"item {seq} not reached within {timeout_s:g} s")
            with self._heard:
                self._heard.wait(0.1)

    def close(self) -> None:
        """Stop the reader thread and close the socket (idempotent)."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._transport.close()

    def __enter__(self) -> VehicleLink:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
