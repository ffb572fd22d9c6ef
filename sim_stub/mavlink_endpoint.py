"""One vehicle's MAVLink 2 link: a UDP socket, pymavlink's encoder and parser, and
fault injection.

By default the endpoint listens on its own port and answers whichever address last sent
to it (as ArduPilot SITL does); with `out` set it sends to a fixed ground-station address
instead. Faults, each way and per datagram: `loss` drops it with that probability,
`latency_s` delays it, `jitter_s` delays it by a further uniform 0..jitter_s (so
datagrams overtake each other), and `duplicate` sends it twice with that probability
(each copy with its own delay). Non-MAVLink bytes, bad CRCs and unknown message ids are
counted and dropped; nothing a peer sends can raise out of `receive`.

With `signing_key` the endpoint signs everything it sends and accepts only correctly
signed, fresh messages (`vehicle_io.signing`); the refused ones are counted as
`unsigned`, `bad_signature` and `replayed`. The address answered changes only for an
accepted message, so nobody without the key can take the link over.
"""

from __future__ import annotations

import heapq
import itertools
import os
import random
import socket
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from vehicle_io.mav import drop_partial_frame  # noqa: E402
from vehicle_io.signing import SignatureGuard, enable_signing  # noqa: E402

AUTOPILOT_COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1


@dataclass
class Counters:
    rx_packets: int = 0
    rx_messages: int = 0
    tx_packets: int = 0
    dropped_rx: int = 0
    dropped_tx: int = 0
    duplicated_rx: int = 0  # datagrams delivered twice by the --duplicate fault
    duplicated_tx: int = 0
    bad_bytes: int = 0
    crc_errors: int = 0
    truncated: int = 0  # datagrams ending inside a frame (the rest is not awaited)
    unknown_ids: int = 0
    other_errors: int = 0
    unsigned: int = 0  # refused by signing: no signature
    bad_signature: int = 0  # refused by signing: wrong key or altered
    replayed: int = 0  # refused by signing: timestamp not newer than the stream's last
    rejected_commands: int = 0  # COMMAND_ACK other than ACCEPTED
    rejected_mission: int = 0  # MISSION_ACK with an error result
    handler_errors: int = 0  # a well-formed message whose handling raised (a stub bug)

    def summary(self) -> str:
        return " ".join(f"{k}={v}" for k, v in self.__dict__.items())


class Endpoint:
    """UDP + MAVLink for one system id; `mav` is the pymavlink encoder to send with."""

    def __init__(
        self,
        sysid: int,
        bind: tuple[str, int] | None,
        out: tuple[str, int] | None = None,
        loss: float = 0.0,
        latency_s: float = 0.0,
        rng: random.Random | None = None,
        signing_key: bytes | None = None,
        jitter_s: float = 0.0,
        duplicate: float = 0.0,
    ) -> None:
        self.sysid = sysid
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        if bind is not None:
            self.sock.bind(bind)
        self.out = out
        self.peer: tuple[str, int] | None = out
        self.loss = loss
        self.latency_s = latency_s
        self.jitter_s = jitter_s
        self.duplicate = duplicate
        self.rng = rng or random.Random(sysid)
        self.counters = Counters()
        # Delayed datagrams as heaps of (due, arrival number, ...): with jitter they
        # come due in another order than they were queued.
        self._order = itertools.count()
        self._outbox: list[tuple[float, int, bytes]] = []
        self._inbox: list[tuple[float, int, bytes, tuple[str, int]]] = []
        # pymavlink writes every packed message to `file`; we are that file.
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=AUTOPILOT_COMPONENT)
        self.mav.robust_parsing = True
        self.signing: SignatureGuard | None = None
        if signing_key is not None:
            self.signing = enable_signing(self.mav, signing_key, link_id=0)

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    def _copies(self) -> int:
        """How many times the link delivers one datagram: 0 (lost), 1, or 2."""
        if self.loss and self.rng.random() < self.loss:
            return 0
        return 2 if self.duplicate and self.rng.random() < self.duplicate else 1

    def _delay(self) -> float:
        return self.latency_s + (self.rng.uniform(0.0, self.jitter_s) if self.jitter_s else 0.0)

    # pymavlink's MAVLink.send() calls this with each packed message.
    def write(self, buf: bytes) -> None:
        if self.peer is None:
            return  # nobody to talk to yet, as a SITL vehicle before its first packet
        copies = self._copies()
        if copies == 0:
            self.counters.dropped_tx += 1
            return
        self.counters.duplicated_tx += copies - 1
        for _ in range(copies):
            delay = self._delay()
            if delay > 0:
                heapq.heappush(self._outbox, (time.monotonic() + delay, next(self._order),
                                              bytes(buf)))  # fmt: skip
            else:
                self._send(bytes(buf))

    def _send(self, buf: bytes) -> None:
        if self.peer is None:
            return
        try:
            self.sock.sendto(buf, self.peer)
            self.counters.tx_packets += 1
        except OSError:
            # A ground station that went away (ICMP port unreachable) is not our error.
            self.counters.dropped_tx += 1

    def flush(self, now: float) -> None:
        """Send delayed datagrams whose time has come."""
        if self.signing is not None:
            self.signing.keep_up_with_clock()
        while self._outbox and self._outbox[0][0] <= now:
            self._send(heapq.heappop(self._outbox)[2])

    def next_due(self) -> float | None:
        due = [q[0][0] for q in (self._outbox, self._inbox) if q]
        return min(due) if due else None

    def receive(self, now: float) -> list[mavlink.MAVLink_message]:
        """Read every waiting datagram and return the valid messages now due."""
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue  # e.g. ICMP unreachable reported on a UDP socket
            self.counters.rx_packets += 1
            copies = self._copies()
            if copies == 0:
                self.counters.dropped_rx += 1
                continue
            self.counters.duplicated_rx += copies - 1
            for _ in range(copies):
                heapq.heappush(self._inbox, (now + self._delay(), next(self._order), data, addr))
        messages: list[mavlink.MAVLink_message] = []
        while self._inbox and self._inbox[0][0] <= now:
            _, _, data, addr = heapq.heappop(self._inbox)
            messages.extend(self._parse(data, addr))
        return messages

    def _parse(self, data: bytes, addr: tuple[str, int]) -> list[mavlink.MAVLink_message]:
        try:
            parsed = self.mav.parse_buffer(data) or []
            # A frame cut short must not swallow the next datagram's genuine messages.
            if drop_partial_frame(self.mav):
                self.counters.truncated += 1
        except Exception:  # pymavlink raises on some malformed input even when robust
            self.counters.other_errors += 1
            return []
        good = []
        for m in parsed:
            kind = m.get_type()
            if kind == "BAD_DATA":
                reason = str(getattr(m, "reason", ""))
                if "signature" in reason:
                    pass  # counted by reason below, from the guard
                elif "CRC" in reason:
                    self.counters.crc_errors += 1
                elif "prefix" in reason:
                    self.counters.bad_bytes += len(m.data)
                else:
                    self.counters.other_errors += 1
            elif kind.startswith("UNKNOWN_"):
                self.counters.unknown_ids += 1
            else:
                good.append(m)
        if self.signing is not None:
            st = self.signing.stats
            c = self.counters
            c.unsigned, c.bad_signature, c.replayed = st.unsigned, st.bad_signature, st.replayed
        if good and self.out is None:
            self.peer = addr  # answer whoever spoke last, if it spoke properly
        self.counters.rx_messages += len(good)
        return good
