"""Survey areas drawn on a map: reading them, and the region a team may fly over.

A scenario's `[area]` names a GeoJSON file (RFC 7946: positions are [lon, lat]) or a
QGroundControl .plan (its geoFence: positions are [lat, lon]) and may add no-fly zones.
This module reads what was drawn, projects it onto the local East-North-Up plane at the
south-west corner of the area's lat/lon bounding box (`vehicle_io.geodesy.GeoFrame`, with
one domain unit to the metre), and builds `Area`: the allowed region in domain metres
(the area minus every no-fly zone) and, for a vehicle's fence, what was read in lat/lon.
The domain is then x = [0, W], y = [0, H] metres, the area's projected bounding box.

Errors are `AreaError`, one line naming the problem; the scenario loader turns them into
`ScenarioError`.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from planner.scenario.grid import Grid
from planner.scenario.schema import AreaSpec
from vehicle_io.geodesy import GeoFrame

LatLon = tuple[float, float]
Ring = tuple[LatLon, ...]

# Beyond this the tangent plane at one corner misplaces the far side by metres (the
# plane drops about d^2 / 2R below the ground: 50 km gives 196 m of height error, and the
# horizontal error grows with it), so a larger area needs a real map projection.
MAX_ACROSS_M = 50_000.0

# The polygon that stands for a no-fly circle: 4 x CIRCLE_QUAD_SEGS sides, drawn around
# the circle rather than inside it, so no point of the true circle is ever allowed.
CIRCLE_QUAD_SEGS = 16


class AreaError(ValueError):
    """An area that cannot be used; the message is one line naming the problem."""


@dataclass(frozen=True)
class NoFly:
    """One no-fly zone as it was read, in lat/lon: a polygon, or a circle."""

    polygon: Ring | None = None
    circle: tuple[float, float, float] | None = None  # (lat, lon, radius_m)


@dataclass(frozen=True)
class Drawn:
    """What an area file holds, in lat/lon: the area's polygons and its no-fly zones."""

    boundary: tuple[Ring, ...]
    nofly: tuple[NoFly, ...]


@dataclass(frozen=True)
class Area:
    """The survey area of a scenario, in domain metres and as read in lat/lon.

    allowed         the area minus every no-fly zone (shapely, domain metres)
    nofly           the union of the no-fly zones (shapely, domain metres)
    boundary_latlon the area's polygons as read: the .plan's inclusion polygons, or the
                    GeoJSON polygon's exterior ring; each a tuple of (lat, lon)
    nofly_latlon    the no-fly zones as read: the GeoJSON polygon's holes or the .plan's
                    exclusion polygons and circles, then the scenario's [[area.nofly]]
    """

    allowed: BaseGeometry
    nofly: BaseGeometry
    boundary_latlon: tuple[Ring, ...]
    nofly_latlon: tuple[NoFly, ...]

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether each point (m, 2) of the domain lies inside the allowed region (its
        edge, the area's edge and a no-fly zone's, is outside)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        shapely.prepare(self.allowed)  # once; a pickled copy arrives unprepared
        return np.asarray(shapely.contains_xy(self.allowed, p[:, 0], p[:, 1]), dtype=bool)

    def forbidden_mask(self, grid: Grid, margin_m: float = 0.0) -> np.ndarray:
        """True at each test-grid node outside the area or inside a no-fly zone (or
        within `margin_m` of one); shape grid.shape, row-major with y as rows (the order
        of `Grid.points`)."""
        region = self.allowed if margin_m <= 0 else self.allowed.buffer(-margin_m)
        return ~shapely.contains_xy(region, *grid.points().T).reshape(grid.shape)

    def why_outside(self, x: float, y: float) -> str:
        """What keeps a domain point out of the allowed region, for an error message."""
        if shapely.intersects_xy(self.nofly, x, y):
            return "inside a no-fly zone"
        return "outside the area"


def grid(x_range: tuple[float, float], y_range: tuple[float, float], cell_m: float) -> Grid:
    """The test grid of an area's domain: nodes `cell_m` apart (to the nearest whole
    number of cells a side), the same spacing both ways."""
    nx, ny = grid_size(x_range[1] - x_range[0], y_range[1] - y_range[0], cell_m)
    return Grid((float(x_range[0]), float(x_range[1])), (float(y_range[0]), float(y_range[1])),
                nx, ny)


def grid_size(width_m: float, height_m: float, cell_m: float) -> tuple[int, int]:
    """(nx, ny): the number of test-grid nodes along x and along y."""
    return round(width_m / cell_m) + 1, round(height_m / cell_m) + 1


def draw_inside(area: Area, n: int, draw: Callable[[int], np.ndarray]) -> np.ndarray:
    """The first `n` points of the sequence `draw` (called with a count, giving that
    many more points) that lie in the allowed region, in the sequence's order."""
    kept: list[np.ndarray] = []
    have, batch, drawn = 0, max(64, 2 * n), 0
    while have < n:
        if drawn > 10_000_000:
            raise AreaError(f"area: too little room left to place {n} points inside it")
        pts = np.asarray(draw(batch), dtype=float)
        drawn += batch
        inside = pts[area.contains(pts)]
        kept.append(inside)
        have += len(inside)
        batch *= 2
    return np.concatenate(kept)[:n]


def from_table(table: AreaSpec | None, base_dir: Path | None,
               alt0: float) -> tuple[Area, GeoFrame] | None:
    """The area a validated `[area]` table describes and the frame it sets (origin at
    the south-west corner, domain [0, W] x [0, H] metres), or None without a table."""
    if table is None:
        return None
    assert table.file is not None  # the loader requires it
    p = Path(table.file)
    if base_dir is not None and not p.is_absolute():
        p = base_dir / p
    return build(read(p), table.nofly, alt0)


# --- reading files -------------------------------------------------------------------


def read(path: Path) -> Drawn:
    """A GeoJSON or QGroundControl .plan file, told apart by its content."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise AreaError(f"area.file: {path} is neither GeoJSON nor a QGroundControl .plan "
                        "(not text)") from None
    except OSError as exc:
        raise AreaError(f"area.file: cannot read {path}: {exc.strerror}") from None
    try:
        doc = json.loads(text)
    except ValueError:
        raise AreaError(f"area.file: {path} is neither GeoJSON nor a QGroundControl .plan "
                        "(not JSON)") from None
    if isinstance(doc, dict) and ("geoFence" in doc or doc.get("fileType") == "Plan"):
        return _plan(doc, f"area.file: {path}")
    if isinstance(doc, dict) and doc.get("type") in _GEOJSON_TYPES:
        return _geojson(doc, f"area.file: {path}")
    raise AreaError(f"area.file: {path} is neither GeoJSON (a Polygon, MultiPolygon, Feature "
                    "or FeatureCollection) nor a QGroundControl .plan (a geoFence)")


_GEOJSON_TYPES = ("Polygon", "MultiPolygon", "Feature", "FeatureCollection",
                  "GeometryCollection", "Point", "MultiPoint", "LineString",
                  "MultiLineString")


def _geojson(doc: dict[str, Any], where: str) -> Drawn:
    geometry = _first_polygonal(doc)
    if geometry is None:
        raise AreaError(f"{where}: no Polygon or MultiPolygon in the GeoJSON")
    coords = geometry.get("coordinates")
    if geometry["type"] == "MultiPolygon":
        if not isinstance(coords, list) or not coords:
            raise AreaError(f"{where}: the MultiPolygon has no polygons")
        coords = coords[0]
    if not isinstance(coords, list) or not coords:
        raise AreaError(f"{where}: the Polygon has no rings")
    rings = [_ring(r, f"{where}: ring {i}", lon_first=True) for i, r in enumerate(coords)]
    return Drawn(boundary=(rings[0],), nofly=tuple(NoFly(polygon=h) for h in rings[1:]))


def _first_polygonal(doc: Any) -> dict[str, Any] | None:
    if not isinstance(doc, dict):
        return None
    kind = doc.get("type")
    if kind in ("Polygon", "MultiPolygon"):
        return doc
    if kind == "Feature":
        return _first_polygonal(doc.get("geometry"))
    if kind == "FeatureCollection":
        for feature in doc.get("features") or []:
            found = _first_polygonal(feature)
            if found is not None:
                return found
    return None


def _plan(doc: dict[str, Any], where: str) -> Drawn:
    fence = doc.get("geoFence")
    if not isinstance(fence, dict):
        raise AreaError(f"{where}: the .plan has no geoFence")
    boundary: list[Ring] = []
    nofly: list[NoFly] = []
    polygons = fence.get("polygons") or []
    circles = fence.get("circles") or []
    if not isinstance(polygons, list) or not isinstance(circles, list):
        raise AreaError(f"{where}: geoFence.polygons and geoFence.circles must be lists")
    for i, entry in enumerate(polygons):
        w = f"{where}: geoFence.polygons[{i}]"
        if not isinstance(entry, dict) or not isinstance(entry.get("inclusion"), bool):
            raise AreaError(f"{w}: expected {{inclusion: true|false, polygon: [[lat, lon], ...]}}")
        ring = _ring(entry.get("polygon"), w, lon_first=False)
        if entry["inclusion"]:
            boundary.append(ring)
        else:
            nofly.append(NoFly(polygon=ring))
    for i, entry in enumerate(circles):
        w = f"{where}: geoFence.circles[{i}]"
        circle = entry.get("circle") if isinstance(entry, dict) else None
        if not isinstance(circle, dict) or not isinstance(entry.get("inclusion"), bool):
            raise AreaError(f"{w}: expected {{inclusion, circle: {{center: [lat, lon], "
                            "radius}}}")
        if entry["inclusion"]:
            raise AreaError(f"{w}: an inclusion circle cannot be a survey area "
                            "(draw the area as an inclusion polygon)")
        lat, lon = _position(circle.get("center"), f"{w}.circle.center", lon_first=False)
        nofly.append(NoFly(circle=(lat, lon, radius(circle.get("radius"),
                                                    f"{w}.circle.radius"))))
    if not boundary:
        raise AreaError(f"{where}: the geoFence has no inclusion polygon to be the area")
    return Drawn(boundary=tuple(boundary), nofly=tuple(nofly))


def _ring(v: Any, where: str, lon_first: bool) -> Ring:
    if not isinstance(v, list):
        raise AreaError(f"{where}: expected a list of positions, got {_short(v)}")
    ring = [_position(p, f"{where}[{i}]", lon_first) for i, p in enumerate(v)]
    if len(ring) > 1 and ring[0] == ring[-1]:
        ring.pop()  # GeoJSON closes its rings; a .plan does not
    if len(set(ring)) < 3:
        raise AreaError(f"{where}: a polygon needs at least 3 distinct vertices")
    return tuple(ring)


def _position(p: Any, where: str, lon_first: bool) -> LatLon:
    if (not isinstance(p, list) or len(p) < 2
            or not all(_is_number(c) for c in p[:2])):
        order = "[lon, lat]" if lon_first else "[lat, lon]"
        raise AreaError(f"{where}: expected a position {order}, got {_short(p)}")
    lat, lon = (float(p[1]), float(p[0])) if lon_first else (float(p[0]), float(p[1]))
    return latlon(lat, lon, where)


def latlon(lat: float, lon: float, where: str) -> LatLon:
    """A checked (lat, lon) in degrees."""
    if not -90.0 <= lat <= 90.0:
        raise AreaError(f"{where}: latitude {lat:g} is not in [-90, 90]")
    if not -180.0 <= lon <= 180.0:
        raise AreaError(f"{where}: longitude {lon:g} is not in [-180, 180]")
    return (lat, lon)


def radius(v: Any, where: str) -> float:
    """A checked circle radius in metres (> 0)."""
    if not _is_number(v) or not float(v) > 0:
        raise AreaError(f"{where}: a circle's radius must be a number of metres > 0, "
                        f"got {_short(v)}")
    return float(v)


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


# --- projecting and combining --------------------------------------------------------


def build(drawn: Drawn, extra_nofly: Sequence[NoFly], alt0: float) -> tuple[Area, GeoFrame]:
    """The allowed region and the frame the area sets.

    The origin is the south-west corner of the area's lat/lon bounding box at `alt0`;
    the domain is [0, W] x [0, H] metres, the projected area's bounding box (the tangent
    plane puts the southern edge's ends up to centimetres south of y = 0: that sliver is
    left out of the allowed region, which stays inside the domain)."""
    lats = [lat for ring in drawn.boundary for lat, _ in ring]
    lons = [lon for ring in drawn.boundary for _, lon in ring]
    # One domain unit to the metre: a frame whose domain side is side_m = 1 (the real
    # extent is known only once projected, and does not change the mapping).
    unit = GeoFrame(min(lats), min(lons), alt0, (0.0, 1.0), (0.0, 1.0), 1.0)
    shells = [_polygon(unit, ring, f"area.file: polygon {i} of the area")
              for i, ring in enumerate(drawn.boundary)]
    nofly_read = (*drawn.nofly, *extra_nofly)
    n_file = len(drawn.nofly)
    zones = [_zone(unit, z, f"area.file: no-fly zone {i}" if i < n_file
                   else f"area.nofly[{i - n_file}]")
             for i, z in enumerate(nofly_read)]
    region = shapely.union_all(shells)
    _, _, width, height = region.bounds
    if max(width, height) > MAX_ACROSS_M:
        raise AreaError(f"area.file: the area is {max(width, height) / 1000:.1f} km across, "
                        f"at most {MAX_ACROSS_M / 1000:g} km (the flat local plane it is "
                        "mapped onto would be wrong)")
    if width <= 0 or height <= 0:
        raise AreaError("area.file: the area has no extent")
    frame = GeoFrame(unit.lat0, unit.lon0, alt0, (0.0, width), (0.0, height),
                     max(width, height))
    nofly = shapely.union_all(zones) if zones else shapely.Polygon()
    allowed = shapely.intersection(shapely.difference(region, nofly),
                                   shapely.box(0.0, 0.0, width, height))
    if allowed.is_empty or allowed.area <= 0.0:
        raise AreaError("area: nothing is left to survey once the no-fly zones are taken out")
    shapely.prepare(allowed)
    area = Area(allowed=allowed, nofly=nofly, boundary_latlon=drawn.boundary,
                nofly_latlon=nofly_read)
    return area, frame


def _zone(frame: GeoFrame, zone: NoFly, where: str) -> BaseGeometry:
    if zone.polygon is not None:
        return _polygon(frame, zone.polygon, where)
    assert zone.circle is not None
    lat, lon, r = zone.circle
    x, y = frame.from_geodetic(lat, lon)
    grow = 1.0 / math.cos(math.pi / (4 * CIRCLE_QUAD_SEGS))  # circumscribe the circle
    return shapely.Point(float(x), float(y)).buffer(r * grow, quad_segs=CIRCLE_QUAD_SEGS)


def _polygon(frame: GeoFrame, ring: Iterable[LatLon], where: str) -> shapely.Polygon:
    lat, lon = np.array(list(ring), dtype=float).T
    x, y = frame.from_geodetic(lat, lon)
    poly = shapely.Polygon(np.column_stack([x, y]))
    if not poly.is_valid:
        raise AreaError(f"{where}: not a valid polygon ({_reason(frame, poly)})")
    return poly


def _reason(frame: GeoFrame, poly: shapely.Polygon) -> str:
    """shapely's reason, with the place it names given as lat/lon rather than metres."""
    reason = shapely.is_valid_reason(poly)
    m = re.fullmatch(r"(.*)\[(\S+) (\S+)\]", reason)
    if not m:
        return reason
    lat, lon, _ = frame.to_geodetic(float(m.group(2)), float(m.group(3)))
    return f"{m.group(1).lower()} at lat {float(lat):.6f}, lon {float(lon):.6f}"
