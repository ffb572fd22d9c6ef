"""Planner-to-planner messages over UDP: what sharing (section III-D) needs on a wire.

A `PeerMessage` is encoded as a small JSON header (sender, step, position, the
measurements in `data` mode) followed by the raw float64 mean grid in `average` mode.
Encoded messages larger than one datagram are cut into numbered chunks and put back
together by the receiver; a message missing a chunk is dropped after a while, as a
radio would lose it. With a key, each datagram carries an HMAC-SHA256 tag over all of
it, send time included: a datagram whose tag does not verify is dropped and counted,
and so is a genuine one replayed later (older than MAX_AGE_S, or of an earlier step
than one already received from that sender).

Sending never blocks and receiving never waits: a planner must never stall on a peer.
The range gate and de-duplication are the receiver's agent step's job
(`planner.core.agent`), not this module's.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import socket
import struct
import time
from dataclasses import dataclass, field

import numpy as np

from planner.core.sharing import Measurement, PeerMessage
from planner.errors import GphtError

MAGIC = b"GPHT"
CHUNK = 60_000
HEADER = struct.Struct("!4sIIHHd")  # magic, sender, step, chunk, chunk count, send time
TAG = 32
STALE_S = 5.0
MAX_AGE_S = 30.0  # an authenticated datagram older than this (wall clock) is a replay


def encode(msg: PeerMessage) -> bytes:
    head = {
        "sender": msg.sender, "step": msg.step, "position": list(msg.position),
        "measurements": [[m.origin, m.seq, m.x, m.y, m.value] for m in msg.measurements],
        "mean": None if msg.mean is None else len(msg.mean),
    }
    h = json.dumps(head, separators=(",", ":")).encode()
    body = b"" if msg.mean is None else np.asarray(msg.mean, dtype="<f8").tobytes()
    return struct.pack("!I", len(h)) + h + body


def decode(data: bytes) -> PeerMessage:
    (n,) = struct.unpack_from("!I", data)
    head = json.loads(data[4 : 4 + n])
    mean = None
    if head["mean"] is not None:
        mean = np.frombuffer(data[4 + n :], dtype="<f8", count=int(head["mean"])).copy()
    ms = tuple(Measurement(int(o), int(s), float(x), float(y), float(v))
               for o, s, x, y, v in head["measurements"])
    pos = tuple(float(v) for v in head["position"])
    if len(pos) != 2 or not all(np.isfinite(pos)):
        raise ValueError("bad position")
    return PeerMessage(int(head["sender"]), int(head["step"]), (pos[0], pos[1]), ms,
                       mean=mean, var=None if mean is None else np.zeros_like(mean))


@dataclass
class PeerLink:
    """One planner's UDP socket for talking to its peers."""

    listen: tuple[str, int]
    peers: list[tuple[str, int]]
    key: bytes | None = None
    sock: socket.socket = field(init=False)
    dropped: int = 0  # datagrams that failed to parse or authenticate
    replayed: int = 0  # authentic datagrams refused as replays
    _latest: dict[int, int] = field(default_factory=dict)  # newest step per sender
    _partial: dict[tuple[int, int], tuple[float, dict[int, bytes], int]] = field(
        default_factory=dict)

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(self.listen)
        except OSError as e:
            self.sock.close()
            host, port = self.listen
            raise GphtError(f"--listen {host}:{port}: {e.strerror}") from None
        self.sock.setblocking(False)

    def close(self) -> None:
        self.sock.close()

    def _tag(self, data: bytes) -> bytes:
        return hmac.new(self.key, data, hashlib.sha256).digest() if self.key else b""

    def send(self, msg: PeerMessage) -> None:
        data = encode(msg)
        chunks = [data[i : i + CHUNK] for i in range(0, len(data), CHUNK)] or [b""]
        for i, part in enumerate(chunks):
            dgram = HEADER.pack(MAGIC, msg.sender, msg.step, i, len(chunks), time.time()) + part
            dgram += self._tag(dgram)
            for peer in self.peers:
                try:
                    self.sock.sendto(dgram, peer)
                except (BlockingIOError, ConnectionRefusedError, OSError):
                    pass  # a full buffer or a dead peer is a lost radio packet

    def receive(self) -> list[PeerMessage]:
        """Every whole message that has arrived since the last call."""
        out: list[PeerMessage] = []
        now = time.monotonic()
        while True:
            try:
                dgram, _ = self.sock.recvfrom(65_535)
            except (BlockingIOError, ConnectionRefusedError):
                break
            except OSError:
                break
            msg = self._accept(dgram, now)
            if msg is not None:
                out.append(msg)
        for k in [k for k, (t, _, _) in self._partial.items() if now - t > STALE_S]:
            del self._partial[k]
        return out

    def _accept(self, dgram: bytes, now: float) -> PeerMessage | None:
        if self.key:
            body, tag = dgram[:-TAG], dgram[-TAG:]
            if len(dgram) < HEADER.size + TAG or not hmac.compare_digest(tag, self._tag(body)):
                self.dropped += 1
                return None
            dgram = body
        if len(dgram) < HEADER.size:
            self.dropped += 1
            return None
        magic, sender, step, index, count, sent = HEADER.unpack_from(dgram)
        if magic != MAGIC or count == 0 or index >= count:
            self.dropped += 1
            return None
        if self.key and (abs(time.time() - sent) > MAX_AGE_S
                         or step < self._latest.get(sender, -1)):
            # Replayed: the tag is genuine, but the message is old or behind one we
            # already have from that sender (steps only grow).
            self.replayed += 1
            return None
        key = (sender, step)
        _, parts, _ = self._partial.setdefault(key, (now, {}, count))
        parts[index] = dgram[HEADER.size :]
        if len(parts) < count:
            return None
        del self._partial[key]
        try:
            msg = decode(b"".join(parts[i] for i in range(count)))
        except (ValueError, KeyError, TypeError, struct.error, json.JSONDecodeError):
            self.dropped += 1
            return None
        if msg.sender != sender or msg.step != step:
            self.dropped += 1
            return None
        self._latest[sender] = max(step, self._latest.get(sender, -1))
        return msg


def parse_endpoint(text: str) -> tuple[str, int]:
    """'HOST:PORT' or 'PORT' (loopback) to an address tuple."""
    host, _, port = text.rpartition(":")
    return (host or "127.0.0.1", int(port))
