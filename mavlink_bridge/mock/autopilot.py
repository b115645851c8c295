"""A mock autopilot speaking real MAVLink 2 over loopback TCP or UDP.

It runs the vehicle side of :mod:`mavlink_bridge.mission.protocol` (the same module
the ground side uses) with ArduPilot's behaviour by default or PX4's, flies
missions with :class:`~mavlink_bridge.mock.vehicle.VehicleSim`, and puts every
message through :class:`~mavlink_bridge.mock.faults.FaultyPipe` in both
directions.  One background thread does everything; the public methods are
safe to call from other threads.
"""

from __future__ import annotations

import contextlib
import math
import random
import re
import selectors
import socket
import threading
import time
from collections.abc import Hashable
from types import TracebackType
from typing import Any

from mavlink_bridge.codec import Codec, Message, mavlink
from mavlink_bridge.encoding import MissionItem, Origin
from mavlink_bridge.errors import BridgeInputError, LinkError
from mavlink_bridge.fence.items import MAV_MISSION_TYPE_RALLY, PX4_MAX_FENCE_ITEMS
from mavlink_bridge.mission.protocol import MissionServer, ServerConfig
from mavlink_bridge.mock import guided
from mavlink_bridge.mock.faults import FaultConfig, FaultyPipe
from mavlink_bridge.mock.geofence import FenceMonitor
from mavlink_bridge.mock.params import ParamTable, VehicleParams
from mavlink_bridge.mock.vehicle import (
    ACCELERATION_M_S2,
    COPTER_MODES,
    MAX_SPEED_M_S,
    PX4_MODES,
    SIM_STEP_S,
    VehicleSim,
)

DEFAULT_HOME = Origin(47.397742, 8.545594, 488.0)
TICK_S = 0.005
TARGET_ECHO = ("on_request", "never", "refused")
TARGET_ID = guided.POSITION_TARGET_GLOBAL_INT_ID
_LISTEN = re.compile(r"^(tcp|udp|tcpin|udpin|udpout):([^:]+):(\d{1,5})$")


class _Peer:
    """One connected ground station: its socket/address, parser and fault pipes."""

    def __init__(
        self, sock: socket.socket | None, addr: Any, faults: FaultConfig, rng: random.Random
    ) -> None:
        self.sock, self.addr = sock, addr
        self.codec = Codec(1, 1)
        self.inbound: FaultyPipe[Message] = FaultyPipe(faults, rng)
        self.outbound: FaultyPipe[bytes] = FaultyPipe(faults, rng)
        # Streams this link asked for (ArduPilot keeps them per link):
        # message id -> interval in vehicle seconds (inf: off), and when each last went.
        self.intervals: dict[int, float] = {}
        self.last_sent: dict[int, float] = {}


class MockAutopilot:
    """A loopback MAVLink autopilot for tests and demos.

    Parameters
    ----------
    listen : str
        ``tcp:HOST:PORT`` (TCP server, any number of clients),
        ``udp:HOST:PORT`` (answers whoever sends to it) or ``udpout:HOST:PORT``
        (sends to a ground station listening there with ``udpin:``, like
        SITL's ``--out``).  Port 0 picks a free port; read it from :attr:`port`
        after :meth:`start`.  :attr:`connection` is what the ground side uses.
    flavor : {"ardupilot", "px4"}
        ArduPilot (MISSION_REQUEST, home at seq 0, storage rewrites, BOOT then
        STANDBY) or PX4 (MISSION_REQUEST_INT, items kept as sent).
    speedup : float
        Vehicle clock rate relative to the wall clock (flight only).
    faults : FaultConfig, optional
    boot_time_s : float
        Wall seconds in ``MAV_STATE_BOOT`` from the first client's
        connection, as SITL waits for its first client before it boots (1 s
        by default; ArduCopter SITL boots in about 1.4 s).  Missions are refused
        with NO_SPACE and arming with a reason meanwhile; a mode command is
        accepted, but ArduPilot's end of boot sets the initial mode
        (STABILIZE) again and says "ArduPilot Ready", as ArduCopter does.
    home : Origin, optional
    capacity : int
        Largest mission accepted.
    rerequest_interval_s, upload_timeout_s : float
        The vehicle side's re-request period and upload give-up time.
    telemetry_hz : float
        GLOBAL_POSITION_INT rate (wall clock) on a link until that link's
        SET_MESSAGE_INTERVAL sets one (in vehicle time, so it scales with
        ``speedup``).  POSITION_TARGET_GLOBAL_INT (the guided target, ArduPilot
        only) goes only to a link that asked for it, by SET_MESSAGE_INTERVAL
        or REQUEST_DATA_STREAM of its group (EXTENDED_STATUS), at that rate.
    system_id : int
    max_speed_mps, acceleration_mps2 : float
        The vehicle's speed cap (DO_CHANGE_SPEED above it is capped) and the
        acceleration of guided legs (WPNAV_ACCEL, 2.5 m/s^2).
    wpnav_speed_mps, jerk_mps3, angle_max_deg, guid_options
        The other guided parameters: WPNAV_SPEED (10 m/s, the speed GUIDED
        starts with), PSC_JERK_XY (5 m/s^3), ANGLE_MAX (45 degrees) and
        GUID_OPTIONS (0).
    param_names : {"4.6", "4.7", "px4", "none"}, optional
        How the parameters are spelt to PARAM_REQUEST_READ / PARAM_SET
        (:data:`mavlink_bridge.mock.params.SPELLINGS`): ArduCopter up to 4.6
        (the ardupilot default), 4.7+ (WP_SPD, WP_ACC, PSC_NE_JERK,
        ATC_ANGLE_MAX), PX4 (the px4 default), or no parameters at all.
    ekf_settle_s : float
        Seconds after boot during which arming is still refused ("Arm: Need
        Position Estimate") although the vehicle reports STANDBY, as
        ArduCopter SITL does for about 40 s while its EKF settles.
    target_echo : {"on_request", "never", "refused"}
        POSITION_TARGET_GLOBAL_INT: streamed to a link that asks (ArduCopter),
        never streamed although the request is accepted, or the request
        refused with MAV_RESULT_DENIED (a vehicle without the echo).
    fence_capacity, rally_capacity : int or None
        Largest fence / rally upload accepted (beyond it NO_SPACE).  The fence
        default is a knob, not a measured board limit: 255 items for
        ArduPilot, PX4's 64 for PX4.

    Notes
    -----
    Fence (``mission_type`` 1) and rally points (2) are stored by their own
    :class:`~mavlink_bridge.mission.protocol.MissionServer` each, apart from the
    mission; while a fence is stored the vehicle checks its path against it
    (:class:`~mavlink_bridge.mock.geofence.FenceMonitor`) and sends
    ``FENCE_STATUS`` at 1 Hz and at once when the breach status changes.
    """

    def __init__(
        self,
        listen: str = "tcp:127.0.0.1:5760",
        flavor: str = "ardupilot",
        speedup: float = 1.0,
        faults: FaultConfig | None = None,
        boot_time_s: float = 1.0,
        *,
        home: Origin = DEFAULT_HOME,
        capacity: int = 700,
        rerequest_interval_s: float = 1.0,
        upload_timeout_s: float = 8.0,
        telemetry_hz: float = 10.0,
        system_id: int = 1,
        max_speed_mps: float = MAX_SPEED_M_S,
        acceleration_mps2: float = ACCELERATION_M_S2,
        ekf_settle_s: float = 0.0,
        fence_capacity: int | None = None,
        rally_capacity: int = 100,
        target_echo: str = "on_request",
        wpnav_speed_mps: float = 10.0,
        jerk_mps3: float = 5.0,
        angle_max_deg: float = 45.0,
        guid_options: int = 0,
        param_names: str | None = None,
    ) -> None:
        match = _LISTEN.match(listen)
        if match is None:
            raise BridgeInputError(
                "listen",
                f"expected tcp:HOST:PORT, udp:HOST:PORT or udpout:HOST:PORT, got {listen!r}",
            )
        if not speedup > 0:
            raise BridgeInputError("speedup", f"must be > 0, got {speedup!r}")
        if target_echo not in TARGET_ECHO:
            raise BridgeInputError(
                "target_echo", f"must be one of {', '.join(TARGET_ECHO)}, got {target_echo!r}"
            )
        self.target_echo = target_echo
        if boot_time_s < 0:
            raise BridgeInputError("boot_time_s", f"must be >= 0, got {boot_time_s!r}")
        for store, size in (("fence_capacity", fence_capacity), ("rally_capacity", rally_capacity)):
            if size is not None and size < 0:
                raise BridgeInputError(store, f"must be >= 0, got {size!r}")
        # udpout: the vehicle sends to a ground station listening there (SITL's --out).
        self.scheme = {"tcpin": "tcp", "udpin": "udp"}.get(match.group(1), match.group(1))
        self.host, self.port = match.group(2), int(match.group(3))
        self.flavor, self.speedup, self.boot_time_s = flavor, float(speedup), float(boot_time_s)
        self.faults = faults or FaultConfig()
        self.telemetry_period_s = 1.0 / telemetry_hz
        self.system_id = system_id
        config = ServerConfig.for_flavor(
            flavor,
            capacity=capacity,
            rerequest_interval_s=rerequest_interval_s,
            upload_timeout_s=upload_timeout_s,
        )
        for name, value in (
            ("max_speed_mps", max_speed_mps),
            ("acceleration_mps2", acceleration_mps2),
        ):
            if not value > 0:
                raise BridgeInputError(name, f"must be > 0, got {value!r}")
        if not ekf_settle_s >= 0:
            raise BridgeInputError("ekf_settle_s", f"must be >= 0, got {ekf_settle_s!r}")
        self.ekf_settle_s = float(ekf_settle_s)
        try:
            values = VehicleParams(
                wpnav_speed_mps, acceleration_mps2, jerk_mps3, angle_max_deg, guid_options
            )
        except BridgeInputError as exc:
            field = {"speed_mps": "wpnav_speed_mps", "accel_mps2": "acceleration_mps2"}
            raise BridgeInputError(field.get(exc.field, exc.field), exc.message) from None
        self.params = ParamTable(values, param_names or ("px4" if flavor == "px4" else "4.6"))
        self.sim = VehicleSim(flavor, home, max_speed_mps=max_speed_mps, params=self.params.values)
        self.server = MissionServer(config, self.sim.home_item)
        self.server.error_ack = self.faults.error_ack
        self.server.on_item = self._on_item
        self.server.on_mission_changed = lambda: self.sim.mission_changed(self.server.items)
        self._init_fence_and_rally(
            flavor,
            home,
            fence_capacity,
            rally_capacity,
            rerequest_interval_s=rerequest_interval_s,
            upload_timeout_s=upload_timeout_s,
        )
        self._rng = random.Random(self.faults.seed)
        self._codec = Codec(system_id, 1)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sock: socket.socket | None = None
        self._peers: dict[Hashable, _Peer] = {}
        self._silent = False
        self._silent_until: float | None = None
        self._targets: list[dict[str, Any]] = []
        self._greet = False
        self._retired = {"dropped": 0, "duplicated": 0, "reordered": 0}
        self.received_messages = 0

    # -- public API --------------------------------------------------------------
    @property
    def connection(self) -> str:
        """The string a ground station connects with (``tcp:`` or ``udpout:``)."""
        kind = {"tcp": "tcp", "udp": "udpout", "udpout": "udpin"}[self.scheme]
        return f"{kind}:{self.host}:{self.port}"

    @property
    def mavsdk_url(self) -> str:
        """The same, as a MAVSDK connection URL."""
        kind = {"tcp": "tcpout", "udp": "udpout", "udpout": "udpin"}[self.scheme]
        return f"{kind}://{self.host}:{self.port}"

    def start(self) -> MockAutopilot:
        """Bind the socket (so :attr:`port` is known) and start the background thread."""
        if self._thread is not None:
            return self
        kind = socket.SOCK_STREAM if self.scheme == "tcp" else socket.SOCK_DGRAM
        sock = socket.socket(socket.AF_INET, kind)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((self.host, 0 if self.scheme == "udpout" else self.port))
        except OSError as exc:
            sock.close()
            raise LinkError(
                f"mock autopilot cannot listen on {self.host}:{self.port}: {exc}"
            ) from exc
        if self.scheme == "tcp":
            sock.listen(8)
        sock.setblocking(False)
        if self.scheme == "udpout":
            peer = (self.host, self.port)
            self._peers[("udp", peer)] = _Peer(None, peer, self.faults, self._rng)
        else:
            self.port = sock.getsockname()[1]
        self._sock = sock
        self._thread = threading.Thread(target=self._loop, name="mock-autopilot", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close every socket (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for peer in list(self._peers.values()):
            self._drop_peer(peer)
        if self._sock is not None:
            self._sock.close()

    def __enter__(self) -> MockAutopilot:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def go_silent(self, duration_s: float | None = None) -> None:
        """Stop sending and answering anything (the vehicle vanished).

        With ``duration_s`` (wall seconds) the link comes back by itself
        after that long; otherwise :meth:`resume` ends it.  The vehicle goes
        on flying meanwhile.
        """
        with self._lock:
            self._silent = True
            self._silent_until = None if duration_s is None else time.monotonic() + duration_s

    def resume(self) -> None:
        """End :meth:`go_silent`."""
        with self._lock:
            self._silent, self._silent_until = False, None

    def switch_mode(self, mode: str) -> None:
        """Change the flight mode now, as a pilot's switch or another GCS would.

        Parameters
        ----------
        mode : str
            A mode name of the flavour (ArduPilot ``"LOITER"``, ``"RTL"``,
            ``"LAND"``, ``"GUIDED"``, ...; PX4 ``"AUTO.LOITER"``, ``"POSCTL"``...).

        Raises
        ------
        BridgeInputError
            Unknown mode name.
        """
        table = COPTER_MODES if self.flavor == "ardupilot" else PX4_MODES
        if mode not in table:
            raise BridgeInputError("mode", f"must be one of {', '.join(table)}, got {mode!r}")
        with self._lock:
            self.sim.set_mode_name(mode)

    def state(self) -> dict[str, Any]:
        """The vehicle as the mock sees it: mode, armed, east/north/up metres, speed.

        ``accel_en_mps2`` is the horizontal acceleration of the guided
        position control (east, north).
        """
        with self._lock:
            sim = self.sim
            return {
                "mode": sim.mode,
                "armed": sim.armed,
                "enu_m": tuple(sim.enu),
                "ground_speed_mps": sim.ground_speed_mps,
                "velocity_enu_mps": tuple(sim.velocity_mps),
                "accel_en_mps2": tuple(sim.accel_en),
                "guided_speed_mps": sim.guided_speed_mps,
                "time_s": sim.time_s,
            }

    def targets_received(self) -> list[dict[str, Any]]:
        """Every SET_POSITION_TARGET_GLOBAL_INT / DO_REPOSITION received, oldest first.

        Each: ``received_monotonic`` (``time.monotonic()`` on arrival),
        ``kind``, ``frame``, ``type_mask``, ``lat_e7``, ``lon_e7``, ``z``,
        ``accepted`` (False when ignored, e.g. outside GUIDED), ``mode``, and
        the vehicle then: ``time_s`` (its clock), ``enu_m`` and
        ``velocity_enu_mps`` (just before the target took effect).
        """
        with self._lock:
            return [dict(t) for t in self._targets]

    def mission(self) -> list[MissionItem]:
        """The mission as stored (before home substitution)."""
        with self._lock:
            return list(self.server.items)

    def fence(self) -> list[MissionItem]:
        """The stored fence items (``mission_type`` 1), as a download reports them."""
        with self._lock:
            return list(self.fence_server.items)

    def rally(self) -> list[MissionItem]:
        """The stored rally points (``mission_type`` 2)."""
        with self._lock:
            return list(self.rally_server.items)

    def fence_status(self) -> dict[str, Any]:
        """What FENCE_STATUS reports, plus where each breach began (vehicle frame)."""
        with self._lock:
            monitor = self.fence_monitor
            return {
                "active": monitor.active,
                "breach_status": int(monitor.breached),
                "breach_count": monitor.breach_count,
                "breach_time_s": monitor.breach_time_s,
                "breaches": [(b.time_s, b.east_m, b.north_m) for b in monitor.breaches],
            }

    def fault_counts(self) -> dict[str, int]:
        """Messages dropped / duplicated / reordered so far, both directions."""
        with self._lock:
            pipes = [p for peer in self._peers.values() for p in (peer.inbound, peer.outbound)]
            return {
                name: self._retired[name] + sum(getattr(p, name) for p in pipes)
                for name in self._retired
            }

    # -- internals ---------------------------------------------------------------
    def _init_fence_and_rally(
        self,
        flavor: str,
        home: Origin,
        fence_capacity: int | None,
        rally_capacity: int,
        **timing: float,
    ) -> None:
        if fence_capacity is None:
            fence_capacity = PX4_MAX_FENCE_ITEMS if flavor == "px4" else 255
        self.fence_monitor = FenceMonitor(home)
        self.fence_server = MissionServer(
            ServerConfig.fence_for_flavor(flavor, capacity=fence_capacity, **timing),
            self.sim.home_item,
        )
        self.fence_server.on_mission_changed = lambda: self.fence_monitor.load(
            self.fence_server.items
        )
        self.rally_server = MissionServer(
            ServerConfig.for_flavor(
                flavor,
                mission_type=MAV_MISSION_TYPE_RALLY,
                home_at_seq0=False,
                store=None,
                capacity=rally_capacity,
                **timing,
            ),
            self.sim.home_item,
        )

    def _servers(self) -> tuple[MissionServer, ...]:
        return (self.server, self.fence_server, self.rally_server)

    def _step_sim(self, dt_s: float) -> None:
        """Advance the vehicle; with a fence, in 10 ms steps, each chord checked."""
        if not self.fence_monitor.active:
            self.sim.step(dt_s)
            return
        left = dt_s
        while left > 1e-12:
            step = min(SIM_STEP_S, left)
            before = (self.sim.enu[0], self.sim.enu[1])
            self.sim.step(step)
            after = (self.sim.enu[0], self.sim.enu[1])
            self.fence_monitor.update(before, after, self.sim.time_s, self.sim.armed)
            left -= step

    def _on_item(self, seq: int) -> None:
        limit = self.faults.silent_after_items
        if limit is not None and seq + 1 >= limit:
            self._silent = True

    def _emit(self, out: list[tuple[Hashable, Message]], now: float) -> None:
        for link, msg in out:
            data = self._codec.pack(msg)
            peers = (
                self._peers.values()
                if link is None
                else [p for k, p in self._peers.items() if k == link]
            )
            for peer in list(peers):
                if not self._silent:
                    self._write(peer, peer.outbound.push(data, now))

    def _write(self, peer: _Peer, chunks: list[bytes]) -> None:
        for data in chunks:
            try:
                if peer.sock is not None:
                    peer.sock.send(data)
                elif self._sock is not None:
                    self._sock.sendto(data, peer.addr)
            except OSError:
                self._drop_peer(peer)
                return

    def _drop_peer(self, peer: _Peer) -> None:
        for pipe in (peer.inbound, peer.outbound):
            for name in self._retired:
                self._retired[name] += getattr(pipe, name)
        for key, value in list(self._peers.items()):
            if value is peer:
                del self._peers[key]
        if peer.sock is not None:
            with contextlib.suppress(OSError, KeyError, ValueError, RuntimeError, AttributeError):
                self._selector.unregister(peer.sock)
            peer.sock.close()

    def _handle(self, msg: Message, link: Hashable, now: float) -> list[tuple[Hashable, Message]]:
        self.received_messages += 1
        if getattr(msg, "target_system", 0) not in (0, self.system_id):
            return []
        kind = msg.get_type()
        peer = self._peers.get(link)
        if kind == "REQUEST_DATA_STREAM":
            if peer is not None:
                _request_stream(peer.intervals, msg)
            return []
        if (
            kind in ("COMMAND_LONG", "COMMAND_INT")
            and int(msg.command) == guided.MAV_CMD_SET_MESSAGE_INTERVAL
            and peer is not None
        ):
            if self.target_echo == "refused" and int(msg.param1) == TARGET_ID:
                return [(link, mavlink.MAVLink_command_ack_message(int(msg.command), 2))]
            return [(link, m) for m in guided.message_interval(peer.intervals, msg)]
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            command = int(msg.command)
            out = (
                guided.command(self.sim, msg)
                if command in guided.COMMANDS
                else self.sim.command(msg)
            )
            if kind == "COMMAND_INT" and command == guided.MAV_CMD_DO_REPOSITION:
                self._log_target(msg, "DO_REPOSITION", now, int(out[-1].result) == 0)
            return [(link, m) for m in out]
        if kind == "SET_POSITION_TARGET_GLOBAL_INT":
            self._log_target(msg, kind, now, guided.position_target(self.sim, msg))
            return []
        if kind == "SET_MODE":
            self.sim.set_mode(int(msg.custom_mode))
            return []
        if kind == "PARAM_REQUEST_READ":
            return [(link, m) for m in self.params.read(msg)]
        if kind == "PARAM_REQUEST_LIST":
            return [(link, m) for m in self.params.read_all()]
        if kind == "PARAM_SET":
            return [(None, m) for m in self.params.set(msg)]  # ArduPilot tells every link
        if kind == "MISSION_SET_CURRENT":
            self.sim.set_current(int(msg.seq))
            return [(None, self.sim.mission_current_msg())]
        # Each server answers only its own mission_type.
        return [out for server in self._servers() for out in server.receive(msg, now, link)]

    def _log_target(self, msg: Message, kind: str, now: float, accepted: bool) -> None:
        is_int = kind == "DO_REPOSITION"
        self._targets.append(
            {
                "received_monotonic": now,
                "kind": kind,
                "frame": int(msg.frame if is_int else msg.coordinate_frame),
                "type_mask": None if is_int else int(msg.type_mask),
                "lat_e7": int(msg.x if is_int else msg.lat_int),
                "lon_e7": int(msg.y if is_int else msg.lon_int),
                "z": float(msg.z if is_int else msg.alt),
                "accepted": accepted,
                "mode": self.sim.mode,
                "time_s": self.sim.time_s,
                "enu_m": tuple(self.sim.enu),
                "velocity_enu_mps": tuple(self.sim.velocity_mps),
            }
        )

    def _receive(self, key: selectors.SelectorKey, now: float) -> list[tuple[Hashable, Message]]:
        sock = key.fileobj
        assert isinstance(sock, socket.socket)
        if sock is self._sock and self.scheme == "tcp":
            conn, addr = sock.accept()
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._peers[("tcp", conn.fileno(), addr)] = _Peer(conn, addr, self.faults, self._rng)
            self._selector.register(conn, selectors.EVENT_READ, ("tcp", conn.fileno(), addr))
            self._greet = True  # announce ourselves now rather than at the next 1 Hz beat
            return []
        try:
            if self.scheme == "tcp":
                link: Hashable = key.data
                data = sock.recv(65536)
                if not data:
                    self._drop_peer(self._peers[link])
                    return []
            else:
                data, addr = sock.recvfrom(65536)
                link = ("udp", addr)
                if link not in self._peers:
                    self._peers[link] = _Peer(None, addr, self.faults, self._rng)
                    self._greet = True
        except (OSError, KeyError):
            return []
        peer = self._peers[link]
        out: list[tuple[Hashable, Message]] = []
        for msg in peer.codec.feed(data):
            for due in peer.inbound.push(msg, now):
                if not self._silent:
                    out += self._handle(due, link, now)
        return out

    def _period_s(self, peer: _Peer, message_id: int, default_s: float) -> float:
        """Wall seconds between two ``message_id`` on ``peer`` (inf: not sent)."""
        interval = peer.intervals.get(message_id)
        if interval is None:
            return default_s
        return interval / self.speedup

    def _streams(self, now: float) -> list[tuple[Hashable, Message]]:
        """Each link's streams at the rate it asked: positions, the guided target."""
        out: list[tuple[Hashable, Message]] = []
        sim = self.sim
        # ArduCopter streams its guided target (if asked); PX4 has no such echo.
        echo = (
            self.target_echo == "on_request"
            and sim.flavor == "ardupilot"
            and sim.mode == "GUIDED"
            and sim.guided_target is not None
        )
        for link, peer in self._peers.items():
            for message_id, default_s, wanted in (
                (guided.GLOBAL_POSITION_INT_ID, self.telemetry_period_s, True),
                (guided.POSITION_TARGET_GLOBAL_INT_ID, math.inf, echo),
            ):
                period = self._period_s(peer, message_id, default_s)
                last = peer.last_sent.get(message_id, now - period)
                if not wanted or not math.isfinite(period) or now < last + period:
                    continue
                position = message_id == guided.GLOBAL_POSITION_INT_ID
                msg = sim.position_msg() if position else guided.target_echo(sim)
                out.append((link, msg))
                # Keep the asked rate on average (the loop ticks every TICK_S).
                peer.last_sent[message_id] = max(last + period, now - period)
        return out

    def _end_boot(self) -> list[tuple[Hashable, Message]]:
        """ArduCopter's end of boot: the initial mode is set again, whatever was asked."""
        if self.flavor != "ardupilot":
            return []
        self.sim.set_mode_name("STABILIZE")
        return [(None, guided.statustext("ArduPilot Ready", guided.MAV_SEVERITY_INFO))]

    def _loop(self) -> None:
        assert self._sock is not None
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._sock, selectors.EVENT_READ, None)
        start = last = time.monotonic()
        powered: float | None = None
        next_heartbeat = next_current = next_home = next_fence = start
        last_state: tuple[bool, bool, str] | None = None
        was_booting = self.boot_time_s > 0
        try:
            while not self._stop.is_set():
                events = self._selector.select(timeout=TICK_S)
                with self._lock:
                    now = time.monotonic()
                    if self._silent_until is not None and now >= self._silent_until:
                        self._silent, self._silent_until = False, None
                    if powered is None and self._peers:
                        powered = now  # SITL boots when its first client connects
                    since = -1.0 if powered is None else now - powered
                    booting = self.boot_time_s > 0 and not since >= self.boot_time_s
                    self.sim.booted = not booting
                    settle = self.boot_time_s + self.ekf_settle_s
                    self.sim.armable = settle == 0 or since >= settle
                    for server in self._servers():
                        server.ready = not booting
                    # The vehicle is brought to `now` before the messages that
                    # arrived are handled: a new target acts from its arrival on.
                    self._step_sim((now - last) * self.speedup)
                    last = now
                    out: list[tuple[Hashable, Message]] = []
                    if was_booting and not booting:
                        out += self._end_boot()
                    was_booting = booting
                    for key, _ in events:
                        out += self._receive(key, now)
                    for link, peer in list(self._peers.items()):
                        for due in peer.inbound.due(now):
                            if not self._silent:
                                out += self._handle(due, link, now)
                        self._write(peer, [] if self._silent else peer.outbound.due(now))
                    for server in self._servers():
                        out += server.poll(now)
                    if self.fence_monitor.active and (
                        now >= next_fence or self.fence_monitor.changed
                    ):
                        out.append((None, self.fence_monitor.status_msg()))
                        next_fence = now + 1.0
                    out += [(None, m) for m in self.sim.outbox]
                    self.sim.outbox.clear()
                    state = (booting, self.sim.armed, self.sim.mode)
                    if now >= next_heartbeat or state != last_state or self._greet:
                        self._greet = False
                        # 1 Hz, and at once on a mode or arming change.
                        out.append((None, self.sim.heartbeat(booting)))
                        next_heartbeat, last_state = now + 1.0, state
                    # Re-evaluated every tick so a new SET_MESSAGE_INTERVAL applies at once.
                    out += self._streams(now)
                    if now >= next_current or self.sim.current_changed:
                        out.append((None, self.sim.mission_current_msg()))
                        self.sim.current_changed = False
                        next_current = now + 1.0
                    if not booting and now >= next_home:
                        out.append((None, self.sim.home_msg()))
                        next_home = now + 5.0
                    self._emit(out, now)
        finally:
            self._selector.close()


# REQUEST_DATA_STREAM groups (ArduCopter's) of the messages the mock streams.
MAV_DATA_STREAM_ALL, MAV_DATA_STREAM_EXTENDED_STATUS, MAV_DATA_STREAM_POSITION = 0, 2, 6
_STREAM_GROUPS = {
    MAV_DATA_STREAM_EXTENDED_STATUS: (guided.POSITION_TARGET_GLOBAL_INT_ID,),
    MAV_DATA_STREAM_POSITION: (guided.GLOBAL_POSITION_INT_ID,),
}


def _request_stream(intervals_s: dict[int, float], msg: Message) -> None:
    """REQUEST_DATA_STREAM: a group's messages at ``req_message_rate`` Hz, or off."""
    stream, rate = int(msg.req_stream_id), float(msg.req_message_rate)
    if stream == MAV_DATA_STREAM_ALL:
        ids = tuple(i for group in _STREAM_GROUPS.values() for i in group)
    else:
        ids = _STREAM_GROUPS.get(stream, ())
    for message_id in ids:
        on = int(msg.start_stop) != 0 and rate > 0
        intervals_s[message_id] = 1.0 / rate if on else math.inf
