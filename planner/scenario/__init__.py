"""Scenario files (TOML): loading, validation and the validated scenario.

A scenario is one TOML file. Its tables and keys, with their types, allowed ranges and
defaults, are the dataclasses of `planner.scenario.schema`; anything else is an error.
This module owns `Scenario` (one typed attribute per table: `s.gp.alpha`,
`s.scenario.agents`), the rules between keys and tables, and what a scenario gives:
its test grid, truth field, homes and initial plans. Errors are raised as
`ScenarioError`, whose message names the key (`gp.beta: must be > 0, got -1`), so the CLI
can print one line and exit with status 2.

An optional `[area]` takes the survey area from a map (`planner.scenario.area`): it then
sets the domain, the origin and `world.side_m`, and lengths are in metres.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, replace
from dataclasses import field as attribute
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from planner.scenario.grid import Grid
from planner.scenario.schema import (
    GP,
    LEARN_MODES,
    MAX_GRID_SIDE,
    METHODS,
    SHARING_MODES,
    AreaSpec,
    Domain,
    FieldSpec,
    Hotspots,
    Run,
    ScenarioError,
    Sharing,
    Source,
    VehicleSpec,
    World,
    read_table,
    unit_lengths,
)

if TYPE_CHECKING:
    from planner.scenario.area import Area

__all__ = [
    "GP", "LEARN_MODES", "MAX_GRID_SIDE", "METHODS", "SHARING_MODES", "TABLES", "AreaSpec",
    "Domain", "FieldSpec", "Hotspots", "Run", "Scenario", "ScenarioError", "Sharing",
    "Source", "VehicleSpec", "World", "default", "field_of", "grid_points", "homes",
    "initial_plans", "load", "validate",
]


def _table(spec: type, toml: str | None = None) -> Any:
    """A Scenario attribute holding the TOML table `toml` (the attribute's own name
    unless given), read as the dataclass `spec`."""
    return attribute(metadata={"spec": spec, "toml": toml})


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: one attribute per table, every default filled in.

    Its repr is deterministic and holds every value (the sweep keys its saved jobs by
    it, `planner.cli.sweep.job_key`)."""

    # In the order of the schema: validation checks, and error messages list, the
    # tables in this order.
    scenario: Run = _table(Run)
    domain: Domain = _table(Domain)
    field: FieldSpec = _table(FieldSpec)
    gp: GP = _table(GP)
    hotspots: Hotspots = _table(Hotspots)
    sharing: Sharing = _table(Sharing)
    world: World = _table(World)
    # [area] as given, None without one; `area` is the survey area it describes.
    area_spec: AreaSpec | None = _table(AreaSpec, "area")
    vehicle: VehicleSpec = _table(VehicleSpec)
    path: Path | None = None
    raw: dict[str, Any] = attribute(default_factory=dict)
    # The survey area of [area], None without one. Left out of repr (which keys the
    # sweep's saved jobs) and ==: the [area] table that made it is in `area_spec`.
    area: Area | None = attribute(default=None, repr=False, compare=False)

    @property
    def base_dir(self) -> Path | None:
        return self.path.parent if self.path else None

    @property
    def grid(self) -> Grid:
        """The test grid over the domain (`planner.scenario.grid`): `domain.grid` nodes a
        side, or with [area] nodes `area.cell_m` metres apart."""
        if self.area is not None:
            from planner.scenario.area import grid

            assert self.area_spec is not None and self.area_spec.cell_m is not None
            return grid(self.domain.x, self.domain.y, self.area_spec.cell_m)
        return Grid.square(self.domain.x, self.domain.y, self.domain.grid)

    def test_points(self) -> np.ndarray:
        """The test grid X_test (ny * nx, 2), row-major with y as rows (image layout)."""
        return self.grid.points()

    def with_overrides(self, **tables: dict[str, Any]) -> Scenario:
        """A copy with some keys replaced, e.g. `with_overrides(scenario={"seed": 3})`:
        the file's tables with these keys, validated again."""
        raw = {k: dict(v) for k, v in self.raw.items()}
        for table, values in tables.items():
            raw.setdefault(table, {}).update(values)
        return validate(raw, self.path)


# TOML table -> (its Scenario attribute, its dataclass), in the order of the schema.
TABLES: dict[str, tuple[str, type]] = {
    f.metadata["toml"] or f.name: (f.name, f.metadata["spec"])
    # (not `fields`: the submodule planner.scenario.fields takes that name here)
    for f in dataclasses.fields(Scenario) if "spec" in f.metadata
}


def default(table: str, key: str) -> Any:
    """The default of `[table] key`, as its dataclass writes it (the one place it is)."""
    spec = TABLES[table][1]
    return {f.name: f.default for f in dataclasses.fields(spec)}[key]


def grid_points(x_range: tuple[float, float], y_range: tuple[float, float], n: int) -> np.ndarray:
    """The n x n test points over a domain (`Grid.points`)."""
    return Grid.square(x_range, y_range, n).points()


def validate(raw: dict[str, Any], path: Path | None = None) -> Scenario:
    """Check a parsed TOML document against the schema and the cross-key rules."""
    if not isinstance(raw, dict):
        raise ScenarioError("scenario: expected a TOML document")
    for name in raw:
        if name not in TABLES:
            raise ScenarioError(f"{name}: unknown table (expected one of {', '.join(TABLES)})")
        if not isinstance(raw[name], dict):
            raise ScenarioError(f"{name}: expected a table")
    tables: dict[str, Any] = {attr: read_table(spec, name, raw.get(name, {}))
                              for name, (attr, spec) in TABLES.items()}
    if "area" not in raw:
        tables["area_spec"] = None  # no [area], no survey area
    s = Scenario(**tables, path=path, raw=raw)
    if s.area_spec is not None:
        s = _area(s)

    d, f, h, w, gp = s.domain, s.field, s.hotspots, s.world, s.gp
    for axis in ("x", "y"):
        lo, hi = getattr(d, axis)
        if not hi > lo:
            raise ScenarioError(f"domain.{axis}: zero-area domain, need lo < hi, got [{lo}, {hi}]")
    if gp.beta_bounds is None:
        # [0.01, 1] of the domain's side: with [area], its longer side (world.side_m,
        # as every unit-square length is scaled); else the shorter.
        side = w.side_m if s.area is not None else min(d.x[1] - d.x[0], d.y[1] - d.y[0])
        gp = replace(gp, beta_bounds=(0.01 * side, side))
        s = replace(s, gp=gp)
    for name in ("alpha", "beta", "noise"):
        value = getattr(gp, name)
        lo, hi = getattr(gp, f"{name}_bounds")
        if not lo <= value <= hi:
            raise ScenarioError(f"gp.{name}_bounds: must include gp.{name} ({value:g}), "
                                f"got [{lo:g}, {hi:g}]")
    if h.r_min > h.r_max:
        raise ScenarioError(f"hotspots.r_min: must be <= r_max ({h.r_max}), got {h.r_min}")
    if f.kind == "sources" and f.sources is None:
        raise ScenarioError("field.sources: required when field.kind = 'sources'")
    if f.kind == "family" and f.family is None:
        raise ScenarioError("field.family: required when field.kind = 'family'")
    if f.kind == "grid":
        if f.path is None:
            raise ScenarioError("field.path: required when field.kind = 'grid'")
        p = Path(f.path)
        if path is not None and not p.is_absolute():
            p = path.parent / p
        try:
            arr = np.load(p)
        except (OSError, ValueError) as exc:
            raise ScenarioError(f"field.path: cannot read {p}: {exc}") from None
        if arr.ndim != 2 or min(arr.shape) < 2 or not np.all(np.isfinite(arr)):
            raise ScenarioError(f"field.path: need a finite 2-D array of at least 2x2, got {p}")
    if w.homes is not None:
        if len(w.homes) < s.scenario.agents:
            raise ScenarioError(f"world.homes: {len(w.homes)} homes for {s.scenario.agents} agents")
        for i, (x, y) in enumerate(w.homes):
            if not (d.x[0] <= x <= d.x[1] and d.y[0] <= y <= d.y[1]):
                raise ScenarioError(f"world.homes[{i}]: ({x}, {y}) is outside the domain")
            if s.area is not None and not s.area.contains(np.array([[x, y]]))[0]:
                raise ScenarioError(f"world.homes[{i}]: ({x}, {y}) is {s.area.why_outside(x, y)}")
    if w.altitude_m > w.max_altitude_m:
        raise ScenarioError(
            f"world.altitude_m: above world.max_altitude_m ({w.max_altitude_m}), "
            f"got {w.altitude_m}"
        )
    return s


def _area(s: Scenario) -> Scenario:
    """Read [area], and set the domain, origin, side and scaled defaults it implies."""
    from planner.scenario.area import AreaError, from_table, grid_size

    a, raw = s.area_spec, s.raw
    assert a is not None
    if a.file is None:
        raise ScenarioError("area.file: required in [area] (a GeoJSON or QGroundControl .plan)")
    for table, key in (("domain", "x"), ("domain", "y"), ("domain", "grid"),
                       ("world", "side_m")):
        if key in raw.get(table, {}):
            raise ScenarioError(f"{table}.{key}: not allowed with [area] (the area sets it)")
    try:
        built = from_table(a, s.base_dir, s.world.origin[2])
    except AreaError as exc:
        raise ScenarioError(str(exc)) from None
    assert built is not None
    area, frame = built
    width, height = frame.x_range[1], frame.y_range[1]
    side = max(width, height)
    if a.cell_m is None:
        a = replace(a, cell_m=side / 99)
    assert a.cell_m is not None
    nx, ny = grid_size(width, height, a.cell_m)
    if min(nx, ny) < 2 or max(nx, ny) > MAX_GRID_SIDE:
        raise ScenarioError(f"area.cell_m: {a.cell_m:g} m gives a {nx} x {ny} test grid "
                            f"over {width:.0f} x {height:.0f} m (need 2 to {MAX_GRID_SIDE} "
                            "nodes a side)")
    # Lengths whose defaults are written for the unit square, scaled unless given.
    scaled = {}
    for name, (attr, _) in TABLES.items():
        table = getattr(s, attr)
        lengths = {k: getattr(table, k) * side for k in unit_lengths(table)
                   if k not in raw.get(name, {})}
        if lengths:
            scaled[attr] = replace(table, **lengths)
    return replace(
        s, **scaled, area_spec=a, area=area,
        domain=replace(s.domain, x=(0.0, width), y=(0.0, height)),
        world=replace(s.world, origin=(frame.lat0, frame.lon0, s.world.origin[2]), side_m=side),
    )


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

    return make_field(s.field, s.domain.x, s.domain.y, s.base_dir)


def homes(s: Scenario) -> np.ndarray:
    """Each agent's start position (N, 2) in domain units: `world.homes`, else drawn
    uniformly from the scenario seed (with [area], inside the allowed region). The stub
    and the offline simulator both use this, so a vehicle starts where its simulated twin
    does."""
    n = s.scenario.agents
    if s.world.homes is not None:
        return np.asarray(s.world.homes[:n], dtype=float)
    rng = np.random.default_rng([s.scenario.seed, 1])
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
    n, m = s.scenario.agents, s.scenario.n_trn
    lo, hi = s.grid.lo, s.grid.hi
    if s.area is None:
        rng = np.random.default_rng([s.scenario.seed, 2])
        return lo + rng.random((n, m, 2)) * (hi - lo)
    from scipy.stats import qmc  # costly import: scenarios with [area] only

    from planner.scenario.area import draw_inside

    def design(agent: int) -> np.ndarray:
        halton = qmc.Halton(d=2, scramble=True,
                            rng=np.random.default_rng([s.scenario.seed, 2, agent]))
        return draw_inside(area, m, lambda k: lo + halton.random(k) * (hi - lo))

    area = s.area
    return np.stack([design(agent) for agent in range(n)])
