"""Thin MAVLink 2 transport over pymavlink connection strings.

Accepted connection strings: ``tcp:HOST:PORT`` (connect to a TCP server, e.g.
SITL's 5760), ``udpin:HOST:PORT`` (listen; the vehicle sends to us) and
``udpout:HOST:PORT`` (send to a vehicle listening there).  The protocol logic
is elsewhere (:mod:`mavlink_bridge.mission.protocol`); this only moves messages.
"""

from __future__ import annotations

import contextlib
import os
import re
import threading
from typing import Any

from pymavlink import mavutil

from mavlink_bridge.codec import Message
from mavlink_bridge.errors import BridgeInputError, LinkError

_CONNECTION = re.compile(r"^(tcp|udpin|udpout):([^:]+):(\d{1,5})$")


def parse_connection(connection: str) -> tuple[str, str, int]:
    """Split ``scheme:host:port``; raise :class:`BridgeInputError` naming ``connection``."""
    match = _CONNECTION.match(connection.strip()) if isinstance(connection, str) else None
    if match is None:
        raise BridgeInputError(
            "connection",
            f"expected tcp:HOST:PORT, udpin:HOST:PORT or udpout:HOST:PORT, got {connection!r}",
        )
    port = int(match.group(3))
    if not 0 < port < 65536:
        raise BridgeInputError("connection", f"port out of range in {connection!r}")
    return match.group(1), match.group(2), port


class MavlinkTransport:
    """One pymavlink connection speaking MAVLink 2 with the ardupilotmega dialect.

    Parameters
    ----------
    connection : str
        See the module docstring.
    system_id, component_id : int
        Our own address on the link.

    Raises
    ------
    BridgeInputError
        Malformed connection string.
    LinkError
        The socket could not be opened.
    """

    def __init__(self, connection: str, system_id: int = 255, component_id: int = 190) -> None:
        parse_connection(connection)
        # pymavlink picks the v1/v2 dialect from this variable at connection time.
        os.environ["MAVLINK20"] = "1"
        self.connection = connection
        self._send_lock = threading.Lock()
        self._closed = False
        try:
            # retries=0: one connect attempt, no "sleeping" prints on stdout.
            conn: Any = mavutil.mavlink_connection(
                connection,
                source_system=system_id,
                source_component=component_id,
                dialect="ardupilotmega",
                autoreconnect=False,
                retries=0,
                reconnect_delay=0.1,
                robust_parsing=True,
            )
        except OSError as exc:
            raise LinkError(f"cannot open {connection}: {exc}") from exc
        self._conn = conn
        # pymavlink reacts to a closed TCP peer by printing and retrying forever;
        # make it an error the caller sees instead.
        conn.handle_eof = self._on_eof
        conn.handle_disconnect = self._on_eof

    def _on_eof(self) -> None:
        self._closed = True
        raise LinkError(f"{self.connection}: connection closed by the peer")

    @property
    def closed(self) -> bool:
        """True once the peer closed the connection or :meth:`close` ran."""
        return self._closed

    def send(self, msg: Message) -> None:
        """Pack and send one message (thread-safe)."""
        if self._closed:
            raise LinkError(f"{self.connection}: link is closed")
        with self._send_lock:
            try:
                self._conn.mav.send(msg)
            except OSError as exc:
                raise LinkError(f"{self.connection}: send failed: {exc}") from exc

    def recv(self, timeout_s: float) -> Message | None:
        """Return the next message, or None after ``timeout_s`` without one."""
        if self._closed:
            raise LinkError(f"{self.connection}: link is closed")
        try:
            msg = self._conn.recv_match(blocking=True, timeout=max(timeout_s, 0.0))
        except OSError as exc:
            self._closed = True
            raise LinkError(f"{self.connection}: receive failed: {exc}") from exc
        if msg is None or msg.get_type() == "BAD_DATA":
            return None
        return msg

    def close(self) -> None:
        """Close the socket (idempotent)."""
        if not self._closed:
            self._closed = True
            with contextlib.suppress(OSError):
                self._conn.close()
