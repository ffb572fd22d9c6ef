"""Mission items: the `MissionItem` model and the waypoint-mission builder.

A `MissionItem` holds what MISSION_ITEM_INT carries, in the units a person reads
(degrees, metres). Values are rounded to what the wire can carry (lat/lon to 1e-7 degree,
params and altitude to float32) when the item is made, so that an uploaded mission and
the same mission downloaded again compare equal, and NaN equals NaN (QGroundControl and
PX4 use NaN for "unset", e.g. param4 yaw).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import astuple, dataclass, field, fields, replace

import numpy as np

from .autopilot import Autopilot
from .mav import mavlink

MAV_CMD_NAV_WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT  # 16
FRAME_GLOBAL = mavlink.MAV_FRAME_GLOBAL  # 0: altitude AMSL (ArduPilot's home item)
# 3, not the deprecated _INT variant 6: QGroundControl writes 3 and both autopilots accept it.
FRAME_GLOBAL_RELATIVE_ALT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
_GLOBAL_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}

# The deprecated _INT frames mean what the frames without the suffix mean (MISSION_ITEM_INT
# carries integer lat/lon either way), and PX4 reports an item sent in frame 3 as 6.
_SAME_FRAME = {
    mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}


def _f32(v: float) -> float:
    return float(np.float32(v))


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


@dataclass(frozen=True, eq=False)
class MissionItem:
    """One mission item (MAV_CMD in `command`, position in lat/lon degrees and alt metres)."""

    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    lat: float = 0.0  # degrees (x of MISSION_ITEM_INT / 1e7 in global frames)
    lon: float = 0.0  # degrees
    alt: float = 0.0  # metres, in the frame's reference
    autocontinue: bool = True
    mission_type: int = field(default=mavlink.MAV_MISSION_TYPE_MISSION)

    def __post_init__(self) -> None:
        for name in ("param1", "param2", "param3", "param4", "alt"):
            object.__setattr__(self, name, _f32(getattr(self, name)))
        if self.frame in _GLOBAL_FRAMES:
            object.__setattr__(self, "lat", self.x_int / 1e7)
            object.__setattr__(self, "lon", self.y_int / 1e7)
        else:  # local frames carry x/y in metres * 1e4 as int32 on the wire
            object.__setattr__(self, "lat", self.x_int / 1e4)
            object.__setattr__(self, "lon", self.y_int / 1e4)
        object.__setattr__(self, "autocontinue", bool(self.autocontinue))

    @property
    def _scale(self) -> float:
        return 1e7 if self.frame in _GLOBAL_FRAMES else 1e4

    @property
    def x_int(self) -> int:
        return 0 if math.isnan(self.lat) else int(round(self.lat * self._scale))

    @property
    def y_int(self) -> int:
        return 0 if math.isnan(self.lon) else int(round(self.lon * self._scale))

    def __eq__(self, other: object) -> bool:
        """Field by field (floats as float32, as on the wire), a deprecated _INT frame
        equal to the frame it stands for."""
        if not isinstance(other, MissionItem):
            return NotImplemented
        return all(
            _same(a, b) if isinstance(a, float) else a == b
            for a, b in zip(self._fields(), other._fields(), strict=True)
        )

    def _fields(self) -> tuple:
        return tuple(_SAME_FRAME.get(v, v) if name == "frame" else v
                     for name, v in zip(_FIELD_NAMES, astuple(self), strict=True))

    def __hash__(self) -> int:
        return hash((self.seq, self.command, self.x_int, self.y_int))

    def with_seq(self, seq: int) -> MissionItem:
        return replace(self, seq=seq)

    def to_msg(self, target_system: int, target_component: int, current: bool = False):
        """This item as a MISSION_ITEM_INT message object (for `mav.send`)."""
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command,
            int(current), int(self.autocontinue),
            self.param1, self.param2, self.param3, self.param4,
            self.x_int, self.y_int, self.alt, self.mission_type,
        )  # fmt: skip

    @classmethod
    def from_msg(cls, msg) -> MissionItem:
        """From a MISSION_ITEM_INT or (legacy, float lat/lon) MISSION_ITEM message."""
        item = cls(
            seq=msg.seq, frame=msg.frame, command=msg.command,
            param1=msg.param1, param2=msg.param2, param3=msg.param3, param4=msg.param4,
            lat=0.0, lon=0.0, alt=msg.z, autocontinue=bool(msg.autocontinue),
            mission_type=getattr(msg, "mission_type", mavlink.MAV_MISSION_TYPE_MISSION),
        )  # fmt: skip
        if msg.get_type() == "MISSION_ITEM_INT":
            return replace(item, lat=msg.x / item._scale, lon=msg.y / item._scale)
        return replace(item, lat=msg.x, lon=msg.y)


def waypoint(seq: int, lat: float, lon: float, rel_alt: float, acceptance_m: float,
             yaw: float = 0.0) -> MissionItem:  # fmt: skip
    """A NAV_WAYPOINT at `rel_alt` metres above home, reached within `acceptance_m`."""
    return MissionItem(
        seq=seq, frame=FRAME_GLOBAL_RELATIVE_ALT, command=MAV_CMD_NAV_WAYPOINT,
        param1=0.0, param2=acceptance_m, param3=0.0, param4=yaw,
        lat=lat, lon=lon, alt=rel_alt,
    )  # fmt: skip


def home_item(lat: float, lon: float, alt_amsl: float) -> MissionItem:
    """ArduPilot's item 0: home, a NAV_WAYPOINT in MAV_FRAME_GLOBAL (AMSL)."""
    return MissionItem(seq=0, frame=FRAME_GLOBAL, command=MAV_CMD_NAV_WAYPOINT,
                       lat=lat, lon=lon, alt=alt_amsl)  # fmt: skip


def build_waypoint_mission(
    points: Iterable[Sequence[float]],
    autopilot: Autopilot,
    acceptance_m: float,
    home: Sequence[float] | None = None,
) -> list[MissionItem]:
    """A waypoint mission through `points` [(lat, lon, rel_alt), ...] for an autopilot.

    On ArduPilot item 0 is home (`home` = (lat, lon, alt AMSL); ArduPilot replaces it by
    its own home, so when `home` is None the first point at altitude 0 is used), and the
    waypoints are items 1..n. On PX4 the waypoints are items 0..n-1 and `home` is unused.
    Use `waypoint_seq(autopilot, i)` to map waypoint i to its mission seq.
    """
    pts = [tuple(map(float, p)) for p in points]
    for p in pts:
        if len(p) != 3 or not all(math.isfinite(v) for v in p):
            raise ValueError(f"waypoint {p!r}: expected finite (lat, lon, rel_alt)")
    if not acceptance_m > 0:
        raise ValueError(f"acceptance radius must be > 0 m, got {acceptance_m}")
    items: list[MissionItem] = []
    if autopilot.home_is_item0:
        if home is None:
            home = (pts[0][0], pts[0][1], 0.0) if pts else (0.0, 0.0, 0.0)
        items.append(home_item(*home))
    for lat, lon, alt in pts:
        items.append(waypoint(len(items), lat, lon, alt, acceptance_m))
    return items


_FIELD_NAMES = tuple(f.name for f in fields(MissionItem))


def as_stored(item: MissionItem, autopilot: Autopilot) -> MissionItem:
    """`item` as `autopilot` keeps it, and so reports it in a download."""
    if autopilot.waypoint_keeps_delay_only and item.command == MAV_CMD_NAV_WAYPOINT:
        delay = float(int(item.param1)) if math.isfinite(item.param1) else item.param1
        return replace(item, param1=delay, param2=0.0, param3=0.0, param4=0.0)
    return item


def waypoint_seq(autopilot: Autopilot, index: int) -> int:
    """The mission seq of waypoint `index` (0-based) in a mission from build_waypoint_mission."""
    return index + 1 if autopilot.home_is_item0 else index


def renumber(items: Iterable[MissionItem], start: int = 0) -> list[MissionItem]:
    """The items with contiguous seq from `start`."""
    return [it.with_seq(start + i) for i, it in enumerate(items)]


def changed_span(old: Sequence[MissionItem], new: Sequence[MissionItem]) -> tuple[int, int] | None:
    """The first and last index at which two equally long missions differ (None: equal).
    A partial write of that span turns `old` into `new`."""
    if len(old) != len(new):
        raise ValueError(f"missions of {len(old)} and {len(new)} items have no common span")
    diff = [i for i, (a, b) in enumerate(zip(old, new, strict=True)) if a != b]
    return (diff[0], diff[-1]) if diff else None
