"""Mission files: QGroundControl `.plan` (JSON) and `QGC WPL 110` `.waypoints` (text).

Both are read and written as the *vehicle's* item list for an autopilot, so that what
`read_*` returns can be uploaded as is:
- ArduPilot: item 0 is home. In a .plan, home is `plannedHomePosition` and the items
  list starts at the first real item (QGroundControl adds home back when it uploads);
  in a .waypoints file it is row 0.
- PX4: item 0 is the first real item. A .plan has no home item either, and a
  .waypoints file still has a home row 0 (the format requires it), which is dropped
  on reading.

.plan layout (what MAVSDK's importer needs): file version 1, mission version 2,
geoFence and rallyPoints version 2, params [p1, p2, p3, p4, lat, lon, alt] in degrees
with null for NaN. `.waypoints` columns: INDEX CURRENT FRAME COMMAND P1 P2 P3 P4 LAT LON
ALT AUTOCONTINUE, tab-separated; pymavlink's mavwp reads and writes the same format.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from .errors import MissionFileError
from .items import FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT, MissionItem, home_item, renumber
from .mav import mavlink

ARDUPILOT = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA  # 3
PX4 = mavlink.MAV_AUTOPILOT_PX4  # 12
QUADROTOR = mavlink.MAV_TYPE_QUADROTOR
WPL_HEADER = "QGC WPL 110"


@dataclass(frozen=True)
class PlanFile:
    """What a mission file holds: the vehicle's items, home and the firmware it is for."""

    items: list[MissionItem]
    home: tuple[float, float, float] | None  # lat, lon, alt AMSL
    autopilot: int  # MAV_AUTOPILOT: 3 ArduPilot, 12 PX4


def _split_home(
    items: Sequence[MissionItem], autopilot: int, home: Sequence[float] | None
) -> tuple[list[MissionItem], tuple | None]:
    """(items without a home item, home) for the autopilot's numbering."""
    items = list(items)
    if autopilot == ARDUPILOT:
        if not items:
            raise MissionFileError("an ArduPilot mission needs item 0 (home)")
        h = items[0]
        return items[1:], (h.lat, h.lon, h.alt) if home is None else tuple(home)
    return items, None if home is None else tuple(home)


def _num(v: float) -> float | None:
    return None if math.isnan(v) else v


def _unnum(v, where: str) -> float:
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise MissionFileError(f"{where}: expected a number or null, got {v!r}")
    return float(v)


# --- QGroundControl .plan -----------------------------------------------------------------
def plan_document(items: Sequence[MissionItem], autopilot: int,
                  home: Sequence[float] | None = None, *, vehicle_type: int = QUADROTOR,
                  cruise_speed: float = 10.0, hover_speed: float = 5.0) -> dict:  # fmt: skip
    """The .plan JSON document for the vehicle's `items` (see module docstring)."""
    rest, home = _split_home(items, autopilot, home)
    if home is None:  # PX4 without a known home: QGC wants one, use the first item's spot
        home = (rest[0].lat, rest[0].lon, 0.0) if rest else (0.0, 0.0, 0.0)
    out = []
    for i, it in enumerate(rest):
        params = [it.param1, it.param2, it.param3, it.param4, it.lat, it.lon, it.alt]
        out.append({
            "type": "SimpleItem",
            "autoContinue": it.autocontinue,
            "command": it.command,
            "frame": it.frame,
            "params": [_num(p) for p in params],
            "doJumpId": i + 1,
            "AMSLAltAboveTerrain": None,
            "Altitude": _num(it.alt),
            # QGC's AltitudeMode: 1 relative to home, 2 AMSL
            "AltitudeMode": 2 if it.frame == FRAME_GLOBAL else 1,
        })
    return {
        "fileType": "Plan",
        "groundStation": "QGroundControl",
        "version": 1,
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "mission": {
            "version": 2,
            "firmwareType": autopilot,
            "vehicleType": vehicle_type,
            "cruiseSpeed": cruise_speed,
            "hoverSpeed": hover_speed,
            "plannedHomePosition": list(home),
            "items": out,
        },
    }


def write_plan(path: str | Path, items: Sequence[MissionItem], autopilot: int,
               home: Sequence[float] | None = None, **kw) -> Path:  # fmt: skip
    """Write a QGroundControl .plan; returns the path."""
    path = Path(path)
    path.write_text(json.dumps(plan_document(items, autopilot, home, **kw), indent=2) + "\n")
    return path


def read_plan(path: str | Path) -> PlanFile:
    """Read a .plan into the vehicle's items for its firmwareType (SimpleItems only)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise MissionFileError(f"{path}: cannot read plan: {e}") from e
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise MissionFileError(f"{path}: not a QGroundControl plan (fileType != Plan)")
    if doc.get("version") != 1:
        raise MissionFileError(f"{path}: unsupported plan version {doc.get('version')!r}")
    mission = doc.get("mission")
    if not isinstance(mission, dict) or mission.get("version") != 2:
        raise MissionFileError(f"{path}: mission: expected version 2")
    autopilot = mission.get("firmwareType", PX4)
    home_raw = mission.get("plannedHomePosition")
    home = None
    if home_raw is not None:
        if not isinstance(home_raw, list) or len(home_raw) != 3:
            raise MissionFileError(f"{path}: plannedHomePosition: expected [lat, lon, alt]")
        home = tuple(_unnum(v, f"{path}: plannedHomePosition") for v in home_raw)
    items: list[MissionItem] = []
    if autopilot == ARDUPILOT:
        items.append(home_item(*(home or (0.0, 0.0, 0.0))))
    for i, raw in enumerate(mission.get("items", [])):
        where = f"{path}: mission.items[{i}]"
        if not isinstance(raw, dict) or raw.get("type") != "SimpleItem":
            raise MissionFileError(f"{where}: only SimpleItem is supported")
        params = raw.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise MissionFileError(f"{where}: params: expected 7 values")
        p = [_unnum(v, f"{where}.params") for v in params]
        try:
            items.append(MissionItem(
                seq=len(items), frame=int(raw["frame"]), command=int(raw["command"]),
                param1=p[0], param2=p[1], param3=p[2], param4=p[3],
                lat=p[4], lon=p[5], alt=p[6], autocontinue=bool(raw.get("autoContinue", True)),
            ))  # fmt: skip
        except (KeyError, TypeError, ValueError) as e:
            raise MissionFileError(f"{where}: {e}") from e
    return PlanFile(items, home, autopilot)


# --- QGC WPL 110 .waypoints ---------------------------------------------------------------
def _wpl_row(it: MissionItem, current: bool) -> str:
    # 8 decimals for lat/lon keep the 1e-7 degree wire resolution (mavwp writes 6).
    cols = [str(it.seq), str(int(current)), str(it.frame), str(it.command)]
    cols += [repr(v) if math.isnan(v) else f"{v:.8f}" for v in
             (it.param1, it.param2, it.param3, it.param4)]  # fmt: skip
    cols += [f"{it.lat:.8f}", f"{it.lon:.8f}", f"{it.alt:.6f}", str(int(it.autocontinue))]
    return "\t".join(cols)


def write_waypoints(path: str | Path, items: Sequence[MissionItem], autopilot: int,
                    home: Sequence[float] | None = None) -> Path:  # fmt: skip
    """Write a `QGC WPL 110` file; row 0 is home (ArduPilot's item 0, or `home` for PX4)."""
    path = Path(path)
    rest, home = _split_home(items, autopilot, home)
    if home is None:
        home = (rest[0].lat, rest[0].lon, 0.0) if rest else (0.0, 0.0, 0.0)
    rows = [home_item(*home)] + renumber(rest, 1)
    if autopilot == ARDUPILOT:
        rows[0] = items[0]  # keep ArduPilot's own item 0 as it is
    lines = [WPL_HEADER] + [_wpl_row(r, current=r.seq == 0) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def read_waypoints(path: str | Path, autopilot: int = ARDUPILOT) -> PlanFile:
    """Read a `QGC WPL 110` file as the vehicle's items for `autopilot`."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise MissionFileError(f"{path}: cannot read waypoints: {e}") from e
    if not lines or not lines[0].startswith("QGC WPL 110"):
        raise MissionFileError(f"{path}: first line must be '{WPL_HEADER}'")
    rows: list[MissionItem] = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip() or line.startswith("#"):
            continue
        cols = line.split()
        if len(cols) != 12:
            raise MissionFileError(f"{path}:{n}: expected 12 columns, got {len(cols)}")
        try:
            frame, command = int(cols[2]), int(cols[3])
            p = [float(c) for c in cols[4:11]]
            auto = bool(int(cols[11]))
        except ValueError as e:
            raise MissionFileError(f"{path}:{n}: {e}") from e
        if not rows and command == 0:
            command = MAV_CMD_NAV_WAYPOINT  # Mission Planner writes its home row as command 0
        rows.append(MissionItem(len(rows), frame, command, *p[:4], lat=p[4], lon=p[5],
                                alt=p[6], autocontinue=auto))  # fmt: skip
    if not rows:
        raise MissionFileError(f"{path}: no home row")
    home = (rows[0].lat, rows[0].lon, rows[0].alt)
    items = rows if autopilot == ARDUPILOT else renumber(rows[1:])
    return PlanFile(items, home, autopilot)
