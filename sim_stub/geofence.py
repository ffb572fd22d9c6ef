"""The stub vehicle's geofence: the stored FENCE mission, how each autopilot judges an
uploaded one, its fence parameters, and whether the true position breaches it.

What is judged, as the autopilots' sources do (the personality's `FenceRules` says
which autopilot does what):

- each item as it arrives (`check_item`): a global frame (else UNSUPPORTED_FRAME), a
  fence command (vertex of an inclusion or exclusion polygon, inclusion or exclusion
  circle, return point; else UNSUPPORTED), a vertex count of at most 255 (else
  INVALID_PARAM1) (ArduPilot's MissionItemProtocol_Fence); PX4 also refuses a polygon
  vertex whose count is below 3 right there (MAV_MISSION_ERROR, mavlink_mission.cpp);
- ArduPilot, once the last item is in (`validate`, AC_PolyFence_loader's
  validate_fence): every polygon has at least 3 vertices and as many items in a row of
  its type as its count says, every circle a positive radius, at most one return
  point, lat/lon in range; otherwise MAV_MISSION_ERROR with its warning texts.

The breach check (`breach`) follows both autopilots: the vehicle must be inside every
inclusion polygon and circle and outside every exclusion polygon and circle, and on
ArduPilot with FENCE_TYPE's circle bit within FENCE_RADIUS of home. Shapes are shapely
geometries in the stub's local East-North-Up metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import shapely
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub import personality as pm
from sim_stub.vehicle import MissionItem
from vehicle_io.geodesy import GeoFrame

FENCE = mavlink.MAV_MISSION_TYPE_FENCE
INCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
EXCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRCLE_INCLUSION = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
CIRCLE_EXCLUSION = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
RETURN_POINT = mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT
FENCE_COMMANDS = {INCLUSION, EXCLUSION, CIRCLE_INCLUSION, CIRCLE_EXCLUSION, RETURN_POINT}
GLOBAL_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}  # fmt: skip
MAX_FENCE_ITEMS = 256  # of the order of ArduCopter SITL's fence storage
ERROR = mavlink.MAV_MISSION_ERROR
WARNING = mavlink.MAV_SEVERITY_WARNING


@dataclass(frozen=True)
class Breach:
    """A position outside the fence: which kind of shape, and how far outside (m)."""

    shape: str  # "inclusion", "exclusion", "circle", "home circle"
    distance_m: float


def _latlon_ok(it: MissionItem) -> bool:
    return -90e7 <= it.x <= 90e7 and -180e7 <= it.y <= 180e7


def validate(items: list[MissionItem]) -> list[str]:
    """ArduPilot's checks of a whole uploaded fence: the warning texts it sends, empty
    when the fence is good."""
    expecting, left, count = None, 0, 0
    returns = 0
    for it in items:
        if it.command in (INCLUSION, EXCLUSION):
            n = int(it.param1)
            if n < 3:
                return [f"Invalid vertex count ({n})"]
            if left == 0:
                expecting, left, count = it.command, n, n
            elif it.command != expecting:
                return [f"Received incorrect vertex type (want={expecting} got={it.command})"]
            elif n != count:
                return [f"Unexpected vertex count want={count} got={n}"]
            left -= 1
        elif left:
            return [f"Received incorrect type (want={expecting} got={it.command})"]
        elif it.command in (CIRCLE_INCLUSION, CIRCLE_EXCLUSION) and not it.param1 > 0:
            return ["Non-positive circle radius"]
        elif it.command == RETURN_POINT:
            returns += 1
            if returns > 1:
                return ["Multiple return points"]
        if not _latlon_ok(it):
            return ["Bad lat or lon"]
    if left:
        return ["Incorrect item count"]
    return []


class Geofence:
    """One vehicle's fence: its items, its parameters, its shapes and its breach state."""

    def __init__(self, personality: pm.Personality, geo: GeoFrame) -> None:
        self.rules = personality.fence
        self.geo = geo
        self.items: list[MissionItem] = []
        self.params: dict[str, int] = {k: d for k, (d, _) in self.rules.params.items()}
        self._inclusions: list[shapely.Polygon] = []
        self._exclusions: list[shapely.Polygon] = []
        self._circles: list[tuple[shapely.Point, float, bool]] = []  # centre, r, inclusion
        self.breached = False
        self.breach_count = 0
        self.breach_time_ms = 0

    # ---- upload ---------------------------------------------------------------------

    def check_item(self, m) -> tuple[MissionItem | None, int]:
        """A received fence item -> (item, MAV_MISSION_ACCEPTED) or (None, the error)."""
        if m.get_type() == "MISSION_ITEM_INT":
            x, y = int(m.x), int(m.y)
        else:  # MISSION_ITEM carries degrees as floats
            x = round(m.x * 1e7) if math.isfinite(m.x) else 0
            y = round(m.y * 1e7) if math.isfinite(m.y) else 0
        if m.frame not in GLOBAL_FRAMES:
            return None, mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        if m.command not in FENCE_COMMANDS:
            return None, mavlink.MAV_MISSION_UNSUPPORTED
        polygon = m.command in (INCLUSION, EXCLUSION)
        if polygon and not m.param1 <= 255:  # NaN fails too
            return None, mavlink.MAV_MISSION_INVALID_PARAM1
        p1 = float(m.param1)
        if polygon:  # stored as a vertex count, as both autopilots keep it
            p1 = float(int(m.param1 + 0.5)) if m.param1 > 0 else 0.0
            if not self.rules.validates_whole and p1 < 3:
                return None, ERROR  # PX4: "Fence: too few vertices"
        # ArduPilot keeps neither frame nor altitude: it reports frame 0 and z 0.
        item = MissionItem(m.seq, mavlink.MAV_FRAME_GLOBAL, m.command, 0, 1, p1, 0.0, 0.0,
                           0.0, x, y, 0.0, FENCE)  # fmt: skip
        return item, mavlink.MAV_MISSION_ACCEPTED

    def complete(self, items: list[MissionItem]) -> list[str]:
        """An upload's last item is in: the texts refusing it (ArduPilot's whole-fence
        checks), or [] once the items are stored."""
        if self.rules.validates_whole:
            texts = validate(items)
            if texts:
                return [*texts, "Fence validation failed"]
        self.store(items)
        return []

    def store(self, items: list[MissionItem]) -> None:
        self.items = [MissionItem(i, it.frame, it.command, 0, 1, it.param1, 0.0, 0.0, 0.0,
                                  it.x, it.y, 0.0, FENCE) for i, it in enumerate(items)]
        self._inclusions, self._exclusions, self._circles = [], [], []
        i = 0
        while i < len(self.items):
            it = self.items[i]
            if it.command in (INCLUSION, EXCLUSION):
                n = max(int(it.param1), 1)
                ring = [self._enu(v) for v in self.items[i:i + n]]
                if len(ring) >= 3:
                    poly = shapely.Polygon(ring)
                    shapely.prepare(poly)
                    (self._inclusions if it.command == INCLUSION else self._exclusions).append(
                        poly)
                i += n
                continue
            if it.command in (CIRCLE_INCLUSION, CIRCLE_EXCLUSION):
                self._circles.append((shapely.Point(self._enu(it)), float(it.param1),
                                      it.command == CIRCLE_INCLUSION))  # fmt: skip
            i += 1
        self.breached = False

    def clear(self) -> None:
        self.store([])

    def _enu(self, it: MissionItem) -> tuple[float, float]:
        x, y = self.geo.from_geodetic(it.x / 1e7, it.y / 1e7)
        e, n = self.geo.to_enu(x, y)
        return float(e), float(n)

    # ---- parameters -----------------------------------------------------------------

    def set_param(self, name: str, value: float) -> bool:
        """PARAM_SET of a fence parameter; False (value kept) for one it does not take."""
        _, accepted = self.rules.params[name]
        if not math.isfinite(value) or int(round(value)) not in accepted:
            return False
        self.params[name] = int(round(value))
        return True

    @property
    def active(self) -> bool:
        """Whether the fence is checked: the uploaded shapes (ArduPilot: FENCE_ENABLE and
        the polygon bit of FENCE_TYPE; PX4: any action but None), or ArduPilot's circle
        round home (FENCE_ENABLE and the circle bit)."""
        r = self.rules
        if r.enable_param and not self.params[r.enable_param]:
            return False
        if self._home_radius() is not None:
            return True
        if not (self._inclusions or self._exclusions or self._circles):
            return False
        if not self._shapes_on():
            return False
        return self.params[r.action_param] != 0 or r.enable_param is not None

    def _home_radius(self) -> float | None:
        """FENCE_RADIUS while the circle round home is on (enabled and its bit set)."""
        r = self.rules
        if not (r.radius_param and r.type_param and self.params[r.type_param] & r.circle_bit):
            return None
        if r.enable_param and not self.params[r.enable_param]:
            return None
        return float(self.params[r.radius_param])

    def _shapes_on(self) -> bool:
        """Whether the type bitmask (ArduPilot's FENCE_TYPE) lets the uploaded shapes be
        checked."""
        r = self.rules
        return not r.type_param or bool(self.params[r.type_param] & r.type_bit)

    @property
    def enabled(self) -> bool:
        """FENCE_STATUS goes out only while the fence is enabled (GCS_Fence.cpp)."""
        r = self.rules
        return bool(self.params[r.enable_param]) if r.enable_param else self.active

    def action(self) -> str | None:
        """The canonical mode the breach action switches to (None: report only)."""
        return self.rules.actions.get(self.params[self.rules.action_param])

    # ---- breach ---------------------------------------------------------------------

    def breach(self, east: float, north: float,
               home: tuple[float, float] = (0.0, 0.0)) -> Breach | None:
        """Where the point (ENU metres) breaks the fence, or None inside it; `home` (ENU)
        is the centre of ArduCopter's circle round home."""
        radius = self._home_radius()
        away = math.hypot(east - home[0], north - home[1])
        if radius is not None and away > radius:
            return Breach("home circle", away - radius)
        if not self._shapes_on():
            return None
        p = shapely.Point(east, north)
        for poly in self._exclusions:
            if shapely.contains_xy(poly, east, north):
                return Breach("exclusion", float(poly.exterior.distance(p)))
        for centre, r, inclusion in self._circles:
            d = float(centre.distance(p))
            if not inclusion and d < r:
                return Breach("circle", r - d)
            if inclusion and d > r:
                return Breach("inclusion", d - r)
        for poly in self._inclusions:
            if not shapely.contains_xy(poly, east, north):
                return Breach("inclusion", float(poly.exterior.distance(p)))
        return None
