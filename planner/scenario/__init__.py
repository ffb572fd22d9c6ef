"""Scenario files (TOML): loading, validation and defaults.

A scenario is one TOML file; every table and key is listed in `SCHEMA` with its type,
its allowed range and its default. Anything else is an error. Errors are raised as
`ScenarioError`, whose message names the key (`gp.beta: must be > 0, got -1`), so the CLI
can print one line and exit with status 2.

An optional `[area]` takes the survey area from a map (`planner.scenario.area`): it then
sets the domain, the origin and `world.side_m`, and lengths are in metres.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from planner.scenario.families import FAMILIES
from planner.scenario.fields import FIELD_KINDS
from planner.scenario.grid import Grid

if TYPE_CHECKING:
    from planner.scenario.area import Area, NoFly

# The names of the methods in planner.core.methods (a test keeps them the same): the
# three methods, and ablations that each add or remove one part (docs/ablation.md).
# `+tour` visits the plan in the short order `safe` uses (nearest neighbour, then 2-opt,
# again after every move); `safe-mean` judges the unsafe set by the mean alone (no
# upper confidence bound); `safe-noroute` flies straight legs (no routing round U).
METHODS = ("gp", "gpht", "safe", "gp+tour", "gpht+tour", "safe-mean", "safe-noroute")
SHARING_MODES = ("none", "average", "data")
LEARN_MODES = ("none", "ml2")
# The most test-grid nodes along a side (domain.grid, or an area's cells).
MAX_GRID_SIDE = 5000


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the offending key."""


def _num(lo: float | None = None, hi: float | None = None, strict_lo: bool = False):
    def check(key: str, v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ScenarioError(f"{key}: expected a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise ScenarioError(f"{key}: must be finite, got {v}")
        if lo is not None and (v <= lo if strict_lo else v < lo):
            raise ScenarioError(f"{key}: must be {'>' if strict_lo else '>='} {lo:g}, got {v:g}")
        if hi is not None and v > hi:
            raise ScenarioError(f"{key}: must be <= {hi:g}, got {v:g}")
        return v

    return check


def _int(lo: int | None = None, hi: int | None = None):
    def check(key: str, v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise ScenarioError(f"{key}: expected an integer, got {v!r}")
        if lo is not None and v < lo:
            raise ScenarioError(f"{key}: must be >= {lo}, got {v}")
        if hi is not None and v > hi:
            raise ScenarioError(f"{key}: must be <= {hi}, got {v}")
        return v

    return check


def _choice(options: tuple[str, ...]):
    def check(key: str, v: Any) -> str:
        if v not in options:
            expected = ", ".join(options)
            raise ScenarioError(f"{key}: unknown value {v!r} (expected one of {expected})")
        return v

    return check


def _str(key: str, v: Any) -> str:
    if not isinstance(v, str) or not v:
        raise ScenarioError(f"{key}: expected a non-empty string, got {v!r}")
    return v


def _pair(check_item: Callable[[str, Any], float]):
    def check(key: str, v: Any) -> tuple[float, float]:
        if not isinstance(v, list) or len(v) != 2:
            raise ScenarioError(f"{key}: expected a list of two numbers, got {v!r}")
        return (check_item(f"{key}[0]", v[0]), check_item(f"{key}[1]", v[1]))

    return check


def _triple(key: str, v: Any) -> tuple[float, float, float]:
    if not isinstance(v, list) or len(v) != 3:
        raise ScenarioError(f"{key}: expected [lat, lon, alt], got {v!r}")
    lat = _num(-90, 90)(f"{key}[0]", v[0])
    lon = _num(-180, 180)(f"{key}[1]", v[1])
    alt = _num(-500, 9000)(f"{key}[2]", v[2])
    return (lat, lon, alt)


def _points(key: str, v: Any) -> list[tuple[float, float]]:
    if not isinstance(v, list):
        raise ScenarioError(f"{key}: expected a list of [x, y] points, got {v!r}")
    return [_pair(_num())(f"{key}[{i}]", p) for i, p in enumerate(v)]


def _sources(key: str, v: Any) -> list[dict[str, float]]:
    if not isinstance(v, list) or not v:
        raise ScenarioError(f"{key}: expected a non-empty list of {{x, y, strength, width}}")
    out = []
    for i, s in enumerate(v):
        k = f"{key}[{i}]"
        if not isinstance(s, dict):
            raise ScenarioError(f"{k}: expected a table {{x, y, strength, width}}")
        extra = set(s) - {"x", "y", "strength", "width"}
        if extra:
            raise ScenarioError(f"{k}.{sorted(extra)[0]}: unknown key")
        missing = {"x", "y", "strength", "width"} - set(s)
        if missing:
            raise ScenarioError(f"{k}.{sorted(missing)[0]}: missing")
        out.append({
            "x": _num()(f"{k}.x", s["x"]),
            "y": _num()(f"{k}.y", s["y"]),
            "strength": _num()(f"{k}.strength", s["strength"]),
            "width": _num(0, strict_lo=True)(f"{k}.width", s["width"]),
        })
    return out


def _nofly(key: str, v: Any) -> tuple[NoFly, ...]:
    # Only a scenario with [area] gets here: shapely and pymap3d load for those alone.
    from planner.scenario.area import AreaError, NoFly, latlon, radius

    if not isinstance(v, list):
        raise ScenarioError(f"{key}: expected [[{key}]] tables, got {v!r}")
    out = []
    for i, z in enumerate(v):
        k = f"{key}[{i}]"
        if not isinstance(z, dict):
            raise ScenarioError(f"{k}: expected a table with polygon or circle")
        extra = set(z) - {"polygon", "circle"}
        if extra:
            raise ScenarioError(f"{k}.{sorted(extra)[0]}: unknown key")
        if ("polygon" in z) == ("circle" in z):
            raise ScenarioError(f"{k}: needs exactly one of polygon = [[lat, lon], ...] "
                                "or circle = [lat, lon, radius_m]")
        try:
            if "polygon" in z:
                p = z["polygon"]
                if not isinstance(p, list) or len(p) < 3:
                    raise ScenarioError(f"{k}.polygon: expected at least 3 [lat, lon] points")
                pairs = [_pair(_num())(f"{k}.polygon[{j}]", q) for j, q in enumerate(p)]
                out.append(NoFly(polygon=tuple(latlon(lat, lon, f"{k}.polygon[{j}]")
                                               for j, (lat, lon) in enumerate(pairs))))
            else:
                c = z["circle"]
                if not isinstance(c, list) or len(c) != 3:
                    raise ScenarioError(f"{k}.circle: expected [lat, lon, radius_m], got {c!r}")
                lat, lon = latlon(_num()(f"{k}.circle[0]", c[0]), _num()(f"{k}.circle[1]", c[1]),
                                  f"{k}.circle")
                out.append(NoFly(circle=(lat, lon, radius(c[2], f"{k}.circle[2]"))))
        except AreaError as exc:
            raise ScenarioError(str(exc)) from None
    return tuple(out)


# Lengths whose defaults are written for the unit square: with [area] the domain is in
# metres, so a default the user did not give is scaled by the area's longer side.
UNIT_SQUARE_LENGTHS = (("gp", "beta"), ("hotspots", "r_min"), ("hotspots", "r_max"),
                       ("sharing", "R_c"))

# table -> key -> (check, default); a default of None means "optional, no value".
SCHEMA: dict[str, dict[str, tuple[Callable[[str, Any], Any], Any]]] = {
    "scenario": {
        "name": (_str, "unnamed"),
        "seed": (_int(0), 0),
        "agents": (_int(1, 250), 4),
        "n_trn": (_int(1, 100_000), 100),
        "method": (_choice(METHODS), "gpht"),
    },
    "domain": {
        "x": (_pair(_num()), (0.0, 1.0)),
        "y": (_pair(_num()), (0.0, 1.0)),
        "grid": (_int(2, MAX_GRID_SIDE), 100),
    },
    "field": {
        "kind": (_choice(FIELD_KINDS), "paper"),
        "sources": (_sources, None),
        "background": (_num(), 0.0),
        "path": (_str, None),
        "bounds": (_pair(_num()), None),
        # kind = "family": field `index` of a family of random fields (planner.scenario.families)
        "family": (_choice(FAMILIES), None),
        "index": (_int(0), 0),
        "family_seed": (_int(0), 0),
    },
    "gp": {
        "alpha": (_num(0, strict_lo=True), 1.0),
        "beta": (_num(0, strict_lo=True), 0.1),
        "noise": (_num(0), 1e-6),
        # "ml2": alpha, beta and noise fitted by maximum marginal likelihood every
        # refit_every measurements, within the bounds (planner.core.learn); beta_bounds
        # defaults to [0.01, 1] of the domain's side.
        "learn": (_choice(LEARN_MODES), "none"),
        "refit_every": (_int(1, 1_000_000), 20),
        "restarts": (_int(0, 50), 4),
        "alpha_bounds": (_pair(_num(0, strict_lo=True)), (0.01, 100.0)),
        "beta_bounds": (_pair(_num(0, strict_lo=True)), None),
        "noise_bounds": (_pair(_num(0, strict_lo=True)), (1e-6, 10.0)),
    },
    "hotspots": {
        "threshold": (_num(), 1.0),
        "r_min": (_num(0, strict_lo=True), 0.05),
        "r_max": (_num(0, strict_lo=True), 0.15),
        "sensitivity": (_num(0, 1), 1.0),
        "max_tries": (_int(1, 10_000), 50),
        "kappa": (_num(0), 0.75),
    },
    "sharing": {
        "mode": (_choice(SHARING_MODES), "data"),
        "R_c": (_num(0), 0.2),
    },
    "world": {
        "origin": (_triple, (-35.363262, 149.165237, 584.0)),
        "side_m": (_num(1, strict_lo=True), 200.0),
        "altitude_m": (_num(1), 20.0),
        "max_altitude_m": (_num(1), 120.0),
        "fence_margin_m": (_num(0), 20.0),
        "homes": (_points, None),
    },
    # The survey area from a map (planner.scenario.area). It sets the geography: the
    # origin's lat/lon become the south-west corner of the area's lat/lon bounding box
    # (world.origin keeps only its altitude, the ground's AMSL), the domain is the
    # projected bounding box x = [0, W], y = [0, H] in metres, and world.side_m =
    # max(W, H); giving domain.x, domain.y, domain.grid or world.side_m too is an error.
    # Every length is then in metres (world.homes, field sources), and the unit-square
    # defaults of gp.beta, gp.beta_bounds, hotspots.r_min, r_max and sharing.R_c are
    # multiplied by max(W, H) unless given.
    "area": {
        # a GeoJSON Polygon/MultiPolygon/Feature/FeatureCollection (holes are no-fly
        # zones) or a QGroundControl .plan (geoFence), relative to the scenario file
        "file": (_str, None),
        # the test grid's spacing in metres; default max(W, H) / 99 (100 nodes a side)
        "cell_m": (_num(0, strict_lo=True), None),
        # [[area.nofly]]: polygon = [[lat, lon], ...] or circle = [lat, lon, radius_m]
        "nofly": (_nofly, ()),
    },
    "vehicle": {
        "speed_m_s": (_num(0, 100, strict_lo=True), 10.0),
        "accel_m_s2": (_num(0, 50, strict_lo=True), 5.0),
        "climb_m_s": (_num(0, 50, strict_lo=True), 3.0),
        "acceptance_m": (_num(0, 1000, strict_lo=True), 1.0),
        "mission_window": (_int(0, 10_000), 20),
        "sensor": (_choice(("vehicle", "virtual")), "vehicle"),
        "sensor_name": (_str, "FIELD"),
        "sensor_noise": (_num(0), 0.0),
        # The stub's sensor streams NAMED_VALUE_FLOAT at this rate (simulated Hz; 0: off),
        # besides the reading it sends at each reached waypoint.
        "sensor_rate_hz": (_num(0, 1000), 2.0),
    },
}


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: `section(name)` gives a table with every default filled in."""

    tables: dict[str, dict[str, Any]]
    path: Path | None = None
    raw: dict[str, Any] = field(default_factory=dict)
    # The survey area of [area], None without one. Left out of repr (which keys the
    # sweep's saved jobs) and ==: the [area] table that made it is in `tables`.
    area: Area | None = field(default=None, repr=False, compare=False)

    def __getattr__(self, name: str) -> Any:
        # Lets code read scenario.gp["alpha"] for each table in SCHEMA.
        tables = object.__getattribute__(self, "tables")
        if name in tables:
            return tables[name]
        raise AttributeError(name)

    @property
    def base_dir(self) -> Path | None:
        return self.path.parent if self.path else None

    @property
    def grid(self) -> Grid:
        """The test grid over the domain (`planner.scenario.grid`): `domain.grid` nodes a
        side, or with [area] nodes `area.cell_m` metres apart."""
        if self.area is not None:
            from planner.scenario.area import grid

            return grid(self.domain["x"], self.domain["y"], self.tables["area"]["cell_m"])
        return Grid.square(self.domain["x"], self.domain["y"], self.domain["grid"])

    def test_points(self) -> np.ndarray:
        """The test grid X_test (ny * nx, 2), row-major with y as rows (image layout)."""
        return self.grid.points()

    def with_overrides(self, **tables: dict[str, Any]) -> Scenario:
        """A copy with some keys replaced, e.g. `with_overrides(scenario={"seed": 3})`."""
        raw = {k: dict(v) for k, v in self.raw.items()}
        for table, values in tables.items():
            raw.setdefault(table, {}).update(values)
        return validate(raw, self.path)


def default(table: str, key: str) -> Any:
    """The schema's default of `[table] key`: the one place a default is written."""
    return SCHEMA[table][key][1]


def grid_points(x_range: tuple[float, float], y_range: tuple[float, float], n: int) -> np.ndarray:
    """The n x n test points over a domain (`Grid.points`)."""
    return Grid.square(x_range, y_range, n).points()


def validate(raw: dict[str, Any], path: Path | None = None) -> Scenario:
    """Check a parsed TOML document against SCHEMA and the cross-key rules."""
    if not isinstance(raw, dict):
        raise ScenarioError("scenario: expected a TOML document")
    tables: dict[str, dict[str, Any]] = {}
    for name in raw:
        if name not in SCHEMA:
            raise ScenarioError(f"{name}: unknown table (expected one of {', '.join(SCHEMA)})")
        if not isinstance(raw[name], dict):
            raise ScenarioError(f"{name}: expected a table")
    for name, keys in SCHEMA.items():
        given = raw.get(name, {})
        for key in given:
            if key not in keys:
                raise ScenarioError(f"{name}.{key}: unknown key")
        tables[name] = {
            key: check(f"{name}.{key}", given[key]) if key in given else default
            for key, (check, default) in keys.items()
        }

    area = _area(raw, tables, path) if "area" in raw else None
    if area is None:
        # An old scenario's tables (and so its repr, the key of the sweep's saved jobs)
        # stay as they were.
        del tables["area"]
    d, f, h, w = tables["domain"], tables["field"], tables["hotspots"], tables["world"]
    for axis in ("x", "y"):
        lo, hi = d[axis]
        if not hi > lo:
            raise ScenarioError(f"domain.{axis}: zero-area domain, need lo < hi, got [{lo}, {hi}]")
    gp = tables["gp"]
    if gp["beta_bounds"] is None:
        side = min(d["x"][1] - d["x"][0], d["y"][1] - d["y"][0])
        gp["beta_bounds"] = (0.01 * side, side)
    for name in ("alpha", "beta", "noise"):
        lo, hi = gp[f"{name}_bounds"]
        if not lo <= gp[name] <= hi:
            raise ScenarioError(f"gp.{name}_bounds: must include gp.{name} ({gp[name]:g}), "
                                f"got [{lo:g}, {hi:g}]")
    if h["r_min"] > h["r_max"]:
        raise ScenarioError(f"hotspots.r_min: must be <= r_max ({h['r_max']}), got {h['r_min']}")
    if f["kind"] == "sources" and f["sources"] is None:
        raise ScenarioError("field.sources: required when field.kind = 'sources'")
    if f["kind"] == "family" and f["family"] is None:
        raise ScenarioError("field.family: required when field.kind = 'family'")
    if f["kind"] == "grid":
        if f["path"] is None:
            raise ScenarioError("field.path: required when field.kind = 'grid'")
        p = Path(f["path"])
        if path is not None and not p.is_absolute():
            p = path.parent / p
        try:
            arr = np.load(p)
        except (OSError, ValueError) as exc:
            raise ScenarioError(f"field.path: cannot read {p}: {exc}") from None
        if arr.ndim != 2 or min(arr.shape) < 2 or not np.all(np.isfinite(arr)):
            raise ScenarioError(f"field.path: need a finite 2-D array of at least 2x2, got {p}")
    if w["homes"] is not None:
        if len(w["homes"]) < tables["scenario"]["agents"]:
            raise ScenarioError(
                f"world.homes: {len(w['homes'])} homes for {tables['scenario']['agents']} agents"
            )
        for i, (x, y) in enumerate(w["homes"]):
            if not (d["x"][0] <= x <= d["x"][1] and d["y"][0] <= y <= d["y"][1]):
                raise ScenarioError(f"world.homes[{i}]: ({x}, {y}) is outside the domain")
            if area is not None and not area.contains(np.array([[x, y]]))[0]:
                raise ScenarioError(f"world.homes[{i}]: ({x}, {y}) is {area.why_outside(x, y)}")
    if w["altitude_m"] > w["max_altitude_m"]:
        raise ScenarioError(
            f"world.altitude_m: above world.max_altitude_m ({w['max_altitude_m']}), "
            f"got {w['altitude_m']}"
        )
    return Scenario(tables=tables, path=path, raw=raw, area=area)


def _area(raw: dict[str, Any], tables: dict[str, dict[str, Any]], path: Path | None) -> Area:
    """Read [area], and set the domain, origin, side and scaled defaults it implies."""
    from planner.scenario.area import AreaError, from_table, grid_size

    a = tables["area"]
    if a["file"] is None:
        raise ScenarioError("area.file: required in [area] (a GeoJSON or QGroundControl .plan)")
    for table, key in (("domain", "x"), ("domain", "y"), ("domain", "grid"),
                       ("world", "side_m")):
        if key in raw.get(table, {}):
            raise ScenarioError(f"{table}.{key}: not allowed with [area] (the area sets it)")
    w = tables["world"]
    try:
        built = from_table(a, path.parent if path else None, w["origin"][2])
    except AreaError as exc:
        raise ScenarioError(str(exc)) from None
    assert built is not None
    area, frame = built
    width, height = frame.x_range[1], frame.y_range[1]
    side = max(width, height)
    tables["domain"]["x"], tables["domain"]["y"] = (0.0, width), (0.0, height)
    w["origin"] = (frame.lat0, frame.lon0, w["origin"][2])
    w["side_m"] = side
    if a["cell_m"] is None:
        a["cell_m"] = side / 99
    nx, ny = grid_size(width, height, a["cell_m"])
    if min(nx, ny) < 2 or max(nx, ny) > MAX_GRID_SIDE:
        raise ScenarioError(f"area.cell_m: {a['cell_m']:g} m gives a {nx} x {ny} test grid "
                            f"over {width:.0f} x {height:.0f} m (need 2 to {MAX_GRID_SIDE} "
                            "nodes a side)")
    for table, key in UNIT_SQUARE_LENGTHS:
        if key not in raw.get(table, {}):
            tables[table][key] = tables[table][key] * side
    if tables["gp"]["beta_bounds"] is None:
        tables["gp"]["beta_bounds"] = (0.01 * side, side)
    return area


def load(path: str | Path) -> Scenario:
    """Read and validate a scenario file; every failure is a ScenarioError."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read: {exc.strerror}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{p}: not valid TOML: {exc}") from None
    return validate(raw, p)


def field_of(s: Scenario):
    """The scenario's truth field (for the simulator and metrics only, never a planner)."""
    from planner.scenario.fields import make_field

    return make_field(s.field, s.domain["x"], s.domain["y"], s.base_dir)


def homes(s: Scenario) -> np.ndarray:
    """Each agent's start position (N, 2) in domain units: `world.homes`, else drawn
    uniformly from the scenario seed (with [area], inside the allowed region). The stub
    and the offline simulator both use this, so a vehicle starts where its simulated twin
    does."""
    n = s.scenario["agents"]
    if s.world["homes"] is not None:
        return np.asarray(s.world["homes"][:n], dtype=float)
    rng = np.random.default_rng([s.scenario["seed"], 1])
    lo, hi = s.grid.lo, s.grid.hi
    if s.area is None:
        return lo + rng.random((n, 2)) * (hi - lo)
    from planner.scenario.area import draw_inside

    return draw_inside(s.area, n, lambda k: lo + rng.random((k, 2)) * (hi - lo))


def initial_plans(s: Scenario) -> np.ndarray:
    """Each agent's initial random measurement locations X_trn^i, shape (N, n_trn, 2).

    Uniform over the domain; with [area], a scrambled Halton sequence over the bounding
    box (its own per agent, from the scenario seed), keeping the points in the allowed
    region: a space-filling design, so a small or ragged area is still covered evenly."""
    n, m = s.scenario["agents"], s.scenario["n_trn"]
    lo, hi = s.grid.lo, s.grid.hi
    if s.area is None:
        rng = np.random.default_rng([s.scenario["seed"], 2])
        return lo + rng.random((n, m, 2)) * (hi - lo)
    from scipy.stats import qmc  # costly import: scenarios with [area] only

    from planner.scenario.area import draw_inside

    def design(agent: int) -> np.ndarray:
        halton = qmc.Halton(d=2, scramble=True,
                            rng=np.random.default_rng([s.scenario["seed"], 2, agent]))
        return draw_inside(area, m, lambda k: lo + halton.random(k) * (hi - lo))

    area = s.area
    return np.stack([design(agent) for agent in range(n)])
