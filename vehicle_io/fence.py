"""Geofences: the `Fence` model and its MAVLink mission items (mission type FENCE).

A `Fence` is a survey area with its no-fly zones: inclusion polygons (the vehicle must
stay inside them; ArduPilot and PX4 both require it to be inside every one), exclusion
polygons and exclusion circles (it must stay out of each). On the wire it is a mission
of type MAV_MISSION_TYPE_FENCE, sent and read with the ordinary mission protocol
(`mission.UploadTx` / `DownloadTx` with `mission_type=FENCE`):

- each polygon vertex is one MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION (or _EXCLUSION)
  item whose param1 is the polygon's vertex count, its vertices in order;
- each circle is one MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION item, param1 the radius in
  metres;
- frame MAV_FRAME_GLOBAL, lat/lon as degE7 integers, altitude 0 (both autopilots keep
  no altitude for these items; ArduPilot reports frame 0 and z 0 when read back).

Coordinates are rounded to what the wire carries (1e-7 degree, radius to float32) when
a `Fence` is made, so an uploaded fence and the one downloaded compare equal. A `Fence`
does not judge its own shapes (a 2-vertex polygon can be built): the vehicle does, and
its refusal names its MAV_MISSION_RESULT (`errors.MissionRejectedError`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from .errors import MissionError
from .items import FRAME_GLOBAL, MissionItem
from .mav import mavlink

FENCE = mavlink.MAV_MISSION_TYPE_FENCE
INCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION  # 5001
EXCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION  # 5002
CIRCLE_EXCLUSION = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION  # 5004

Polygon = tuple[tuple[float, float], ...]


def _deg(v: float) -> float:
    # The same rounding as MissionItem's, so that a vertex survives the trip unchanged.
    return int(round(float(v) * 1e7)) / 1e7


def _polygon(vertices: Iterable[Sequence[float]]) -> Polygon:
    out = []
    for v in vertices:
        if len(v) != 2:
            raise ValueError(f"fence vertex {tuple(v)!r}: expected (lat, lon)")
        out.append((_deg(v[0]), _deg(v[1])))
    return tuple(out)


@dataclass(frozen=True)
class Fence:
    """Inclusion polygons, exclusion polygons and exclusion circles, in degrees and
    metres: polygons are ((lat, lon), ...) in order, circles (lat, lon, radius_m)."""

    inclusions: tuple[Polygon, ...] = ()
    exclusions: tuple[Polygon, ...] = ()
    circles: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "inclusions", tuple(_polygon(p) for p in self.inclusions))
        object.__setattr__(self, "exclusions", tuple(_polygon(p) for p in self.exclusions))
        circles = []
        for c in self.circles:
            if len(c) != 3:
                raise ValueError(f"fence circle {tuple(c)!r}: expected (lat, lon, radius_m)")
            circles.append((_deg(c[0]), _deg(c[1]), float(np.float32(c[2]))))
        object.__setattr__(self, "circles", tuple(circles))

    @property
    def empty(self) -> bool:
        return not (self.inclusions or self.exclusions or self.circles)


def fence_items(fence: Fence) -> list[MissionItem]:
    """The fence as mission items of type FENCE, seq 0..n-1: inclusion polygons, then
    exclusion polygons, then circles."""
    items: list[MissionItem] = []

    def add(command: int, param1: float, lat: float, lon: float) -> None:
        items.append(MissionItem(seq=len(items), frame=FRAME_GLOBAL, command=command,
                                 param1=param1, lat=lat, lon=lon, alt=0.0,
                                 mission_type=FENCE))  # fmt: skip

    for command, polygons in ((INCLUSION, fence.inclusions), (EXCLUSION, fence.exclusions)):
        for poly in polygons:
            for lat, lon in poly:
                add(command, len(poly), lat, lon)
    for lat, lon, radius in fence.circles:
        add(CIRCLE_EXCLUSION, radius, lat, lon)
    return items


def fence_from_items(items: Sequence[MissionItem]) -> Fence:
    """A downloaded FENCE mission back as a `Fence`. Raises `MissionError` for what this
    model cannot hold (other commands, such as inclusion circles or a return point) and
    for polygons whose vertex counts do not add up."""
    inclusions: list[Polygon] = []
    exclusions: list[Polygon] = []
    circles: list[tuple[float, float, float]] = []
    i = 0
    while i < len(items):
        it = items[i]
        if it.command == CIRCLE_EXCLUSION:
            circles.append((it.lat, it.lon, it.param1))
            i += 1
            continue
        if it.command not in (INCLUSION, EXCLUSION):
            raise MissionError(f"fence item {it.seq}: command {it.command} is not a polygon "
                               "vertex or an exclusion circle")
        n = int(round(it.param1))
        run = list(items[i:i + n])
        if n < 1 or len(run) < n or any(
            r.command != it.command or int(round(r.param1)) != n for r in run
        ):
            raise MissionError(f"fence item {it.seq}: a polygon of {n} vertices does not "
                               "match the items that follow")
        poly = tuple((r.lat, r.lon) for r in run)
        (inclusions if it.command == INCLUSION else exclusions).append(poly)
        i += n
    return Fence(tuple(inclusions), tuple(exclusions), tuple(circles))
