"""The GIS files of a run (planner.recording.gis), read back with rasterio and shapely:
the GeoTIFF's pixel centres are the test points where GeoFrame puts them, its bands
are the team estimate and sigma, and the GeoJSON features are where the run's circles,
hot cells, paths and measurements are. (`gpht sim --out` writing them is in
test_cli_offline.py.)"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import rasterio
from rasterio.crs import CRS
from rasterio.warp import transform as warp
from shapely.geometry import Point, shape
from shapely.ops import unary_union

from planner.errors import GphtError
from planner.flight.simulate import simulate
from planner.recording.gis import team_estimate, write_gis
from planner.scenario import homes, validate
from vehicle_io.geodesy import GeoFrame

pytestmark = pytest.mark.unit

GRID = 24


@pytest.fixture(scope="module")
def run():
    """A small real run (2 agents sharing data, 20 steps): its scenario, record and frame."""
    s = validate({
        "scenario": {"name": "gis", "seed": 2, "agents": 2, "n_trn": 20, "method": "gpht"},
        "domain": {"grid": GRID}, "field": {"kind": "paper"},
        "sharing": {"mode": "data", "R_c": 0.3},
    })
    rec = simulate(s)
    return s, rec, GeoFrame.from_scenario(s)


def lonlat(frame: GeoFrame, xy) -> np.ndarray:
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    lat, lon, _ = frame.to_geodetic(xy[:, 0], xy[:, 1])
    return np.column_stack([lon, lat])


def features(path: Path, kind: str) -> list[dict]:
    doc = json.loads(path.read_text())
    assert doc["type"] == "FeatureCollection"
    return [f for f in doc["features"] if f["properties"]["kind"] == kind]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("alt", [0.0, 584.0, 3000.0])
def test_the_crs_agrees_with_geoframe_to_a_tenth_of_a_millimetre_over_a_kilometre(alt):
    frame = GeoFrame(-35.363262, 149.165237, alt, (0.0, 1.0), (0.0, 1.0), 1000.0)
    proj, kx, ky = frame.ortho()
    gx, gy = np.meshgrid(np.linspace(0, 1, 21), np.linspace(0, 1, 21))
    x, y = gx.ravel(), gy.ravel()
    east, north = frame.to_enu(x, y)
    lon, lat = warp(CRS.from_string(proj), "EPSG:4326", list(kx * east), list(ky * north))
    want = lonlat(frame, np.column_stack([x, y]))
    mpd = np.radians(1.0) * 6.37e6  # metres per degree, near enough for an error's size
    err = np.hypot((np.array(lon) - want[:, 0]) * mpd * np.cos(np.radians(frame.lat0)),
                   (np.array(lat) - want[:, 1]) * mpd)
    assert err.max() < 1e-4
    # Without the height factors the plane is off by R / (R + alt): 13 cm at 584 m.
    lon1, lat1 = warp(CRS.from_string(proj), "EPSG:4326", list(east), list(north))
    off = np.hypot((np.array(lon1) - want[:, 0]) * mpd * np.cos(np.radians(frame.lat0)),
                   (np.array(lat1) - want[:, 1]) * mpd).max()
    assert off == pytest.approx(1414 * alt / 6.37e6, rel=0.05, abs=1e-4)


@pytest.mark.timeout(60)
def test_estimate_tif_pixels_are_the_test_points_and_hold_the_team_estimate(run, tmp_path):
    s, rec, frame = run
    paths = write_gis(tmp_path, rec, frame)
    assert [p.name for p in paths] == ["estimate.tif", "hotspots.geojson", "flights.geojson"]
    with rasterio.open(tmp_path / "estimate.tif") as src:
        assert src.count == 2 and src.dtypes == ("float32", "float32")
        assert src.crs is not None and src.crs.is_projected
        assert (src.height, src.width) == rec.grid_shape == (GRID, GRID)
        bands = src.read()
        rows, cols = np.mgrid[0:src.height, 0:src.width]
        px, py = rasterio.transform.xy(src.transform, rows.ravel(), cols.ravel())
        lon, lat = warp(src.crs, "EPSG:4326", px, py)
    # Image row r is grid row GRID - 1 - r: the image's top is the domain's north.
    idx = ((GRID - 1 - rows) * GRID + cols).ravel()
    want = lonlat(frame, s.test_points()[idx])
    assert np.abs(np.array(lon) - want[:, 0]).max() < 1e-8  # 1 mm
    assert np.abs(np.array(lat) - want[:, 1]).max() < 1e-8

    mean, sigma = team_estimate(rec)
    np.testing.assert_array_equal(bands[0], mean[::-1].astype(np.float32))
    np.testing.assert_array_equal(bands[1], sigma[::-1].astype(np.float32))
    # By its definition: the estimate of the agent least uncertain at each cell.
    var = np.stack([a.var for a in rec.agents])
    best = np.argmin(var, axis=0)
    assert len(set(best)) == 2  # both agents win somewhere, so the choice is exercised
    for cell in range(0, GRID * GRID, 37):
        a = rec.agents[best[cell]]
        assert mean.ravel()[cell] == a.mean[cell]
        assert sigma.ravel()[cell] == pytest.approx(np.sqrt(a.var[cell]))
        assert a.var[cell] == var[:, cell].min()


@pytest.mark.timeout(60)
def test_the_mask_is_nodata_in_the_tif_and_keeps_hot_regions_out(run, tmp_path):
    s, rec, frame = run
    x = s.test_points()[:, 0].reshape(rec.grid_shape)
    mask = x < 0.5  # the survey area: the domain's west half
    write_gis(tmp_path, rec, frame, mask=mask)
    with rasterio.open(tmp_path / "estimate.tif") as src:
        assert np.isnan(src.nodata)
        bands = src.read()
        valid = src.read_masks(1) > 0
    assert np.isnan(bands[:, ~mask[::-1]]).all()
    assert not np.isnan(bands[:, mask[::-1]]).any()
    np.testing.assert_array_equal(valid, mask[::-1])
    mean, _ = team_estimate(rec)
    hot = features(tmp_path / "hotspots.geojson", "hot_region")
    assert hot, "the run has hot cells in the west half"
    east = lonlat(frame, [[0.5, 0.0]])[0, 0]
    assert max(shape(f["geometry"]).bounds[2] for f in hot) < east


@pytest.mark.timeout(60)
def test_a_bad_mask_or_an_unwritable_folder_is_a_one_line_error(run, tmp_path):
    _, rec, frame = run
    for bad in (np.ones((3, 3), bool), np.ones(rec.grid_shape, float)):
        with pytest.raises(GphtError, match="survey mask: need a boolean array"):
            write_gis(tmp_path, rec, frame, mask=bad)
    (tmp_path / "taken").write_text("a file, not a folder")
    with pytest.raises(GphtError, match="cannot write the GIS files in"):
        write_gis(tmp_path / "taken", rec, frame)


@pytest.mark.timeout(60)
def test_hot_regions_cover_exactly_the_cells_above_threshold(run, tmp_path):
    s, rec, frame = run
    write_gis(tmp_path, rec, frame)
    hot = features(tmp_path / "hotspots.geojson", "hot_region")
    mean, _ = team_estimate(rec)
    above = (mean > rec.threshold).ravel()
    assert 0 < above.sum() < above.size
    assert len(hot) >= 1
    polygons = [shape(f["geometry"]) for f in hot]
    assert all(p.is_valid and p.exterior.is_ccw for p in polygons)  # RFC 7946's winding
    (w, so), (e, no) = lonlat(frame, [[0.0, 0.0], [1.0, 1.0]])
    for p in polygons:
        x0, y0, x1, y1 = p.bounds
        assert w - 1e-7 <= x0 and x1 <= e + 1e-7 and so - 1e-7 <= y0 and y1 <= no + 1e-7
    region = unary_union(polygons)
    centres = lonlat(frame, s.test_points())
    dist = np.array([region.distance(Point(c)) for c in centres])
    # A hot centre is in (a border cell's on the edge, within the rounding); a cool one is
    # half a cell (4 m here) away at least.
    assert (dist[above] < 1e-7).all()
    assert (dist[~above] > 2e-5).all()
    area = sum(f["properties"]["area_m2"] for f in hot)
    cell = (frame.side_m / (GRID - 1)) ** 2
    assert area == pytest.approx(above.sum() * cell, rel=0.15)  # border cells are half in


@pytest.mark.timeout(60)
def test_circles_are_where_each_agent_put_them(run, tmp_path):
    _, rec, frame = run
    write_gis(tmp_path, rec, frame)
    circles = features(tmp_path / "hotspots.geojson", "circle")
    want = [(a.agent, c) for a in rec.agents for c in np.asarray(a.circles).reshape(-1, 3)]
    assert len(circles) == len(want) > 0
    mpd = np.radians(1.0) * 6.37e6
    for f, (agent, (cx, cy, r)) in zip(circles, want, strict=True):
        p = f["properties"]
        assert p["agent"] == agent
        assert p["radius_m"] == pytest.approx(r * frame.metres_per_unit)
        lon, lat = lonlat(frame, [[cx, cy]])[0]
        assert p["center_lon"] == pytest.approx(lon, abs=1e-7)
        assert p["center_lat"] == pytest.approx(lat, abs=1e-7)
        ring = np.array(f["geometry"]["coordinates"][0])
        metres = np.hypot((ring[:, 0] - lon) * mpd * np.cos(np.radians(lat)),
                          (ring[:, 1] - lat) * mpd)
        assert metres == pytest.approx(p["radius_m"], rel=0.01)


@pytest.mark.timeout(60)
def test_flights_are_the_flown_paths_and_the_measurements(run, tmp_path):
    s, rec, frame = run
    write_gis(tmp_path, rec, frame)
    paths = features(tmp_path / "flights.geojson", "path")
    points = features(tmp_path / "flights.geojson", "measurement")
    assert [f["properties"]["agent"] for f in paths] == [a.agent for a in rec.agents]
    for f, a, home in zip(paths, rec.agents, homes(s), strict=True):
        assert f["geometry"]["type"] == "LineString"
        line = np.array(f["geometry"]["coordinates"])
        # gpht flies home, then straight to each measurement point (no routed legs).
        np.testing.assert_allclose(line[0], lonlat(frame, home)[0], atol=1e-7)
        np.testing.assert_allclose(line[1:], lonlat(frame, a.executed), atol=1e-7)
        mine = [p for p in points if p["properties"]["agent"] == a.agent]
        assert [p["properties"]["step"] for p in mine] == list(range(1, len(a.executed) + 1))
        np.testing.assert_allclose([p["geometry"]["coordinates"] for p in mine],
                                   lonlat(frame, a.executed), atol=1e-7)
        assert [p["properties"]["value"] for p in mine] == [float(v) for v in a.values]

