"""A finished run as files that GIS tools (QGIS, GDAL, geopandas) open directly.

`write_gis(out, rec, frame, mask)` writes three files into a run's output folder:

- `estimate.tif`: a GeoTIFF of the team's final estimate (band 1) and its standard
  deviation (band 2), float32, NaN as nodata outside the survey area. Its CRS is the
  orthographic projection at the scenario's origin (`GeoFrame.ortho`), in which the test
  grid is exactly regular, so each pixel centre is a test point.
- `hotspots.geojson`: the predicted high-intensity regions (team estimate above the
  threshold, inside the survey area) as polygons, kind "hot_region", and every agent's
  final circles, kind "circle".
- `flights.geojson`: each vehicle's flown path (kind "path") and each of its
  measurements (kind "measurement").

The GeoJSON files follow RFC 7946: WGS84 longitude, latitude, exterior rings
anticlockwise, coordinates to 7 decimals (about 1 cm). Every domain point goes to
WGS84 through the run's `GeoFrame`, the one mapping the planner flies by.

This module owns those files and the team estimate; it reads a `RunRecord` and
never drives a run. rasterio and shapely load with it, so a command imports it only
when it writes these files.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import rasterio
import shapely
from rasterio import features
from rasterio.errors import RasterioError
from rasterio.transform import Affine
from shapely.geometry import Point, Polygon, box, mapping, shape
from shapely.geometry.polygon import orient

from planner.core.record import RunRecord
from planner.errors import GphtError
from planner.scenario.grid import Grid
from vehicle_io.geodesy import GeoFrame

ESTIMATE = "estimate.tif"
HOTSPOTS = "hotspots.geojson"
FLIGHTS = "flights.geojson"
CIRCLE_VERTICES = 72  # a ring of 72 is within 0.1% of the circle's radius
DECIMALS = 7  # of a degree: about 1 cm


def write_gis(out: Path, rec: RunRecord, frame: GeoFrame,
              mask: np.ndarray | None = None) -> list[Path]:
    """Write estimate.tif, hotspots.geojson and flights.geojson into `out`; `mask` is a
    boolean array on the test grid (True inside the survey area; None: every cell)."""
    valid = survey_mask(rec, mask)
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        paths = [write_estimate(out / ESTIMATE, rec, frame, valid),
                 _write_json(out / HOTSPOTS, hotspot_features(rec, frame, valid)),
                 _write_json(out / FLIGHTS, flight_features(rec, frame))]
    except (OSError, RasterioError) as exc:
        raise GphtError(f"cannot write the GIS files in {out}: {exc}") from None
    return paths


def survey_mask(rec: RunRecord, mask: np.ndarray | None) -> np.ndarray:
    """The mask as a (rows, columns) boolean array on the test grid."""
    if mask is None:
        return np.ones(rec.grid_shape, dtype=bool)
    m = np.asarray(mask)
    if m.dtype != bool or m.size != int(np.prod(rec.grid_shape)) or m.ndim not in (1, 2) \
            or (m.ndim == 2 and m.shape != tuple(rec.grid_shape)):
        raise GphtError(f"survey mask: need a boolean array of shape {tuple(rec.grid_shape)} "
                        f"on the test grid, got {m.dtype} {m.shape}")
    return m.reshape(rec.grid_shape)


def team_estimate(rec: RunRecord) -> tuple[np.ndarray, np.ndarray]:
    """The team's estimate and standard deviation on the test grid, (rows, columns).

    At each cell it is the estimate of the agent whose variance is smallest there, with
    that agent's sigma (ties go to the lower-numbered agent). A precision-weighted
    average would treat the agents' estimates as independent, but agents that share
    measurements (`sharing.mode = "data"`) or estimates ("average") hold the same
    information, so it would be counted twice and the team's sigma understated; the
    least uncertain agent's estimate claims no more than that agent knows.
    """
    if not rec.agents:
        raise GphtError("the run has no agents to write")
    means = np.stack([np.asarray(a.mean, dtype=float).ravel() for a in rec.agents])
    variances = np.stack([np.asarray(a.var, dtype=float).ravel() for a in rec.agents])
    best = np.argmin(variances, axis=0)[None]
    mean = np.take_along_axis(means, best, axis=0)[0]
    # A posterior variance can come out a rounding error below zero.
    sigma = np.sqrt(np.maximum(np.take_along_axis(variances, best, axis=0)[0], 0.0))
    return mean.reshape(rec.grid_shape), sigma.reshape(rec.grid_shape)


def georeference(rec: RunRecord, frame: GeoFrame) -> tuple[str, Affine]:
    """The estimate's CRS (a PROJ string) and the affine transform whose pixel centres
    are the test points; row 0 of the image is the grid's northernmost row."""
    proj, kx, ky = frame.ortho()
    ny, nx = rec.grid_shape
    if nx < 2 or ny < 2:
        raise GphtError(f"the test grid must be at least 2 x 2 to georeference, got {ny} x {nx}")
    x0, x1, y0, y1 = rec.extent
    (west, east), (south, north) = frame.to_enu([x0, x1], [y0, y1])
    dx, dy = kx * (east - west) / (nx - 1), ky * (north - south) / (ny - 1)
    return proj, Affine(dx, 0.0, kx * west - dx / 2, 0.0, -dy, ky * north + dy / 2)


def write_estimate(path: Path, rec: RunRecord, frame: GeoFrame, valid: np.ndarray) -> Path:
    """The two-band GeoTIFF: team estimate and sigma, NaN outside `valid`."""
    mean, sigma = team_estimate(rec)
    bands = np.stack([mean, sigma]).astype(np.float32)
    bands[:, ~valid] = np.nan
    proj, transform = georeference(rec, frame)
    ny, nx = rec.grid_shape
    with rasterio.open(path, "w", driver="GTiff", width=nx, height=ny, count=2,
                       dtype="float32", crs=proj, transform=transform, nodata=np.nan,
                       compress="deflate", predictor=3) as dst:
        dst.write(bands[:, ::-1])  # grid rows go south to north, image rows north to south
        dst.set_band_description(1, "team estimate")
        dst.set_band_description(2, "team sigma")
        dst.update_tags(method=rec.method, seed=rec.seed, threshold=rec.threshold,
                        agents=len(rec.agents))
    return path


def hotspot_features(rec: RunRecord, frame: GeoFrame, valid: np.ndarray) -> list[dict]:
    """The hot regions (team estimate above the threshold) and every agent's circles."""
    mean, _ = team_estimate(rec)
    hot = (mean > rec.threshold) & valid
    grid = Grid.of(rec.grid_shape, rec.extent)
    x0, x1, y0, y1 = rec.extent
    dx, dy = (x1 - x0) / (grid.nx - 1), (y1 - y0) / (grid.ny - 1)
    cells = Affine(dx, 0.0, x0 - dx / 2, 0.0, -dy, y1 + dy / 2)  # domain units, north up
    # A border cell's outer half lies outside the domain, where nothing was estimated.
    domain = box(x0, y0, x1, y1)
    metres = frame.metres_per_unit
    out = []
    image = hot[::-1]
    for geom, _ in features.shapes(image.astype(np.uint8), mask=image, transform=cells):
        for part in shapely.get_parts(shape(geom).intersection(domain)):
            if not isinstance(part, Polygon) or part.is_empty:
                continue  # a cell touching the domain only at its edge leaves a line
            out.append(_feature(_lonlat(part, frame), kind="hot_region",
                                threshold=rec.threshold, area_m2=part.area * metres ** 2))
    t = np.linspace(0.0, 2 * np.pi, CIRCLE_VERTICES, endpoint=False)
    for a in rec.agents:
        for cx, cy, r in np.asarray(a.circles, dtype=float).reshape(-1, 3):
            lat, lon, _ = frame.to_geodetic(cx, cy)
            ring = Polygon(np.column_stack([cx + r * np.cos(t), cy + r * np.sin(t)]))
            out.append(_feature(_lonlat(ring, frame), kind="circle", agent=a.agent,
                                radius_m=r * metres, center_lat=round(float(lat), DECIMALS),
                                center_lon=round(float(lon), DECIMALS)))
    return out


def flight_features(rec: RunRecord, frame: GeoFrame) -> list[dict]:
    """Each vehicle's path (the record's flown path, else its measurement points in
    order) and each measurement, numbered from 1, with the record's value there."""
    out = []
    for a in rec.agents:
        executed = np.asarray(a.executed, dtype=float).reshape(-1, 2)
        path = executed if a.path is None else np.asarray(a.path, dtype=float).reshape(-1, 2)
        if len(path) >= 2:  # RFC 7946: a LineString has two positions or more
            line = shapely.LineString(path)
            out.append(_feature(_lonlat(line, frame), kind="path", agent=a.agent))
        for k, ((x, y), v) in enumerate(zip(executed, np.asarray(a.values), strict=True)):
            out.append(_feature(_lonlat(Point(x, y), frame), kind="measurement",
                                agent=a.agent, step=k + 1,
                                value=float(v) if np.isfinite(v) else None))
    return out


def _lonlat(geom, frame: GeoFrame):
    """`geom` from domain units to rounded WGS84 (lon, lat), polygons anticlockwise."""
    def to_wgs84(xy: np.ndarray) -> np.ndarray:
        lat, lon, _ = frame.to_geodetic(xy[:, 0], xy[:, 1])
        return np.round(np.column_stack([lon, lat]), DECIMALS)

    g = shapely.transform(geom, to_wgs84)
    return orient(g, 1.0) if isinstance(g, Polygon) else g


def _feature(geom, **properties) -> dict:
    props = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in properties.items()}
    return {"type": "Feature", "geometry": mapping(geom), "properties": props}


def _write_json(path: Path, feats: list[dict]) -> Path:
    # allow_nan=False: JSON has no NaN, and a file that has one is refused by strict readers.
    path.write_text(json.dumps({"type": "FeatureCollection", "features": feats},
                               allow_nan=False))
    return path
