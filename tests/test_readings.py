"""Geotagging by vehicle time: the reading for a planned point is the one taken nearest to
it, placed on the interpolated track, whatever order the link delivered the messages in."""

from __future__ import annotations

import random

import numpy as np
import pytest

from planner.flight.readings import Tagger
from vehicle_io.geodesy import GeoFrame
from vehicle_io.geotag import History, positions_at
from vehicle_io.telemetry import Position, SensorReading

pytestmark = pytest.mark.unit

FRAME = GeoFrame(-35.0, 149.0, 500.0, (0.0, 1.0), (0.0, 1.0), 100.0)  # 100 m side


def track(n: int = 50, dt_ms: int = 200) -> list[Position]:
    """A straight east-going pass along y = 0.5, 1 m a sample (5 m/s at 200 ms)."""
    out = []
    for k in range(n):
        x = 0.2 + 0.01 * k
        lat, lon, _ = FRAME.to_geodetic(x, 0.5)
        out.append(Position(float(lat), float(lon), 20.0, 520.0, 1000 + k * dt_ms, 0.0,
                            ground_speed=1000.0 / dt_ms))  # 1 m a sample
    return out


def readings(positions: list[Position], every: int = 1) -> list[SensorReading]:
    return [SensorReading("FIELD", float(p.time_boot_ms), p.time_boot_ms, 0.0)
            for p in positions[::every]]


def history(items, order) -> History:
    h = History()
    for i in order:
        h.add(items[i])
    return h


@pytest.mark.parametrize("seed", range(5))
def test_arrival_order_and_duplicates_change_nothing(seed):
    pos = track()
    rd = readings(pos, every=3)
    rng = random.Random(seed)
    shuffled_p = list(range(len(pos))) * 2  # every message twice
    shuffled_r = list(range(len(rd))) * 2
    rng.shuffle(shuffled_p)
    rng.shuffle(shuffled_r)
    in_order = Tagger(FRAME, near_m=3.0).nearest(np.array([0.401, 0.5]), history(
        pos, range(len(pos))), history(rd, range(len(rd))), at_ms=5000)
    reordered = Tagger(FRAME, near_m=3.0).nearest(np.array([0.401, 0.5]), history(
        pos, shuffled_p), history(rd, shuffled_r), at_ms=5000)
    assert in_order == reordered
    assert in_order is not None and in_order.distance_m < 1.6  # readings every 1.5 m


def test_a_used_reading_measures_no_second_point():
    pos = track()
    rd = readings(pos)
    tagger = Tagger(FRAME, near_m=3.0)
    hp, hr = history(pos, range(len(pos))), history(rd, range(len(rd)))
    first = tagger.nearest(np.array([0.40, 0.5]), hp, hr, at_ms=5000)
    tagger.use(first)
    second = tagger.nearest(np.array([0.40, 0.5]), hp, hr, at_ms=5000)
    assert second is not None and second.time_boot_ms != first.time_boot_ms


def test_no_reading_near_the_point_is_none():
    pos = track()
    hp, hr = history(pos, range(len(pos))), history(readings(pos), range(len(pos)))
    assert Tagger(FRAME, near_m=3.0).nearest(np.array([0.40, 0.6]), hp, hr, 5000) is None


def test_virtual_sensor_samples_the_closest_approach_between_samples():
    pos = track(dt_ms=1000)  # samples 1 m apart in x... every 0.01 units = 1 m
    hp = history(pos, range(len(pos)))
    field = lambda p: float(p[0] + 10 * p[1])  # noqa: E731
    t = Tagger(FRAME, near_m=3.0, virtual_field=field).nearest(
        np.array([0.4049, 0.51]), hp, History(), at_ms=20_000)
    assert t is not None
    assert t.x == pytest.approx(0.4049, abs=1e-6) and t.y == pytest.approx(0.5, abs=1e-6)
    assert t.distance_m == pytest.approx(1.0, abs=1e-3)
    assert t.value == pytest.approx(0.4049 + 5.0, abs=1e-5)


def test_position_is_interpolated_and_never_extrapolated():
    pos = track()
    h = history(pos, range(len(pos)))
    mid = positions_at(h, [1100], max_gap_ms=500)
    assert mid.ok[0] and mid.lon[0] == pytest.approx((pos[0].lon + pos[1].lon) / 2)
    assert not positions_at(h, [pos[-1].time_boot_ms + 10], max_gap_ms=500).ok[0]
    assert not positions_at(h, [1100], max_gap_ms=50).ok[0]  # samples too far apart


def test_no_position_between_samples_farther_apart_than_the_gap():
    """Two samples 2.4 s apart, a reading 1.4 s after the first: each is within 1.5 s of
    it, but the vehicle may have stopped at a waypoint and turned between them (seen in a
    `gpht run` at speedup 50, where the stub's positions came 2-4 s apart: the chord put a
    reading 2 m from where it was taken, and the GP, beside a measurement 1 m away, blew
    up). Only samples at most `max_gap_ms` apart place a reading."""
    pos = track(n=2, dt_ms=2400)
    h = history(pos, range(2))
    assert not positions_at(h, [1000 + 1400], max_gap_ms=1500).ok[0]
    assert positions_at(h, [1000 + 1400], max_gap_ms=2400).ok[0]
    assert positions_at(h, [1000], max_gap_ms=1500).ok[0]  # exactly at a sample


def test_an_interpolated_fix_carries_how_far_off_it_can_be():
    pos = track()  # 5 m/s, samples 200 ms apart
    h = history(pos, range(len(pos)))
    fixes = positions_at(h, [1000, 1100, 1150], max_gap_ms=500)
    # 0 at a sample; between two, twice the speed times the time to the nearer one.
    assert fixes.bound_m == pytest.approx([0.0, 2 * 5 * 0.1, 2 * 5 * 0.05])


def at(x: float, y: float, t_ms: int, speed: float) -> Position:
    lat, lon, _ = FRAME.to_geodetic(x, y)
    return Position(float(lat), float(lon), 20.0, 520.0, t_ms, 0.0, ground_speed=speed)


def test_a_sure_reading_wins_over_one_placed_on_a_chord_across_a_turn():
    """Seen in `gpht run` at speedup 100 on a loaded machine: the vehicle reached a
    point 0.9 m short of it, with an exact position and reading, then curved past it.
    The next position came 1 s later, and a reading between was placed on the chord,
    0.4 m from the point but truly a metre or more away: it was chosen, and stored
    where the field had another value. Nearest at worst, the exact reading wins."""
    point = np.array([0.40, 0.50])
    reached = at(0.391, 0.500, 10_000, speed=5.0)
    later = at(0.405, 0.506, 11_000, speed=5.0)
    hp = history([reached, later], range(2))
    hr = history([SensorReading("FIELD", v, t, 0.0) for v, t in
                  ((1.0, 10_000), (2.0, 10_500))], range(2))  # fmt: skip
    tag = Tagger(FRAME, near_m=3.0).nearest(point, hp, hr, at_ms=10_000)
    assert tag is not None and tag.time_boot_ms == 10_000 and tag.value == 1.0
    assert tag.distance_m == pytest.approx(0.9, abs=1e-3)
    # The chord's reading would have won on its apparent distance alone.
    mid = positions_at(hp, [10_500], max_gap_ms=1500)
    x, y = FRAME.from_geodetic(mid.lat[0], mid.lon[0])
    assert np.hypot(x - point[0], y - point[1]) * FRAME.metres_per_unit < 0.5
