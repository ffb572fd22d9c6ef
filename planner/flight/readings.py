"""Which reading measures a planned point: readings geotagged by vehicle time.

A sensor streams at its own rate, and the link may deliver its readings late, out of
order, twice or not at all. So a planned point is measured by the reading taken nearest
to it among the readings near the moment asked about (in vehicle time) that no other
point used. A reading is placed where the vehicle was at its vehicle time (the position
history interpolated there, `vehicle_io.geotag.positions_at`), and "nearest" is at worst:
its distance plus how far off that interpolation can be, so that a reading placed on a
chord across a turn does not win over a sure one. Nothing depends on arrival order: a
reading that comes after the MISSION_ITEM_REACHED it belongs to is found the same way, a
second copy is the same sample, and a lost one leaves the next nearest (or none, and the
point is flown again).

With the virtual sensor (a vehicle without one, like SITL) the vehicle's reported track
is the sensor: the scenario's field is sampled at the track's closest approach to the
point, between the two position samples around it, as a real sensor streaming fast
enough would have read it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from planner.scenario.geometry import project
from vehicle_io.geodesy import GeoFrame
from vehicle_io.geotag import History, positions_at

MAX_GAP_MS = 1500  # interpolate only between position samples this close in vehicle time
# Candidates: readings this close in vehicle time to the moment asked. Wide, because a
# point passed unreported (its reached event lost, and maybe the next one too) is
# measured from the history when a later event comes, legs of 10-20 s later; any
# reading taken near a point measures it, since the field does not change.
RECENT_MS = 120_000
SETTLED_MS = 1000  # the streams this far past a moment: its readings have been placed


@dataclass(frozen=True)
class Tagged:
    """A reading placed in the domain: where (x, y), what it read, and when."""

    x: float
    y: float
    value: float
    time_boot_ms: int
    distance_m: float  # from the planned point


def plausible(value: float, bounds: tuple[float, float] | None) -> bool:
    """A finite reading, and not far outside the field's stated bounds (more than one
    bounds' width beyond them): anything else is a sensor fault, not the field."""
    if not math.isfinite(value):
        return False
    if bounds is None:
        return True
    lo, hi = bounds
    return lo - (hi - lo) <= value <= hi + (hi - lo)


class Tagger:
    """Finds the reading for a planned point among the recent ones, and remembers which
    readings were used so that none measures two points."""

    def __init__(self, frame: GeoFrame, near_m: float,
                 virtual_field: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        self.frame = frame
        self.near_m = near_m
        self.virtual_field = virtual_field
        self.used: set[int] = set()  # vehicle times of the readings used

    def nearest(self, point: np.ndarray, positions: History, readings: History,
                at_ms: int) -> Tagged | None:
        """The reading taken nearest at worst to `point` (domain units), within `near_m`,
        among the unused ones taken within RECENT_MS of vehicle time `at_ms`. With the
        virtual sensor the position samples are the readings, valued where they are
        placed."""
        source = positions if self.virtual_field is not None else readings
        samples = [r for r in source.between(at_ms - RECENT_MS + 1, at_ms + RECENT_MS)
                   if r.time_boot_ms not in self.used]  # fmt: skip
        if not samples:
            return None
        times = np.array([r.time_boot_ms for r in samples], dtype=np.int64)
        fixes = positions_at(positions, times, MAX_GAP_MS)
        keep = np.nonzero(fixes.ok)[0]
        if not len(keep):
            return None
        x, y = (np.atleast_1d(c) for c in self.frame.from_geodetic(fixes.lat[keep],
                                                                     fixes.lon[keep]))
        d = np.hypot(x - point[0], y - point[1]) * self.frame.metres_per_unit
        # Nearest at worst: a reading placed on a chord between position samples may
        # have been farther than it seems, and a sure one a little farther is better.
        worst = np.where(d <= self.near_m, d + fixes.bound_m[keep], np.inf)
        j = int(np.argmin(worst))
        if not np.isfinite(worst[j]):
            return None
        if self.virtual_field is not None:
            t = times[keep].astype(float)
            xj, yj, tj, dj = closest_approach(point, x, y, t, j, self.frame.metres_per_unit)
            value = float(self.virtual_field(np.array([xj, yj])))
            return Tagged(xj, yj, value, int(round(tj)), dj)
        reading = samples[int(keep[j])]
        return Tagged(float(x[j]), float(y[j]), float(reading.value), reading.time_boot_ms,
                      float(d[j]))  # fmt: skip

    def settled(self, positions: History, readings: History, at_ms: int) -> bool:
        """Whether the samples that could place a reading taken around vehicle time
        `at_ms` have come: positions (and, with a real sensor, readings) SETTLED_MS past
        it. Until then a missing reading may only be late (a reordering link)."""
        later = at_ms + SETTLED_MS
        if not positions.after(later):
            return False
        return self.virtual_field is not None or bool(readings.after(later))

    def passed_near(self, point: np.ndarray, positions: History, since_ms: int) -> bool:
        """Whether the vehicle's reported track since vehicle time `since_ms` came within
        `near_m` of `point` (domain units), on a leg between two position samples."""
        track = positions.after(since_ms)
        if not track:
            return False
        lat = np.array([p.lat for p in track])
        lon = np.array([p.lon for p in track])
        x, y = (np.atleast_1d(c) for c in self.frame.from_geodetic(lat, lon))
        return track_distance(point, x, y) * self.frame.metres_per_unit <= self.near_m

    def use(self, tagged: Tagged) -> None:
        self.used.add(tagged.time_boot_ms)

    def forget(self) -> None:
        """The vehicle rebooted: its clock starts again, old times mean nothing."""
        self.used.clear()


def closest_approach(point: np.ndarray, x: np.ndarray, y: np.ndarray, t: np.ndarray, j: int,
                     metres_per_unit: float) -> tuple[float, float, float, float]:
    """(x, y, time, distance in metres) of the point of the track nearest to `point`, on
    the legs from sample j to its neighbours (samples closer in time than MAX_GAP_MS)."""
    ks = np.array([k for k in (j - 1, j + 1)
                   if 0 <= k < len(x) and abs(t[k] - t[j]) <= MAX_GAP_MS] or [j])
    u, px, py, d = project(point[0], point[1], x[j], y[j], x[ks], y[ks])
    i = int(np.argmin(d))  # each leg starts at sample j, so none is farther than j
    return (float(px[i]), float(py[i]), float(t[j] + u[i] * (t[ks[i]] - t[j])),
            float(d[i] * metres_per_unit))


def track_distance(point: np.ndarray, x: np.ndarray, y: np.ndarray) -> float:
    """Distance (domain units) from `point` to the polyline through (x, y)."""
    if len(x) == 1:
        return float(np.hypot(x[0] - point[0], y[0] - point[1]))
    return float(np.min(project(point[0], point[1], x[:-1], y[:-1], x[1:], y[1:])[3]))
