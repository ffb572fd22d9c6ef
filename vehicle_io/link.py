"""The MAVLink link: open a connection URL, speak as a ground station, find the vehicle.

URLs (what pymavlink's `mavlink_connection` understands, checked here first so that a
typo gives a one-line error instead of pymavlink guessing a log file or serial port):
  udpin:HOST:PORT    listen; the vehicle sends to us (ArduPilot SITL's default output)
  udpout:HOST:PORT   send to the vehicle; it answers the last sender (the stub fleet)
  tcp:HOST:PORT      connect to a TCP server (SITL's tcp:5760); connected again when the
                     server drops it (a rebooting SITL)
  tcpin:HOST:PORT    accept one TCP client
  serial:DEV[:BAUD] or a bare device path (/dev/ttyUSB0, /dev/ttyACM0:57600, COM3)

Our own ids (default 250/191) must differ from the vehicle's: MAVSDK and QGroundControl
ignore a system whose HEARTBEAT comes from their own ids, and we must not look like a
vehicle. We send a GCS HEARTBEAT at 1 Hz: an `udpout` peer only learns our address from
traffic, and autopilots use GCS heartbeats for their link-loss failsafe.

With `signing_key` (32 bytes, see `signing.read_key`) the link signs everything it sends
(MAVLink 2 signing, link id `link_id`, timestamps from the wall clock) and drops every
message that is unsigned, wrongly signed or replayed; `signature_stats` counts them.
A signing vehicle answers only signed traffic, so a client without the key hears
nothing from it and `wait_heartbeat` says so (naming the refused messages if any).
"""

from __future__ import annotations

import re
import select
import socket
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

from .errors import LinkURLError, NoHeartbeatError, VehicleIOError, WrongSystemIdError
from .mav import drop_partial_frame, mavlink, mavutil
from .signing import SignatureGuard, SignatureStats, setup_connection

DEFAULT_SOURCE_SYSTEM = 250
DEFAULT_SOURCE_COMPONENT = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
AUTOPILOT_COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1  # vehicles are found by component 1
HEARTBEAT_PERIOD_S = 1.0
RECONNECT_S = 0.5  # how often a dropped TCP link is connected again

_NET_SCHEMES = ("udpin", "udpout", "tcp", "tcpin")
_HOST_PORT = re.compile(r"^(?P<host>[^:\s]+):(?P<port>\d+)$")
_SERIAL = re.compile(r"^(?P<dev>(/dev/[^:\s]+|COM\d+))(:(?P<baud>\d+))?$", re.IGNORECASE)


@dataclass(frozen=True)
class LinkURL:
    """A parsed connection URL; `device` is what pymavlink is given."""

    scheme: str  # udpin, udpout, tcp, tcpin or serial
    device: str
    host: str | None = None
    port: int | None = None
    baud: int = 115200

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.scheme}:{self.host}:{self.port}"


def parse_url(url: str) -> LinkURL:
    """Check and split a connection URL; raises `LinkURLError` naming what is wrong."""
    if not isinstance(url, str) or not url.strip():
        raise LinkURLError("connection URL is empty (expected e.g. udpout:127.0.0.1:14550)")
    url = url.strip()
    scheme, sep, rest = url.partition(":")
    if sep and scheme in _NET_SCHEMES:
        m = _HOST_PORT.match(rest)
        if not m:
            raise LinkURLError(f"connection URL {url!r}: expected {scheme}:HOST:PORT")
        port = int(m["port"])
        if not 0 < port < 65536:
            raise LinkURLError(f"connection URL {url!r}: port {port} is not in 1..65535")
        host = m["host"]
        return LinkURL(scheme, f"{scheme}:{host}:{port}", host, port)
    serial = rest if scheme == "serial" else url
    m = _SERIAL.match(serial)
    if m:
        baud = int(m["baud"]) if m["baud"] else 115200
        if baud <= 0:
            raise LinkURLError(f"connection URL {url!r}: baud rate must be positive")
        return LinkURL("serial", m["dev"], baud=baud)
    raise LinkURLError(
        f"connection URL {url!r}: unknown form (expected udpin:HOST:PORT, udpout:HOST:PORT, "
        "tcp:HOST:PORT, tcpin:HOST:PORT or a serial device such as /dev/ttyUSB0:57600)"
    )


class Link:
    """A pymavlink connection with our ids, a 1 Hz GCS heartbeat and a bounded `recv`."""

    def __init__(
        self,
        url: str,
        source_system: int = DEFAULT_SOURCE_SYSTEM,
        source_component: int = DEFAULT_SOURCE_COMPONENT,
        signing_key: bytes | None = None,
        link_id: int = 0,
    ) -> None:
        self.url = parse_url(url)
        if not 1 <= source_system <= 255 or not 0 <= source_component <= 255:
            raise LinkURLError(f"source ids {source_system}/{source_component} out of range")
        try:
            self.conn: Any = mavutil.mavlink_connection(
                self.url.device,
                baud=self.url.baud,
                source_system=source_system,
                source_component=source_component,
                autoreconnect=False,
                retries=0,
            )
        except (OSError, ValueError) as e:
            raise VehicleIOError(f"cannot open {self.url}: {e}") from e
        self.mav = self.conn.mav
        self.truncated = 0  # datagrams that ended inside a frame (dropped, not carried over)
        self._stash: deque[Any] = deque()  # whole frames taken out ahead of a new datagram
        if self.url.scheme in ("udpin", "udpout"):
            self._frame_per_datagram()
        self.connected = True  # a TCP link can be dropped by the vehicle (a reboot)
        self._next_reconnect = 0.0
        self.reconnects = 0
        if self.url.scheme == "tcp":
            self._reconnect_on_loss()
        self.signing: SignatureGuard | None = None
        if signing_key is not None:
            try:
                self.signing = setup_connection(self.conn, signing_key, link_id)
            except VehicleIOError:  # a SigningKeyError: not 32 bytes, or a bad link id
                self.close()
                raise
        self.source_system = source_system
        self.source_component = source_component
        self._last_heartbeat_sent = -HEARTBEAT_PERIOD_S

    def _frame_per_datagram(self) -> None:
        # mavutil's UDP recv_msg reads one datagram, appends it to the parser's buffer and
        # returns at most one message. Before a new datagram is appended, take out the
        # whole frames still buffered (kept for `recv`) and drop an unfinished one (see
        # mav.drop_partial_frame), so that garbage cannot swallow the next datagram.
        recv = self.conn.recv

        def recv_datagram(n=None):
            data = recv(n)
            if data:
                mav = self.conn.mav
                while (msg := mav.parse_char(b"")) is not None:
                    self.conn.post_message(msg)
                    self._stash.append(msg)
                if drop_partial_frame(mav):
                    self.truncated += 1
            return data

        self.conn.recv = recv_datagram

    def _reconnect_on_loss(self) -> None:
        # A rebooting SITL (or a TCP bridge) closes the socket and listens again.
        # pymavlink only prints "EOF on TCP socket" on every read after that; instead
        # the link notes the loss, and `recv` connects again, quietly, every
        # RECONNECT_S, until the vehicle listens once more.
        conn = self.conn

        def lost() -> None:
            self.connected = False
            if conn.port is not None:
                conn.port.close()
                conn.port = None

        conn.handle_eof = lost
        conn.handle_disconnect = lost

    def _try_reconnect(self) -> bool:
        now = time.monotonic()
        if now < self._next_reconnect:
            return False
        self._next_reconnect = now + RECONNECT_S
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            sock.connect(self.conn.destination_addr)
        except OSError:
            sock.close()
            return False
        sock.setblocking(False)
        sock.setsockopt(socket.SOL_TCP, socket.TCP_NODELAY, 1)
        self.conn.port = sock
        self.conn.fd = sock.fileno()
        self.connected = True
        self.reconnects += 1
        return True

    @property
    def signature_stats(self) -> SignatureStats:
        """Messages refused for their signature (all zero without signing)."""
        return self.signing.stats if self.signing else SignatureStats()

    def send_heartbeat(self) -> None:
        if self.signing is not None:
            self.signing.keep_up_with_clock()  # once a second is plenty
        self.mav.heartbeat_send(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
        )
        self._last_heartbeat_sent = time.monotonic()

    def heartbeat_if_due(self) -> None:
        if time.monotonic() - self._last_heartbeat_sent >= HEARTBEAT_PERIOD_S:
            self.send_heartbeat()

    def recv(self, timeout: float) -> Any | None:
        """The next MAVLink message, waiting at most `timeout` seconds (0: don't wait).

        Keeps the GCS heartbeat going while it waits. Corrupt data is skipped.
        """
        deadline = time.monotonic() + max(0.0, timeout)
        while True:
            if not self.connected and not self._try_reconnect():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                time.sleep(min(remaining, 0.05))
                continue
            self.heartbeat_if_due()
            try:
                msg = self._stash.popleft() if self._stash else self.conn.recv_msg()
            except OSError as e:
                if self.url.scheme == "tcp" and not self.connected:
                    continue  # the vehicle closed the link: connect again
                raise VehicleIOError(f"link {self.url} failed: {e}") from e
            if msg is not None:
                if msg.get_type() != "BAD_DATA":
                    return msg
                continue
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            # Wake up for the next heartbeat too, so that a long wait keeps the link alive.
            wait = min(remaining, HEARTBEAT_PERIOD_S)
            try:
                select.select([self.conn.fd], [], [], wait)
            except (OSError, ValueError, TypeError):
                time.sleep(min(wait, 0.01))  # no selectable fd (e.g. some serial ports)

    def wait_heartbeat(self, target_system: int, timeout: float, on_message=None) -> Any:
        """Wait for a HEARTBEAT from `target_system`, component 1, and return it.

        Every message received meanwhile is passed to `on_message`. Raises
        `WrongSystemIdError` when only other systems were heard, else `NoHeartbeatError`.
        """
        deadline = time.monotonic() + timeout
        others: set[int] = set()
        asked = -HEARTBEAT_PERIOD_S
        while (remaining := deadline - time.monotonic()) > 0:
            if time.monotonic() - asked >= HEARTBEAT_PERIOD_S:
                # Ask for a HEARTBEAT now rather than waiting up to a second for the next
                # one; a vehicle that does not support REQUEST_MESSAGE just sends its usual.
                asked = time.monotonic()
                self.send_heartbeat()
                self.mav.command_long_send(target_system, AUTOPILOT_COMPONENT,
                                           mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                           mavlink.MAVLINK_MSG_ID_HEARTBEAT,
                                           0, 0, 0, 0, 0, 0)  # fmt: skip
            msg = self.recv(min(remaining, HEARTBEAT_PERIOD_S))
            if msg is None:
                continue  # the loop condition ends the wait at the deadline
            if on_message is not None:
                on_message(msg)
            if msg.get_type() != "HEARTBEAT" or msg.get_srcComponent() != AUTOPILOT_COMPONENT:
                continue
            if msg.type == mavlink.MAV_TYPE_GCS:
                continue  # another ground station, not a vehicle
            if msg.get_srcSystem() == target_system:
                return msg
            others.add(msg.get_srcSystem())
        where = f"on {self.url} within {timeout:g} s"
        refused = self.signature_stats
        if refused.total:
            where += (f" ({refused.total} messages refused: {refused.unsigned} unsigned, "
                      f"{refused.bad_signature} wrongly signed, {refused.replayed} replayed; "
                      "is the signing key the vehicle's?)")  # fmt: skip
        if others:
            heard = ", ".join(str(s) for s in sorted(others))
            raise WrongSystemIdError(
                f"wrong system id: no heartbeat from system {target_system} {where}, "
                f"but heard system {heard}"
            )
        raise NoHeartbeatError(f"no heartbeat from system {target_system} {where}")

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass
