"""Request/response exchanges (a command, a mission upload, ...) as small state machines.

A `Transaction` never reads the link itself. The owner of the link (`client.Vehicle`)
runs one receive loop: it calls `start()`, then feeds every received message to both the
telemetry state and `handle()`, and calls `tick()` between messages so the transaction
can re-send on its own timeouts or give up by raising. This keeps telemetry flowing
during a mission upload without threads. `done` and `result` report the outcome.
"""

from __future__ import annotations

from typing import Any

from .link import Link


class Transaction:
    """Base class: holds the link, the target ids and the outcome."""

    def __init__(self, link: Link, target_system: int, target_component: int) -> None:
        self.link = link
        self.mav = link.mav
        self.target_system = target_system
        self.target_component = target_component
        self.done = False
        self.result: Any = None

    def start(self, now: float) -> None:
        raise NotImplementedError

    def handle(self, msg: Any, now: float) -> None:
        """Look at one received message (any type, any sender)."""

    def tick(self, now: float) -> None:
        """Called between messages; re-send or raise when a timeout has passed."""

    def finish(self, result: Any = None) -> None:
        self.done = True
        self.result = result

    def from_target(self, msg: Any) -> bool:
        return (
            msg.get_srcSystem() == self.target_system
            and msg.get_srcComponent() == self.target_component
        )

    def addressed_to_us(self, msg: Any) -> bool:
        """Whether a reply's target fields (if any) are 0 (broadcast) or our ids."""
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.link.source_system) and tc in (0, self.link.source_component)
