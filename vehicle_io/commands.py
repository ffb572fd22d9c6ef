"""COMMAND_LONG / COMMAND_INT, PARAM_SET and PARAM_REQUEST_READ as transactions with
acknowledgement.

A command is sent, then re-sent every `timeout` seconds (COMMAND_LONG with its
`confirmation` field incremented, so the vehicle can tell a retry from a new command)
until a matching COMMAND_ACK arrives from the commanded system and component: same
`command`, target fields 0 or ours. MAV_RESULT_IN_PROGRESS keeps waiting without
counting a retry; any result but ACCEPTED raises `CommandError` naming the result.
Defaults follow MAVSDK (0.5 s, 3 retries) but a little more patient.

Parameters are confirmed by the PARAM_VALUE echo. An integer parameter travels in the
message's float field either converted (ArduPilot: 3 is 3.0) or as the int32's own
bytes (PX4, `bytewise`); `encode_param` / `decode_param` do both.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence

from .errors import CommandError
from .link import Link
from .mav import enum_name, mavlink
from .transaction import Transaction

COMMAND_TIMEOUT_S = 1.0
COMMAND_RETRIES = 3


def command_name(command: int) -> str:
    return enum_name("MAV_CMD", command)


class CommandTx(Transaction):
    """One MAV_CMD; `result` is the COMMAND_ACK message on success."""

    def __init__(
        self,
        link: Link,
        target_system: int,
        target_component: int,
        command: int,
        params: Sequence[float] = (),
        *,
        use_int: bool = False,
        frame: int = mavlink.MAV_FRAME_GLOBAL,
        timeout: float = COMMAND_TIMEOUT_S,
        retries: int = COMMAND_RETRIES,
    ) -> None:
        super().__init__(link, target_system, target_component)
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        if len(p) != 7:
            raise ValueError(f"{command_name(command)}: at most 7 params, got {len(params)}")
        self.command, self.params, self.use_int, self.frame = command, p, use_int, frame
        self.timeout, self.retries = timeout, retries
        self.sent = 0
        self.deadline = 0.0

    def _send(self, now: float) -> None:
        p = self.params
        if self.use_int:
            # COMMAND_INT carries x/y as degE7 integers and has no confirmation counter.
            x = 0 if math.isnan(p[4]) else int(round(p[4] * 1e7))
            y = 0 if math.isnan(p[5]) else int(round(p[5] * 1e7))
            self.mav.command_int_send(
                self.target_system, self.target_component, self.frame, self.command,
                0, 0, p[0], p[1], p[2], p[3], x, y, p[6],
            )  # fmt: skip
        else:
            self.mav.command_long_send(
                self.target_system, self.target_component, self.command,
                min(self.sent, 255), *p,
            )  # fmt: skip
        self.sent += 1
        self.deadline = now + self.timeout

    def start(self, now: float) -> None:
        self._send(now)

    def handle(self, msg, now: float) -> None:
        if msg.get_type() != "COMMAND_ACK" or msg.command != self.command:
            return
        if not self.from_target(msg) or not self.addressed_to_us(msg):
            return
        if msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
            self.deadline = now + self.timeout  # still working on it: wait, don't re-send
            return
        if msg.result == mavlink.MAV_RESULT_ACCEPTED:
            self.finish(msg)
            return
        raise CommandError(
            f"{command_name(self.command)} refused by system {self.target_system}: "
            f"{enum_name('MAV_RESULT', msg.result)}",
            result=msg.result,
        )

    def tick(self, now: float) -> None:
        if now < self.deadline:
            return
        if self.sent > self.retries:
            raise CommandError(
                f"{command_name(self.command)}: no COMMAND_ACK from system "
                f"{self.target_system} after {self.sent} tries ({self.timeout:g} s each)"
            )
        self._send(now)


_FLOAT_TYPES = (mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_REAL64)


def encode_param(value: float, integer: bool, bytewise: bool) -> tuple[float, int]:
    """(PARAM_SET.param_value, param_type) for a value; see the module doc."""
    if not integer:
        return float(value), mavlink.MAV_PARAM_TYPE_REAL32
    n = int(round(value))
    if bytewise:
        return struct.unpack("<f", struct.pack("<i", n))[0], mavlink.MAV_PARAM_TYPE_INT32
    return float(n), mavlink.MAV_PARAM_TYPE_INT32


def decode_param(msg, bytewise: bool) -> float:
    """A PARAM_VALUE's value as a number (an integer parameter's bytes decoded when the
    autopilot sends them bytewise)."""
    if bytewise and msg.param_type not in _FLOAT_TYPES:
        return float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
    return float(msg.param_value)


def _param_name(msg) -> str:
    return msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id


class _ParamTx(Transaction):
    """Sends until a PARAM_VALUE named `name` comes from the target, or gives up."""

    def __init__(self, link: Link, target_system: int, target_component: int, name: str,
                 bytewise: bool, timeout: float, retries: int) -> None:  # fmt: skip
        super().__init__(link, target_system, target_component)
        if len(name) > 16:
            raise ValueError(f"parameter name {name!r} is longer than 16 characters")
        self.name, self.bytewise = name, bytewise
        self.timeout, self.retries = timeout, retries
        self.sent = 0
        self.deadline = 0.0

    def _request(self) -> None:
        raise NotImplementedError

    def _send(self, now: float) -> None:
        self._request()
        self.sent += 1
        self.deadline = now + self.timeout

    def start(self, now: float) -> None:
        self._send(now)

    def _echo(self, msg) -> bool:
        return (msg.get_type() == "PARAM_VALUE" and msg.get_srcSystem() == self.target_system
                and _param_name(msg) == self.name)  # fmt: skip

    def tick(self, now: float) -> None:
        if now < self.deadline:
            return
        if self.sent > self.retries:
            raise CommandError(
                f"parameter {self.name}: no PARAM_VALUE from system {self.target_system} "
                f"after {self.sent} tries"
            )
        self._send(now)


class ParamReadTx(_ParamTx):
    """PARAM_REQUEST_READ by name; `result` is the value (decoded, see `decode_param`)."""

    def __init__(self, link: Link, target_system: int, target_component: int, name: str, *,
                 bytewise: bool = False, timeout: float = COMMAND_TIMEOUT_S,
                 retries: int = COMMAND_RETRIES) -> None:  # fmt: skip
        super().__init__(link, target_system, target_component, name, bytewise, timeout,
                         retries)  # fmt: skip

    def _request(self) -> None:
        self.mav.param_request_read_send(self.target_system, self.target_component,
                                         self.name.encode(), -1)  # fmt: skip

    def handle(self, msg, now: float) -> None:
        if self._echo(msg):
            self.finish(decode_param(msg, self.bytewise))


class ParamSetTx(_ParamTx):
    """PARAM_SET of a parameter (float, or with `integer` an integer one, encoded the
    autopilot's way), confirmed by the PARAM_VALUE echo; `result` is that message."""

    def __init__(self, link: Link, target_system: int, target_component: int, name: str,
                 value: float, *, integer: bool = False, bytewise: bool = False,
                 timeout: float = COMMAND_TIMEOUT_S,
                 retries: int = COMMAND_RETRIES) -> None:  # fmt: skip
        super().__init__(link, target_system, target_component, name, bytewise, timeout,
                         retries)  # fmt: skip
        self.value = float(int(round(value))) if integer else float(value)
        self.wire = encode_param(value, integer, bytewise)

    def _request(self) -> None:
        self.mav.param_set_send(self.target_system, self.target_component,
                                self.name.encode(), *self.wire)  # fmt: skip

    def handle(self, msg, now: float) -> None:
        if not self._echo(msg):
            return
        got = decode_param(msg, self.bytewise)
        # float32 on the wire: compare at that precision
        if not math.isclose(got, self.value, rel_tol=1e-6, abs_tol=1e-6):
            raise CommandError(
                f"parameter {self.name}: system {self.target_system} kept "
                f"{got:g} instead of {self.value:g}"
            )
        self.finish(msg)
