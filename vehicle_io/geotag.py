"""Histories in vehicle time: positions and readings ordered by `time_boot_ms`, not by
arrival, so that a message that came late, out of order or twice takes its true place.

A real sensor streams at its own rate; a reading is placed where the vehicle was when it
was taken, by interpolating the position history at the reading's vehicle time
(`positions_at`). Samples of one vehicle clock only: the caller clears the
histories when the autopilot reboots (its clock starts again from zero).
"""

from __future__ import annotations

import bisect
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

import numpy as np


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

    def between(self, lo_ms: int, hi_ms: int) -> list[S]:
        """Samples with vehicle time in [lo_ms, hi_ms]."""
        return self._items[bisect.bisect_left(self._times, lo_ms):
                           bisect.bisect_right(self._times, hi_ms)]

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
class Fixes:
    """Where the vehicle was at several vehicle times: arrays, `ok` False where unknown.

    `bound_m` is how far off an interpolated fix can be, in metres: 0 at a sample's own
    time; between samples a and b, 2 s min(t - t_a, t_b - t), with s the larger ground
    speed of the two. A vehicle no faster than s is within s (t - t_a) of a and
    s (t_b - t) of b, and so is the fix, so the two are at most that lens's width apart.
    (A vehicle turning at a waypoint strays from the chord by about half the bound.)"""

    lat: np.ndarray
    lon: np.ndarray
    rel_alt: np.ndarray
    ok: np.ndarray
    bound_m: np.ndarray


def positions_at(positions: History, t_ms: Sequence[int] | np.ndarray,
                 max_gap_ms: int) -> Fixes:
    """The positions at vehicle times `t_ms`, each linear between the samples around it.

    Unknown (`ok` False) unless a sample is exactly at the time or the two around it are
    at most `max_gap_ms` apart: we never extrapolate, nor draw a chord across a long gap,
    since a vehicle stopping and turning at a waypoint leaves straight lines quickly.
    Positions carry `lat`, `lon`, `rel_alt`, `time_boot_ms` and `ground_speed` (m/s)."""
    t = np.asarray(t_ms, dtype=np.int64)
    samples = (positions.between(int(t.min()) - max_gap_ms, int(t.max()) + max_gap_ms)
               if len(t) else [])  # fmt: skip
    n = len(samples)
    if n == 0:
        nan = np.full(len(t), np.nan)
        return Fixes(nan, nan.copy(), nan.copy(), np.zeros(len(t), dtype=bool), nan.copy())
    pt = np.fromiter((p.time_boot_ms for p in samples), np.int64, n)
    lat_s, lon_s, alt_s, speed = (np.fromiter((getattr(p, k) for p in samples), float, n)
                                  for k in ("lat", "lon", "rel_alt", "ground_speed"))
    i = np.searchsorted(pt, t, side="left")
    b = np.minimum(i, n - 1)
    a = np.maximum(i - 1, 0)
    exact = (i < n) & (pt[b] == t)
    ok = exact | ((i > 0) & (i < n) & (pt[b] - pt[a] <= max_gap_ms))
    span = np.where(pt[b] > pt[a], pt[b] - pt[a], 1)
    w = np.where(exact, 1.0, np.clip((t - pt[a]) / span, 0.0, 1.0))
    lat, lon, alt = (np.where(ok, c[a] + w * (c[b] - c[a]), np.nan)
                     for c in (lat_s, lon_s, alt_s))
    nearest_s = np.where(exact, 0, np.minimum(t - pt[a], pt[b] - t)) / 1000.0
    bound = np.where(ok, 2.0 * np.maximum(speed[a], speed[b]) * nearest_s, np.nan)
    return Fixes(lat, lon, alt, ok, bound)
