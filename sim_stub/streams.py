"""Telemetry streams of a stub vehicle: which messages go out unasked, how often, and
how a ground station changes that.

Rates are in simulated time, capped in wall time: a stream never goes out much faster
than its nominal rate in wall seconds, whatever the speedup (ArduPilot SITL has no cap:
at speedup K its 1 Hz streams come K times a wall second). PX4 streams its telemetry on
every link unasked. ArduCopter with stock parameters sends HEARTBEAT only, until a link
asks: MAV_CMD_SET_MESSAGE_INTERVAL sets one message (interval 0: back to its group's
rate, -1: off) and REQUEST_DATA_STREAM sets a group of ArduPilot's SRn_ streams,
overriding the intervals of its messages. A reboot forgets every request.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

from sim_stub import personality as pm
from sim_stub.mavlink_endpoint import mavlink

MIN_INTERVAL_S = 0.001  # SET_MESSAGE_INTERVAL: faster requests are capped (1 kHz)
HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT


class Stream:
    """A periodic message: due when both its simulated and its wall interval have passed."""

    __slots__ = ("interval", "next_sim", "next_wall", "send", "wall_cap")

    def __init__(self, interval: float, send: Callable[[], None],
                 wall_cap: bool = True) -> None:
        self.interval = interval  # simulated seconds; <= 0 disables
        self.next_sim = 0.0
        self.next_wall = 0.0
        self.send = send
        self.wall_cap = wall_cap  # False: at its rate in simulated time (up to 1 kHz wall)

    def due(self, t: float, wall: float) -> bool:
        if self.interval <= 0 or t < self.next_sim or wall < self.next_wall:
            return False
        # Keep the simulated schedule without drift; the wall cap allows a little jitter
        # but never more than about the nominal rate in wall time.
        self.next_sim = max(self.next_sim + self.interval, t)
        self.next_wall = wall + (0.9 * self.interval if self.wall_cap else MIN_INTERVAL_S)
        return True


class Streams:
    """The streams of one vehicle; `intervals` are the PX4-style unasked rates (s)."""

    def __init__(self, personality: pm.Personality, senders: dict[int, Callable[[], None]],
                 intervals: dict[int, float]) -> None:  # fmt: skip
        self.p = personality
        self.unasked = intervals
        self.streams = {k: Stream(0.0, send) for k, send in senders.items()}
        self.group_interval: dict[int, float] = {}  # message id -> its data stream's rate
        self.reset()

    def reset(self) -> None:
        """The state after a boot: only what the autopilot sends unasked."""
        self.group_interval.clear()
        for k, s in self.streams.items():
            s.interval = self._default(k)
            s.next_sim = s.next_wall = 0.0

    def _default(self, msg_id: int) -> float:
        if self.p.streams_unasked or msg_id == HEARTBEAT:
            return self.unasked.get(msg_id, 0.0)
        return self.group_interval.get(msg_id, 0.0)  # SRn_ rates: 0 on a stock ArduCopter

    def knows(self, msg_id: int) -> bool:
        return msg_id in self.streams

    def on(self, msg_id: int) -> bool:
        return self.streams[msg_id].interval > 0

    def set_interval(self, msg_id: int, interval_us: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for a known message id."""
        s = self.streams[msg_id]
        us = interval_us if math.isfinite(interval_us) else 0.0
        if us < 0:
            s.interval = 0.0
        elif us == 0:
            s.interval = self._default(msg_id)
        else:
            s.interval = max(us / 1e6, MIN_INTERVAL_S)
        s.next_sim = s.next_wall = 0.0

    def request_data_stream(self, stream_id: int, rate_hz: int, start: int) -> None:
        """REQUEST_DATA_STREAM (ArduPilot only; PX4 ignores it)."""
        groups = self.p.data_streams
        if not groups or start not in (0, 1):
            return
        if stream_id == mavlink.MAV_DATA_STREAM_ALL:
            ids = [k for group in groups.values() for k in group]
        else:
            ids = list(groups.get(stream_id, ()))
        interval = 1.0 / rate_hz if start and rate_hz > 0 else 0.0
        for k in ids:
            self.group_interval[k] = interval
            s = self.streams[k]
            s.interval = interval
            s.next_sim = s.next_wall = 0.0

    def due(self, t: float, wall: float) -> Iterator[Callable[[], None]]:
        for s in self.streams.values():
            if s.due(t, wall):
                yield s.send
