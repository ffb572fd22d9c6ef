"""Histories in vehicle time: positions and readings ordered by `time_boot_ms`, not by
arrival, so that a message that came late, out of order or twice takes its true place.

A real sensor streams at its own rate; a reading is placed where the vehicle was when it
was taken, by interpolating the position history at the reading's vehicle time
(`History.position_at`). Samples of one vehicle clock only: the caller clears the
histories when the autopilot reboots (its clock starts again from zero).
"""

from __future__ import annotations

import bisect
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar


class Stamped(Protocol):
    @property
    def time_boot_ms(self) -> int: ...


S = TypeVar("S", bound=Stamped)


class History(Generic[S]):
    """Samples sorted by vehicle time, at most `maxlen` (the oldest go first); a second
    sample with the same time is a duplicate and is dropped."""

    def __init__(self, maxlen: int = 20_000) -> None:
        self.maxlen = maxlen
        self._times: list[int] = []
        self._items: list[S] = []

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self) -> Iterator[S]:
        return iter(self._items)

    def add(self, sample: S) -> bool:
        """Insert in time order; False for a duplicate (same vehicle time)."""
        t = sample.time_boot_ms
        i = bisect.bisect_left(self._times, t)
        if i < len(self._times) and self._times[i] == t:
            return False
        self._times.insert(i, t)
        self._items.insert(i, sample)
        if len(self._items) > self.maxlen:
            drop = len(self._items) - self.maxlen
            del self._times[:drop], self._items[:drop]
        return True

    def clear(self) -> None:
        self._times.clear()
        self._items.clear()

    def after(self, t_ms: int) -> list[S]:
        """Samples strictly later than vehicle time `t_ms`."""
        return self._items[bisect.bisect_right(self._times, t_ms):]

    def around(self, t_ms: int) -> tuple[S | None, S | None]:
        """The latest sample at or before `t_ms` and the earliest at or after it."""
        i = bisect.bisect_left(self._times, t_ms)
        after = self._items[i] if i < len(self._items) else None
        if after is not None and after.time_boot_ms == t_ms:
            return after, after
        before = self._items[i - 1] if i > 0 else None
        return before, after

    @property
    def latest(self) -> S | None:
        return self._items[-1] if self._items else None


@dataclass(frozen=True)
class Fix:
    """Where the vehicle was at one vehicle time (interpolated)."""

    lat: float
    lon: float
    rel_alt: float
    time_boot_ms: int


def position_at(positions: History, t_ms: int, max_gap_ms: int) -> Fix | None:
    """The position at vehicle time `t_ms`, linear between the samples around it.

    None when no sample lies within `max_gap_ms` on both sides (or exactly at `t_ms`):
    we never extrapolate, since a vehicle turning at a waypoint leaves straight lines
    quickly. Positions carry `lat`, `lon`, `rel_alt` and `time_boot_ms`."""
    a, b = positions.around(t_ms)
    if a is not None and a is b:
        return Fix(a.lat, a.lon, a.rel_alt, t_ms)
    if a is None or b is None:
        return None
    if t_ms - a.time_boot_ms > max_gap_ms or b.time_boot_ms - t_ms > max_gap_ms:
        return None
    w = (t_ms - a.time_boot_ms) / (b.time_boot_ms - a.time_boot_ms)
    return Fix(a.lat + w * (b.lat - a.lat), a.lon + w * (b.lon - a.lon),
               a.rel_alt + w * (b.rel_alt - a.rel_alt), t_ms)
