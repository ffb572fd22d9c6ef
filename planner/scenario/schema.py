"""The scenario schema: one frozen dataclass per TOML table, and the checks of its keys.

Each key of a table is a field of its dataclass, written with `key(default, check)`: the
field's annotation is the key's type once validated, `default` is what a file that
leaves the key out gets, and `check(name, value)` validates a value from the file and
converts it to that type (a TOML array becomes a tuple, an integer a float), raising
`ScenarioError` with a one-line message that names the key (`gp.beta: must be > 0, got
-1`). So these classes are the schema: there is no other list of keys, types or defaults.
`read_table` checks one table of a parsed file against its class. The rules between keys
and tables, and the scenario as a whole, are `planner.scenario`'s.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any, TypeVar

from planner.scenario.families import FAMILIES
from planner.scenario.fields import FIELD_KINDS

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

    from planner.scenario.area import NoFly

# The names of the methods in planner.core.methods (a test keeps them the same): the
# three methods, and ablations that each add or remove one part (docs/ablation.md).
# `+tour` visits the plan in the short order `safe` uses (nearest neighbour, then 2-opt,
# again after every move); `safe-mean` judges the unsafe set by the mean alone (no
# upper confidence bound); `safe-noroute` flies straight legs (no routing round U);
# `safe-seek` moves a point to the most uncertain safe cell near the nearest one;
# `safe-sense` is `safe-seek` heeding the readings streamed on the way; `safe-probe` is
# `safe-sense` measuring once each region those readings find.
METHODS = ("gp", "gpht", "safe", "gp+tour", "gpht+tour", "safe-mean", "safe-noroute",
           "safe-seek", "safe-sense", "safe-probe")
SHARING_MODES = ("none", "average", "data")
LEARN_MODES = ("none", "ml2")
# The most test-grid nodes along a side (domain.grid, or an area's cells).
MAX_GRID_SIDE = 5000

Check = Callable[[str, Any], Any]
T = TypeVar("T")
Table = TypeVar("Table", bound="DataclassInstance")


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the offending key."""


def key(default: T, check: Check, *, unit_length: bool = False) -> T:
    """A key of a table: its default (None: optional, no value) and its check.

    `unit_length`: a length whose default is written for the unit square; with [area]
    the domain is in metres, and a default the file did not give is scaled by the
    area's longer side (`planner.scenario`)."""
    return field(default=default, metadata={"check": check, "unit_length": unit_length})


def read_table(cls: type[Table], name: str, given: Mapping[str, Any]) -> Table:
    """Table `name` of a parsed file (its `given` keys) as `cls`: every key checked, in
    the order of the class, and the defaults of those left out."""
    keys = {f.name: f for f in fields(cls)}
    for k in given:
        if k not in keys:
            raise ScenarioError(f"{name}.{k}: unknown key")
    return cls(**{k: f.metadata["check"](f"{name}.{k}", given[k])
                  for k, f in keys.items() if k in given})


def unit_lengths(table: Any) -> tuple[str, ...]:
    """The keys of a table (an instance or a class) that are unit-square lengths."""
    return tuple(f.name for f in fields(table) if f.metadata.get("unit_length"))


# --- checks: each validates one value from the file and gives it its type --------------


def _num(lo: float | None = None, hi: float | None = None,
         strict_lo: bool = False) -> Callable[[str, Any], float]:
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


def _int(lo: int | None = None, hi: int | None = None) -> Callable[[str, Any], int]:
    def check(key: str, v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise ScenarioError(f"{key}: expected an integer, got {v!r}")
        if lo is not None and v < lo:
            raise ScenarioError(f"{key}: must be >= {lo}, got {v}")
        if hi is not None and v > hi:
            raise ScenarioError(f"{key}: must be <= {hi}, got {v}")
        return v

    return check


def _choice(options: tuple[str, ...]) -> Callable[[str, Any], str]:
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


def _pair(check_item: Callable[[str, Any], float]
          ) -> Callable[[str, Any], tuple[float, float]]:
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


def _points(key: str, v: Any) -> tuple[tuple[float, float], ...]:
    if not isinstance(v, list):
        raise ScenarioError(f"{key}: expected a list of [x, y] points, got {v!r}")
    return tuple(_pair(_num())(f"{key}[{i}]", p) for i, p in enumerate(v))


@dataclass(frozen=True)
class Source:
    """One Gaussian point source of `field.sources` (`planner.scenario.fields.Sources`)."""

    x: float
    y: float
    strength: float
    width: float


def _table(k: str, v: Any, keys: set[str], what: str) -> None:
    """Item `k` of a list of tables: a table of no keys but `keys` (`what` names them)."""
    if not isinstance(v, dict):
        raise ScenarioError(f"{k}: expected a table {what}")
    extra = set(v) - keys
    if extra:
        raise ScenarioError(f"{k}.{sorted(extra)[0]}: unknown key")


def _sources(key: str, v: Any) -> tuple[Source, ...]:
    if not isinstance(v, list) or not v:
        raise ScenarioError(f"{key}: expected a non-empty list of {{x, y, strength, width}}")
    out = []
    for i, s in enumerate(v):
        k = f"{key}[{i}]"
        _table(k, s, {"x", "y", "strength", "width"}, "{x, y, strength, width}")
        missing = {"x", "y", "strength", "width"} - set(s)
        if missing:
            raise ScenarioError(f"{k}.{sorted(missing)[0]}: missing")
        out.append(Source(
            x=_num()(f"{k}.x", s["x"]),
            y=_num()(f"{k}.y", s["y"]),
            strength=_num()(f"{k}.strength", s["strength"]),
            width=_num(0, strict_lo=True)(f"{k}.width", s["width"]),
        ))
    return tuple(out)


def _nofly(key: str, v: Any) -> tuple[NoFly, ...]:
    # Only a scenario with [area] gets here: shapely and pymap3d load for those alone.
    from planner.scenario.area import AreaError, NoFly, latlon, radius

    if not isinstance(v, list):
        raise ScenarioError(f"{key}: expected [[{key}]] tables, got {v!r}")
    out = []
    for i, z in enumerate(v):
        k = f"{key}[{i}]"
        _table(k, z, {"polygon", "circle"}, "with polygon or circle")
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


# --- the tables ------------------------------------------------------------------------


@dataclass(frozen=True)
class Run:
    """[scenario]: what runs: its name, seed, team size, measurements and method."""

    name: str = key("unnamed", _str)
    seed: int = key(0, _int(0))
    agents: int = key(4, _int(1, 250))
    n_trn: int = key(100, _int(1, 100_000))
    method: str = key("gpht", _choice(METHODS))


@dataclass(frozen=True)
class Domain:
    """[domain]: the field's domain and the test grid's nodes a side."""

    x: tuple[float, float] = key((0.0, 1.0), _pair(_num()))
    y: tuple[float, float] = key((0.0, 1.0), _pair(_num()))
    grid: int = key(100, _int(2, MAX_GRID_SIDE))


@dataclass(frozen=True)
class FieldSpec:
    """[field]: the truth field (`planner.scenario.fields.make_field`)."""

    kind: str = key("paper", _choice(FIELD_KINDS))
    sources: tuple[Source, ...] | None = key(None, _sources)
    background: float = key(0.0, _num())
    path: str | None = key(None, _str)
    # the field's range: the recording's colour scale, and a vehicle's reading more than
    # one width beyond it is a sensor fault (planner.flight.readings.plausible)
    bounds: tuple[float, float] | None = key(None, _pair(_num()))
    # kind = "family": field `index` of a family of random fields (planner.scenario.families)
    family: str | None = key(None, _choice(FAMILIES))
    index: int = key(0, _int(0))
    family_seed: int = key(0, _int(0))


@dataclass(frozen=True)
class GP:
    """[gp]: the Gaussian process's hyperparameters, fixed or learned."""

    alpha: float = key(1.0, _num(0, strict_lo=True))
    beta: float = key(0.1, _num(0, strict_lo=True), unit_length=True)
    noise: float = key(1e-6, _num(0))
    # "ml2": alpha, beta and noise fitted by maximum marginal likelihood every
    # refit_every measurements, within the bounds (planner.core.learn); beta_bounds
    # defaults to [0.01, 1] of the domain's side.
    learn: str = key("none", _choice(LEARN_MODES))
    refit_every: int = key(20, _int(1, 1_000_000))
    restarts: int = key(4, _int(0, 50))
    alpha_bounds: tuple[float, float] = key((0.01, 100.0), _pair(_num(0, strict_lo=True)))
    beta_bounds: tuple[float, float] | None = key(None, _pair(_num(0, strict_lo=True)))
    noise_bounds: tuple[float, float] = key((1e-6, 10.0), _pair(_num(0, strict_lo=True)))


@dataclass(frozen=True)
class Hotspots:
    """[hotspots]: the high-intensity map, its circles, and `safe`'s unsafe set."""

    threshold: float = key(1.0, _num())
    r_min: float = key(0.05, _num(0, strict_lo=True), unit_length=True)
    r_max: float = key(0.15, _num(0, strict_lo=True), unit_length=True)
    sensitivity: float = key(1.0, _num(0, 1))
    max_tries: int = key(50, _int(1, 10_000))
    kappa: float = key(0.75, _num(0))
    # `safe-sense`: a reading streamed on the way above sentinel x threshold marks a hot
    # region ahead (docs/safe.md)
    sentinel: float = key(0.8, _num(0, 1, strict_lo=True))


@dataclass(frozen=True)
class Sharing:
    """[sharing]: what agents share, and within what range."""

    mode: str = key("data", _choice(SHARING_MODES))
    R_c: float = key(0.2, _num(0), unit_length=True)


@dataclass(frozen=True)
class World:
    """[world]: where the domain lies on Earth, how high the team flies, its homes."""

    origin: tuple[float, float, float] = key((-35.363262, 149.165237, 584.0), _triple)
    side_m: float = key(200.0, _num(1, strict_lo=True))
    altitude_m: float = key(20.0, _num(1))
    max_altitude_m: float = key(120.0, _num(1))
    fence_margin_m: float = key(20.0, _num(0))
    homes: tuple[tuple[float, float], ...] | None = key(None, _points)


@dataclass(frozen=True)
class AreaSpec:
    """[area]: the survey area from a map (planner.scenario.area).

    It sets the geography: the origin's lat/lon become the south-west corner of the
    area's lat/lon bounding box (world.origin keeps only its altitude, the ground's
    AMSL), the domain is the projected bounding box x = [0, W], y = [0, H] in metres, and
    world.side_m = max(W, H); giving domain.x, domain.y, domain.grid or world.side_m too
    is an error. Every length is then in metres (world.homes, field sources), and the
    unit-square defaults (`unit_length`, and gp.beta_bounds) are multiplied by max(W, H)
    unless given."""

    # a GeoJSON Polygon/MultiPolygon/Feature/FeatureCollection (holes are no-fly
    # zones) or a QGroundControl .plan (geoFence), relative to the scenario file
    file: str | None = key(None, _str)
    # the test grid's spacing in metres; default max(W, H) / 99 (100 nodes a side)
    cell_m: float | None = key(None, _num(0, strict_lo=True))
    # [[area.nofly]]: polygon = [[lat, lon], ...] or circle = [lat, lon, radius_m]
    nofly: tuple[NoFly, ...] = key((), _nofly)


@dataclass(frozen=True)
class VehicleSpec:
    """[vehicle]: how a vehicle flies and what it senses."""

    speed_m_s: float = key(10.0, _num(0, 100, strict_lo=True))
    accel_m_s2: float = key(5.0, _num(0, 50, strict_lo=True))
    climb_m_s: float = key(3.0, _num(0, 50, strict_lo=True))
    acceptance_m: float = key(1.0, _num(0, 1000, strict_lo=True))
    mission_window: int = key(20, _int(0, 10_000))
    sensor: str = key("vehicle", _choice(("vehicle", "virtual")))
    sensor_name: str = key("FIELD", _str)
    sensor_noise: float = key(0.0, _num(0))
    # The stub's sensor streams NAMED_VALUE_FLOAT at this rate (simulated Hz; 0: off),
    # besides the reading it sends at each reached waypoint.
    sensor_rate_hz: float = key(2.0, _num(0, 1000))
