"""Survey areas from a map ([area]): reading GeoJSON and QGroundControl .plan files, the
domain in metres, the allowed region and its mask, homes and initial plans inside it,
old scenarios unchanged, and every bad input as one line from `gpht sim` (status 2)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import numpy as np
import pymap3d
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.scenario import default, homes, initial_plans, load, validate
from planner.scenario.grid import Grid
from vehicle_io.geodesy import GeoFrame

# Whole `gpht sim` commands run below (the bad inputs and the example), so the file is in
# the flight tier; most of its tests are in-process and quick.
pytestmark = pytest.mark.flight

REPO = Path(__file__).resolve().parents[1]
MISSIONS = REPO / "missions"
SITE = MISSIONS / "site.toml"
ALT = 584.0  # the site's ground, AMSL


def site_raw(**area) -> dict:
    raw = tomllib.loads(SITE.read_text())
    raw["area"].update(area)
    return raw


def geojson_exterior() -> list[tuple[float, float]]:
    doc = json.loads((MISSIONS / "site.geojson").read_text())
    ring = doc["features"][0]["geometry"]["coordinates"][0]
    return [(lat, lon) for lon, lat in ring[:-1]]


def inside(s, points) -> bool:
    return bool(all(s.area.allowed.contains(shapely.Point(p)) for p in np.reshape(points, (-1, 2))))


# --- loading --------------------------------------------------------------------------


def test_the_site_sets_a_domain_in_metres_at_its_south_west_corner():
    s = load(SITE)
    ext = geojson_exterior()
    lat0, lon0 = min(a for a, _ in ext), min(o for _, o in ext)
    assert s.world.origin == (lat0, lon0, ALT)
    (x0, x1), (y0, y1) = s.domain.x, s.domain.y
    assert (x0, y0) == (0.0, 0.0) and 395 < x1 < 405 and 295 < y1 < 305
    assert s.world.side_m == max(x1, y1)
    assert GeoFrame.from_scenario(s).metres_per_unit == 1.0
    # 5 m cells: round(W / 5) + 1 nodes along x, round(H / 5) + 1 along y
    assert s.area_spec.cell_m == 5.0
    g = s.grid
    assert (g.nx, g.ny) == (round(x1 / 5) + 1, round(y1 / 5) + 1) == (81, 61)
    assert g.shape == (61, 81) and g.extent == (0.0, x1, 0.0, y1)
    np.testing.assert_array_equal(s.test_points(), g.points())
    # what was read, in lat/lon: the field, then the building (a hole) and the road
    assert s.area.boundary_latlon == (tuple(ext),)
    assert [z.polygon is not None for z in s.area.nofly_latlon] == [True, True]
    assert len(s.area.nofly_latlon[1].polygon) == 4
    assert 85_000 < s.area.allowed.area < 95_000


def test_unit_square_length_defaults_scale_by_the_longer_side():
    s = load(SITE)
    side = s.world.side_m
    assert s.gp.beta == pytest.approx(default("gp", "beta") * side)
    assert s.gp.beta_bounds == pytest.approx((0.01 * side, side))
    for table, key in (("hotspots", "r_min"), ("hotspots", "r_max"), ("sharing", "R_c")):
        assert getattr(getattr(s, table), key) == pytest.approx(default(table, key) * side)
    given = validate(site_raw() | {"gp": {"beta": 25.0}, "sharing": {"R_c": 50.0}}, SITE)
    assert given.gp.beta == 25.0 and given.sharing.R_c == 50.0
    assert given.hotspots.r_min == pytest.approx(0.05 * side)


def test_cell_m_defaults_to_about_100_nodes_on_the_longer_side():
    raw = site_raw()
    del raw["area"]["cell_m"]
    s = validate(raw, SITE)
    assert s.area_spec.cell_m == pytest.approx(s.world.side_m / 99)
    assert s.grid.nx == 100 and s.grid.ny == round(s.domain.y[1] / (s.world.side_m / 99)) + 1


def test_the_plan_and_the_geojson_give_the_same_allowed_region():
    a = load(SITE)
    b = validate(site_raw(file="site.plan"), SITE)
    assert b.world.origin == a.world.origin and b.domain == a.domain
    assert shapely.symmetric_difference(a.area.allowed, b.area.allowed).area < 1.0
    assert a.area.boundary_latlon == b.area.boundary_latlon


@pytest.mark.parametrize("form", ["Polygon", "Feature", "MultiPolygon"])
def test_every_geojson_form_gives_the_same_area(tmp_path, form):
    doc = json.loads((MISSIONS / "site.geojson").read_text())
    poly = doc["features"][0]["geometry"]
    far = [[[150.0, -30.0], [150.01, -30.0], [150.01, -29.99], [150.0, -30.0]]]
    geometry = {"Polygon": poly, "Feature": {"type": "Feature", "properties": {},
                                             "geometry": poly},
                "MultiPolygon": {"type": "MultiPolygon",
                                 "coordinates": [poly["coordinates"], far]}}[form]
    (tmp_path / "a.json").write_text(json.dumps(geometry))
    s = validate(site_raw(file=str(tmp_path / "a.json")), SITE)
    assert shapely.symmetric_difference(s.area.allowed, load(SITE).area.allowed).area < 1e-6


def test_a_plan_exclusion_circle_is_kept_out_whole(tmp_path):
    plan = json.loads((MISSIONS / "site.plan").read_text())
    lat, lon, r = -35.3630, 149.1655, 30.0
    plan["geoFence"]["circles"] = [{"inclusion": False, "version": 1,
                                    "circle": {"center": [lat, lon], "radius": r}}]
    (tmp_path / "c.plan").write_text(json.dumps(plan))
    s = validate(site_raw(file=str(tmp_path / "c.plan")), SITE)
    assert s.area.nofly_latlon[-2].circle == (lat, lon, r)  # before the road of the TOML
    cx, cy = GeoFrame.from_scenario(s).from_geodetic(lat, lon)
    t = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    rim = np.column_stack([cx + 0.9999 * r * np.cos(t), cy + 0.9999 * r * np.sin(t)])
    assert not s.area.contains(rim).any()
    assert s.area.contains(np.column_stack([cx + 1.01 * r * np.cos(t),
                                            cy + 1.01 * r * np.sin(t)])).all()


def test_projected_vertices_agree_with_pymap3d_and_round_trip():
    s = load(SITE)
    frame = GeoFrame.from_scenario(s)
    lat0, lon0, alt0 = s.world.origin
    ext = np.array(geojson_exterior())
    x, y = frame.from_geodetic(ext[:, 0], ext[:, 1])
    e, n, _ = pymap3d.geodetic2enu(ext[:, 0], ext[:, 1], alt0, lat0, lon0, alt0)
    np.testing.assert_allclose(x, e, atol=1e-9)
    np.testing.assert_allclose(y, n, atol=1e-9)
    lat, lon, _ = frame.to_geodetic(x, y)
    np.testing.assert_allclose(lat, ext[:, 0], atol=1e-7)
    np.testing.assert_allclose(lon, ext[:, 1], atol=1e-7)
    # the projected vertices are the area's, less the road's bite out of the west edge
    edge = s.area.allowed.boundary
    clear = ~s.area.nofly.buffer(1.0).contains(shapely.points(x, y))
    assert clear.sum() >= len(x) - 1
    assert max(edge.distance(shapely.Point(px, py)) for px, py in zip(x[clear], y[clear],
                                                                      strict=True)) < 1e-3
    assert x.min() == pytest.approx(0.0, abs=1e-6) and y.min() == pytest.approx(0.0, abs=0.01)


def test_forbidden_mask_matches_shapely():
    s = load(SITE)
    g = s.grid
    mask = s.area.forbidden_mask(g)
    assert mask.shape == g.shape == (61, 81) and mask.dtype == bool
    want = np.array([not s.area.allowed.contains(shapely.Point(p)) for p in g.points()])
    np.testing.assert_array_equal(mask.ravel(), want)
    assert 0.1 < mask.mean() < 0.5
    rng = np.random.default_rng(4)
    pts = rng.random((2000, 2)) * [s.domain.x[1] + 40, s.domain.y[1] + 40] - 20
    want = np.array([s.area.allowed.contains(shapely.Point(p)) for p in pts])
    np.testing.assert_array_equal(s.area.contains(pts), want)
    # the building and the road are forbidden, the open field is not
    frame = GeoFrame.from_scenario(s)
    building = np.array(s.area.nofly_latlon[0].polygon).mean(axis=0)
    bx, by = frame.from_geodetic(*building)
    assert not s.area.contains(np.array([[bx, by]]))[0]
    assert s.area.contains(np.array([[150.0, 60.0]]))[0]


def test_site_homes_and_initial_plans_lie_in_the_allowed_region():
    s = load(SITE)
    plans, h = initial_plans(s), homes(s)
    assert plans.shape == (3, 40, 2) and h.shape == (3, 2)
    assert inside(s, plans) and inside(s, h)
    assert len({p.tobytes() for p in plans}) == 3  # a design of its own per agent
    np.testing.assert_array_equal(plans, initial_plans(load(SITE)))
    other = s.with_overrides(scenario={"seed": 1})
    assert not np.array_equal(initial_plans(other), plans)
    assert not np.array_equal(homes(other), h)
    # space-filling: every quarter of the bounding box gets some of each agent's points
    mid = [s.domain.x[1] / 2, s.domain.y[1] / 2]
    for p in plans:
        quarters = {(bool(a), bool(b)) for a, b in p > mid}
        assert len(quarters) == 4


def test_homes_given_inside_the_area_are_kept():
    s = validate(site_raw() | {"world": {"homes": [[150.0, 60.0], [200.0, 40.0],
                                                    [330.0, 120.0]]}}, SITE)
    np.testing.assert_array_equal(homes(s), [[150.0, 60.0], [200.0, 40.0], [330.0, 120.0]])


def test_sitl_default_home_is_in_the_site():
    s = load(SITE)
    x, y = GeoFrame.from_scenario(s).from_geodetic(-35.363262, 149.165237)
    assert s.area.contains(np.array([[x, y]]))[0]


# --- random areas ---------------------------------------------------------------------


@st.composite
def star_areas(draw):
    """A star-shaped polygon (metres, around the origin) and small disjoint holes in it."""
    k = draw(st.integers(5, 14))
    size = draw(st.floats(60.0, 3000.0))
    gaps = np.array(draw(st.lists(st.floats(0.3, 1.0), min_size=k, max_size=k)))
    angles = 2 * np.pi * np.cumsum(gaps) / gaps.sum()
    radii = size * np.array(draw(st.lists(st.floats(0.45, 1.0), min_size=k, max_size=k)))
    shell = shapely.Polygon(np.column_stack([radii * np.cos(angles), radii * np.sin(angles)]))
    holes: list[shapely.Polygon] = []
    for fx, fy, fr in draw(st.lists(st.tuples(st.floats(-0.4, 0.4), st.floats(-0.4, 0.4),
                                              st.floats(0.02, 0.08)), max_size=4)):
        hole = shapely.Point(fx * size, fy * size).buffer(fr * size, quad_segs=2)
        if shell.buffer(-1.0).contains(hole) and all(hole.distance(h) > 1.0 for h in holes):
            holes.append(hole)
    anchor = (draw(st.floats(-60.0, 60.0)), draw(st.floats(-179.0, 179.0)))
    seed = draw(st.integers(0, 2**16))
    return shell, holes, anchor, seed


def to_lonlat(ring, anchor) -> list[list[float]]:
    x, y = np.asarray(ring).T
    lat, lon, _ = pymap3d.enu2geodetic(x, y, 0.0, anchor[0], anchor[1], ALT)
    return [[float(o), float(a)] for a, o in zip(lat, lon, strict=True)]


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(star_areas())
def test_random_areas_with_holes(case):
    shell, holes, anchor, seed = case
    rings = [to_lonlat(shell.exterior.coords, anchor)]
    rings += [to_lonlat(h.exterior.coords[::-1], anchor) for h in holes]
    with tempfile.TemporaryDirectory() as tmp:
        area = Path(tmp) / "area.geojson"
        area.write_text(json.dumps({"type": "Polygon", "coordinates": rings}))
        s = validate({"scenario": {"agents": 4, "n_trn": 25, "seed": seed},
                      "area": {"file": str(area), "cell_m": shell.length / 200},
                      "world": {"origin": [0.0, 0.0, ALT]}})
    assert s.domain.x[0] == s.domain.y[0] == 0.0
    assert s.world.side_m == max(s.domain.x[1], s.domain.y[1])
    # the shell minus the holes, each vertex put on the tangent plane at the scenario's
    # origin by pymap3d itself (the planes at the star's centre and at the corner differ
    # by a rotation of up to metres here, so the drawn polygon is no reference)
    lat0, lon0, alt0 = s.world.origin

    def projected(ring):
        lon, lat = np.asarray(ring).T
        e, n, _ = pymap3d.geodetic2enu(lat, lon, alt0, lat0, lon0, alt0)
        return shapely.Polygon(np.column_stack([e, n]))

    expect = shapely.difference(projected(rings[0]),
                                shapely.union_all([projected(r) for r in rings[1:]]))
    # ... less the sliver south of y = 0 where the plane puts the southern edge's ends (at
    # most W^2 / 2R south, over a width below W), which the domain leaves out
    width = s.domain.x[1]
    box = shapely.box(0.0, 0.0, width, s.domain.y[1])
    assert shapely.difference(expect, box).area < width**3 / (2 * 6.3e6)
    clipped = shapely.intersection(expect, box)
    assert shapely.symmetric_difference(clipped, s.area.allowed).area < 1e-6 * expect.area
    plans, h = initial_plans(s), homes(s)
    assert plans.shape == (4, 25, 2) and inside(s, plans) and inside(s, h)
    assert not shapely.multipoints(plans.reshape(-1, 2)).intersects(
        shapely.union_all([projected(r) for r in rings[1:]]))
    g = s.grid
    mask = s.area.forbidden_mask(g)
    want = ~shapely.contains_xy(s.area.allowed, *g.points().T)
    np.testing.assert_array_equal(mask.ravel(), want)


# --- old scenarios --------------------------------------------------------------------


@pytest.mark.parametrize("name", ["paper", "sources_plume", "sources_spread", "team16"])
def test_old_scenarios_load_as_before(name):
    s = load(MISSIONS / f"{name}.toml")
    assert s.area is None and s.area_spec is None
    assert "'area'" not in repr(s) and "area=" not in repr(s)  # the sweep's job keys
    d = s.domain
    assert s.grid == Grid.square(d.x, d.y, d.grid)
    # the draws as they were before [area] existed, the same numbers exactly
    n, m, seed = s.scenario.agents, s.scenario.n_trn, s.scenario.seed
    lo, hi = s.grid.lo, s.grid.hi
    plans = lo + np.random.default_rng([seed, 2]).random((n, m, 2)) * (hi - lo)
    np.testing.assert_array_equal(initial_plans(s), plans)
    if s.world.homes is None:
        h = lo + np.random.default_rng([seed, 1]).random((n, 2)) * (hi - lo)
        np.testing.assert_array_equal(homes(s), h)
    else:
        np.testing.assert_array_equal(homes(s), np.asarray(s.world.homes[:n]))


def test_the_paper_scenario_defaults_are_untouched():
    s = load(MISSIONS / "paper.toml")
    assert (s.gp.beta, s.gp.beta_bounds) == (0.1, (0.01, 1.0))
    assert (s.hotspots.r_min, s.hotspots.r_max) == (0.05, 0.15)
    assert s.sharing.R_c == 0.05 == s.raw["sharing"]["R_c"]  # as the file gives it
    assert validate({}).sharing.R_c == default("sharing", "R_c") == 0.2
    assert s.world.side_m == 200.0 and s.grid.shape == (100, 100)


# --- bad input: one line, status 2, nothing written lost ------------------------------

BOWTIE = {"type": "Polygon", "coordinates": [[[149.1640, -35.3640], [149.1680, -35.3610],
                                              [149.1680, -35.3640], [149.1640, -35.3610],
                                              [149.1640, -35.3640]]]}
FAR = {"type": "Polygon", "coordinates": [[[149.0, -35.6], [149.7, -35.6], [149.7, -35.2],
                                           [149.0, -35.2], [149.0, -35.6]]]}
POINT = {"type": "Feature", "properties": {}, "geometry": {"type": "Point",
                                                           "coordinates": [149.16, -35.36]}}
ROAD = '[[area.nofly]]\npolygon = [[-35.3630475, 149.1632745], [-35.3620380, 149.1664541], ' \
       '[-35.3619624, 149.1664183], [-35.3629718, 149.1632387]]\n'


def scenario_text(area: str, extra: str = "") -> str:
    return ('[scenario]\nname = "bad"\nagents = 2\nn_trn = 5\n'
            f'[area]\n{area}\n{extra}')


BAD = {
    "self-intersecting": ('file = "a.geojson"', "", json.dumps(BOWTIE),
                          "area.file: polygon 0 of the area: not a valid polygon "
                          "(self-intersection at lat"),
    "self-intersecting nofly": ('file = "site.geojson"',
                                "[[area.nofly]]\npolygon = [[-35.3636, 149.1650], "
                                "[-35.3615, 149.1670], [-35.3636, 149.1670], "
                                "[-35.3615, 149.1650]]\n", None,
                                "area.nofly[0]: not a valid polygon (self-intersection"),
    "empty after no-fly": ('file = "site.geojson"',
                           "[[area.nofly]]\ncircle = [-35.3625, 149.1658, 600.0]\n", None,
                           "area: nothing is left to survey once the no-fly zones are taken"),
    "home in the building": ('file = "site.geojson"',
                             "[world]\nhomes = [[280.0, 205.0], [150.0, 60.0]]\n", None,
                             "world.homes[0]: (280.0, 205.0) is inside a no-fly zone"),
    "home on the road": ('file = "site.geojson"\n' + ROAD,
                         "[world]\nhomes = [[150.0, 60.0], [100.0, 138.0]]\n", None,
                         "world.homes[1]: (100.0, 138.0) is inside a no-fly zone"),
    "home outside the area": ('file = "site.geojson"',
                              "[world]\nhomes = [[150.0, 60.0], [5.0, 295.0]]\n", None,
                              "world.homes[1]: (5.0, 295.0) is outside the area"),
    "garbage geojson": ('file = "a.geojson"', "", "<<<not json at all>>>",
                        "is neither GeoJSON nor a QGroundControl .plan (not JSON)"),
    "json not geojson": ('file = "a.geojson"', "", '{"colour": "green"}',
                         "is neither GeoJSON (a Polygon"),
    "geojson without a polygon": ('file = "a.geojson"', "", json.dumps(POINT),
                                  "no Polygon or MultiPolygon in the GeoJSON"),
    "text file": ('file = "a.txt"', "", "the field by the road, roughly\n",
                  "is neither GeoJSON nor a QGroundControl .plan (not JSON)"),
    "binary file": ('file = "a.geojson"', "", b"\x89PNG\r\n\x1a\n\xff\xfe\x00",
                    "is neither GeoJSON nor a QGroundControl .plan (not text)"),
    "plan without inclusion": ('file = "a.plan"', "",
                               json.dumps({"fileType": "Plan", "geoFence": {"polygons": [
                                   {"inclusion": False, "polygon": [[-35.36, 149.16],
                                                                    [-35.36, 149.17],
                                                                    [-35.35, 149.17]]}]}}),
                               "the geoFence has no inclusion polygon"),
    "over 50 km": ('file = "a.geojson"', "", json.dumps(FAR),
                   "km across, at most 50 km (the flat local plane"),
    "missing file": ('file = "nowhere.geojson"', "", None,
                     "area.file: cannot read "),
    "nofly with neither": ('file = "site.geojson"\nnofly = [{}]', "", None,
                           "area.nofly[0]: needs exactly one of polygon"),
    "nofly with an unknown key": ('file = "site.geojson"', "[[area.nofly]]\nname = 'x'\n",
                                  None, "area.nofly[0].name: unknown key"),
    "nofly with both": ('file = "site.geojson"',
                        "[[area.nofly]]\ncircle = [-35.3625, 149.1658, 10.0]\n"
                        "polygon = [[-35.3630, 149.1650], [-35.3620, 149.1660], "
                        "[-35.3630, 149.1660]]\n", None,
                        "area.nofly[0]: needs exactly one of polygon"),
    "circle radius zero": ('file = "site.geojson"',
                           "[[area.nofly]]\ncircle = [-35.3625, 149.1658, 0.0]\n", None,
                           "area.nofly[0].circle[2]: a circle's radius must be a number of "
                           "metres > 0, got 0.0"),
    "circle radius negative": ('file = "site.geojson"',
                               "[[area.nofly]]\ncircle = [-35.3625, 149.1658, -5]\n", None,
                               "area.nofly[0].circle[2]: a circle's radius must be"),
    "with domain.x": ('file = "site.geojson"', "[domain]\nx = [0.0, 400.0]\n", None,
                      "domain.x: not allowed with [area] (the area sets it)"),
    "with world.side_m": ('file = "site.geojson"', "[world]\nside_m = 400.0\n", None,
                          "world.side_m: not allowed with [area] (the area sets it)"),
    "no file": ('cell_m = 4.0', "", None, "area.file: required in [area]"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_is_one_line_and_status_2(tmp_path, case):
    area, extra, content, message = BAD[case]
    (tmp_path / "site.geojson").write_text((MISSIONS / "site.geojson").read_text())
    if content is not None:
        name = area.split('"')[1]
        data = content if isinstance(content, bytes) else content.encode()
        (tmp_path / name).write_bytes(data)
    config = tmp_path / "bad.toml"
    config.write_text(scenario_text(area, extra))
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text('{"kept": true}')
    (out / "fig1_true_field.png").write_bytes(b"an earlier run's figure")
    before = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.iterdir()}
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    r = subprocess.run([sys.executable, "-m", "planner.cli", "sim", "--config", str(config),
                        "--out", str(out)], capture_output=True, text=True, timeout=120,
                       cwd=tmp_path, env=env)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert lines[0].startswith("gpht: error: ") and message in lines[0], lines[0]
    assert {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.iterdir()} == before


# --- the example runs -----------------------------------------------------------------


def test_gpht_sim_runs_the_site(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    r = subprocess.run([sys.executable, "-m", "planner.cli", "sim", "--config", str(SITE),
                        "--out", str(tmp_path / "site"), "--figures", "off"],
                       capture_output=True, text=True,
                       timeout=300, cwd=REPO, env=env)
    assert r.returncode == 0, r.stderr
    assert "site: gpht, seed 0" in r.stdout
    team = json.loads((tmp_path / "site" / "summary.json").read_text())
    assert math.isfinite(team["rmse"])
