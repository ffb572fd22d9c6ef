"""COMMAND_LONG / COMMAND_INT and PARAM_SET as transactions with acknowledgement.

A command is sent, then re-sent every `timeout` seconds (COMMAND_LONG with its
`confirmation` field incremented, so the vehicle can tell a retry from a new command)
until a matching COMMAND_ACK arrives from the commanded system and component: same
`command`, target fields 0 or ours. MAV_RESULT_IN_PROGRESS keeps waiting without
counting a retry; any result but ACCEPTED raises `CommandError` naming the result.
Defaults follow MAVSDK (0.5 s, 3 retries) but a little more patient.
"""

from __future__ import annotations

import math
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


class ParamSetTx(Transaction):
    """PARAM_SET of a float parameter, confirmed by the PARAM_VALUE echo."""

    def __init__(self, link: Link, target_system: int, target_component: int, name: str,
                 value: float, *, timeout: float = COMMAND_TIMEOUT_S,
                 retries: int = COMMAND_RETRIES) -> None:  # fmt: skip
        super().__init__(link, target_system, target_component)
        if len(name) > 16:
            raise ValueError(f"parameter name {name!r} is longer than 16 characters")
        self.name, self.value = name, float(value)
        self.timeout, self.retries = timeout, retries
        self.sent = 0
        self.deadline = 0.0

    def _send(self, now: float) -> None:
        self.mav.param_set_send(self.target_system, self.target_component,
                                self.name.encode(), self.value,
                                mavlink.MAV_PARAM_TYPE_REAL32)  # fmt: skip
        self.sent += 1
        self.deadline = now + self.timeout

    def start(self, now: float) -> None:
        self._send(now)

    def handle(self, msg, now: float) -> None:
        if msg.get_type() != "PARAM_VALUE" or msg.get_srcSystem() != self.target_system:
            return
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id
        if name != self.name:
            return
        # float32 on the wire: compare at that precision
        if not math.isclose(msg.param_value, self.value, rel_tol=1e-6, abs_tol=1e-6):
            raise CommandError(
                f"parameter {self.name}: system {self.target_system} kept "
                f"{msg.param_value:g} instead of {self.value:g}"
            )
        self.finish(msg)

    def tick(self, now: float) -> None:
        if now < self.deadline:
            return
        if self.sent > self.retries:
            raise CommandError(
                f"parameter {self.name}: no PARAM_VALUE from system {self.target_system} "
                f"after {self.sent} tries"
            )
        self._send(now)
