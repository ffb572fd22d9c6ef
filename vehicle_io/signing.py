"""MAVLink 2 message signing: the key file, the timestamp, and a stricter signature check.

    key = read_key("key.hex")            # 64 hex characters, as `openssl rand -hex 32` writes
    v = Vehicle.connect(url, 1, signing_key=key)

pymavlink does the signing itself (`setup_signing`, `MAVLink.signing`): it appends the
13-byte signature to everything sent and, with a key set, verifies incoming signatures
and rejects a timestamp not newer than the last one of the same (link id, system,
component) stream, or a new stream more than a minute behind our own clock.
`SignatureGuard` wraps that check for two reasons:

* pymavlink records a packet's timestamp for its stream *before* it compares the hash,
  so one forged packet with a huge timestamp and a legitimate sender's ids would make
  every later genuine packet of that stream look replayed. The guard verifies the hash
  first and only lets correctly signed packets move a stream's timestamp.
* it counts why packets were refused (`unsigned`, `bad_signature`, `replayed`), which
  pymavlink folds into one "Invalid signature" error.

The key never appears in an error message, a repr or a log line.
"""

from __future__ import annotations

import hashlib
import hmac
import string
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import VehicleIOError

KEY_BYTES = 32
# The signing timestamp counts 10 µs units since 2015-01-01 00:00:00 GMT (devguide).
MAVLINK_EPOCH_UNIX_S = 1420070400
SIGNATURE_LEN = 6  # the trailing 48-bit hash; before it: link id (1) and timestamp (6)


class SigningKeyError(VehicleIOError):
    """A key file that cannot be used (the message names the file, never the key)."""

    status = 2


def read_key(path: str | Path) -> bytes:
    """The 32-byte key held in `path` as 64 hex characters (surrounding whitespace and a
    trailing newline allowed). Raises `SigningKeyError` with a one-line message."""
    p = Path(path)
    try:
        text = p.read_text(encoding="ascii")
    except FileNotFoundError:
        raise SigningKeyError(f"signing key file {p}: no such file") from None
    except UnicodeDecodeError:
        raise SigningKeyError(f"signing key file {p}: not 64 hex characters") from None
    except OSError as e:
        raise SigningKeyError(f"signing key file {p}: cannot read it ({e.strerror})") from None
    text = text.strip()
    if len(text) != 2 * KEY_BYTES or any(c not in string.hexdigits for c in text):
        # Say what is wrong without quoting any of the file: it may be a real key, typo'd.
        raise SigningKeyError(
            f"signing key file {p}: expected exactly 64 hex characters "
            f"(make one with: openssl rand -hex 32 > {p.name})"
        )
    key = bytes.fromhex(text)
    if not any(key):
        # SETUP_SIGNING with an all-zero key means "disable signing" to autopilots.
        raise SigningKeyError(f"signing key file {p}: an all-zero key disables signing")
    return key


def mavlink_timestamp(unix_s: float | None = None) -> int:
    """A signing timestamp for wall time `unix_s` (now by default): 10 µs units since
    2015-01-01. Starting from the wall clock keeps timestamps increasing across restarts,
    which is what lets the receiver reject replays of older packets."""
    now = time.time() if unix_s is None else unix_s
    return max(0, int((now - MAVLINK_EPOCH_UNIX_S) * 100_000))


def _reject_unsigned(mav: Any, msg_id: int) -> bool:
    return False


@dataclass
class SignatureStats:
    """Incoming packets refused by the signature check, by reason."""

    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0

    @property
    def total(self) -> int:
        return self.unsigned + self.bad_signature + self.replayed


class SignatureGuard:
    """Hash-first signature checking and refusal counts for one pymavlink `MAVLink`.

    Install after signing is set up (`mavutil` connection's `setup_signing`, or
    `enable_signing` for a bare `MAVLink`). Unsigned messages are always refused.
    """

    def __init__(self, mav: Any) -> None:
        if mav.signing.secret_key is None:
            raise ValueError("signing is not set up on this MAVLink object")
        self.mav = mav
        self.stats = SignatureStats()
        self._pymavlink_check = mav.check_signature
        self._signed_refused = False
        # pymavlink's decode() calls self.check_signature and the unsigned callback.
        mav.check_signature = self._check
        mav.signing.allow_unsigned_callback = self._unsigned

    def __repr__(self) -> str:  # never show the key
        return f"SignatureGuard({self.stats})"

    def keep_up_with_clock(self) -> None:
        """Raise our signing timestamp to the wall clock. pymavlink only adds one per
        message sent, so a long session falls minutes behind real time, and a receiver
        that restarted (a rebooted vehicle) refuses a new stream more than a minute
        behind its own clock. MAVProxy does the same every 10 s."""
        s = self.mav.signing
        s.timestamp = max(s.timestamp, mavlink_timestamp())

    def _check(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        key = self.mav.signing.secret_key
        expected = hashlib.sha256(key + bytes(msgbuf[:-SIGNATURE_LEN])).digest()[:SIGNATURE_LEN]
        if not hmac.compare_digest(expected, bytes(msgbuf[-SIGNATURE_LEN:])):
            self.stats.bad_signature += 1
            self._signed_refused = True
            return False  # the stream's timestamp is left alone
        if not self._pymavlink_check(msgbuf, src_system, src_component):
            self.stats.replayed += 1  # right key, timestamp not newer: a replay
            self._signed_refused = True
            return False
        return True

    def _unsigned(self, mav: Any, msg_id: int) -> bool:
        # pymavlink also asks this callback about signed packets that failed the check;
        # those are already counted by `_check`.
        if self._signed_refused:
            self._signed_refused = False
        else:
            self.stats.unsigned += 1
        return False


def enable_signing(mav: Any, key: bytes, link_id: int = 0,
                   initial_timestamp: int | None = None) -> SignatureGuard:  # fmt: skip
    """Sign everything `mav` (a bare pymavlink `MAVLink`) sends and accept only correctly
    signed, fresh messages: the state `mavutil`'s `setup_signing` sets on a connection."""
    check_key(key, link_id)
    s = mav.signing
    s.secret_key = bytes(key)
    s.sign_outgoing = True
    s.link_id = link_id
    s.timestamp = mavlink_timestamp() if initial_timestamp is None else initial_timestamp
    return SignatureGuard(mav)


def setup_connection(conn: Any, key: bytes, link_id: int = 0) -> SignatureGuard:
    """Signing on a `mavutil` connection: its own `setup_signing`, then the guard."""
    check_key(key, link_id)
    conn.setup_signing(bytes(key), sign_outgoing=True, allow_unsigned_callback=_reject_unsigned,
                       initial_timestamp=mavlink_timestamp(), link_id=link_id)  # fmt: skip
    return SignatureGuard(conn.mav)


def check_key(key: bytes, link_id: int = 0) -> None:
    """Raise `SigningKeyError` unless `key` is 32 bytes and `link_id` fits a byte."""
    if not isinstance(key, bytes | bytearray) or len(key) != KEY_BYTES:
        raise SigningKeyError(f"signing key must be {KEY_BYTES} bytes")
    if not 0 <= link_id <= 255:
        raise SigningKeyError(f"signing link id {link_id} is not in 0..255")


__all__ = [
    "KEY_BYTES",
    "SignatureGuard",
    "check_key",
    "SignatureStats",
    "SigningKeyError",
    "enable_signing",
    "mavlink_timestamp",
    "read_key",
    "setup_connection",
]
