"""The typed scenario: each table a frozen dataclass whose fields are the schema (types,
checks and defaults), the defaults the schema has always had, one-line errors naming the
key, and a repr that keys the sweep's saved jobs."""

import dataclasses
from pathlib import Path

import pytest

from planner.scenario import (
    GP,
    TABLES,
    AreaSpec,
    Domain,
    FieldSpec,
    Hotspots,
    Run,
    Scenario,
    ScenarioError,
    Sharing,
    VehicleSpec,
    World,
    default,
    load,
    validate,
)
from planner.scenario.schema import unit_lengths

pytestmark = pytest.mark.unit

MISSIONS = Path(__file__).resolve().parents[1] / "missions"

# Every key's default as the schema wrote it before the tables were dataclasses (the
# SCHEMA dict), written out again here so that a changed default shows.
DEFAULTS = {
    "scenario": {"name": "unnamed", "seed": 0, "agents": 4, "n_trn": 100, "method": "gpht"},
    "domain": {"x": (0.0, 1.0), "y": (0.0, 1.0), "grid": 100},
    "field": {"kind": "paper", "sources": None, "background": 0.0, "path": None,
              "bounds": None, "family": None, "index": 0, "family_seed": 0},
    "gp": {"alpha": 1.0, "beta": 0.1, "noise": 1e-6, "learn": "none", "refit_every": 20,
           "restarts": 4, "alpha_bounds": (0.01, 100.0), "beta_bounds": None,
           "noise_bounds": (1e-6, 10.0)},
    "hotspots": {"threshold": 1.0, "r_min": 0.05, "r_max": 0.15, "sensitivity": 1.0,
                 "max_tries": 50, "kappa": 0.75, "sentinel": 0.8},
    "sharing": {"mode": "data", "R_c": 0.2},
    "world": {"origin": (-35.363262, 149.165237, 584.0), "side_m": 200.0, "altitude_m": 20.0,
              "max_altitude_m": 120.0, "fence_margin_m": 20.0, "homes": None},
    "area": {"file": None, "cell_m": None, "nofly": ()},
    "vehicle": {"speed_m_s": 10.0, "accel_m_s2": 5.0, "climb_m_s": 3.0, "acceptance_m": 1.0,
                "mission_window": 20, "sensor": "vehicle", "sensor_name": "FIELD",
                "sensor_noise": 0.0, "sensor_rate_hz": 2.0},
}


def test_the_tables_and_their_defaults_are_the_schemas():
    assert list(TABLES) == list(DEFAULTS)  # the order unknown-table errors list them in
    for name, (_, spec) in TABLES.items():
        assert {f.name: f.default for f in dataclasses.fields(spec)} == DEFAULTS[name], name
        for key, value in DEFAULTS[name].items():
            assert default(name, key) == value
    assert Hotspots().kappa == Hotspots.kappa == default("hotspots", "kappa") == 0.75
    # a table's dataclass made bare is the table a file leaves out
    assert validate({}).hotspots == Hotspots() and validate({}).vehicle == VehicleSpec()


def test_unit_square_lengths_are_marked_on_their_keys():
    """With [area] these defaults are scaled by the area's side (tests/test_area.py)."""
    marked = {(name, k) for name, (_, spec) in TABLES.items() for k in unit_lengths(spec)}
    assert marked == {("gp", "beta"), ("hotspots", "r_min"), ("hotspots", "r_max"),
                      ("sharing", "R_c")}


def test_tables_are_typed_frozen_attributes():
    s = validate({"gp": {"alpha": 2}, "domain": {"x": [0, 2]}, "world": {"homes": [[0.1, 0.2]]},
                  "scenario": {"agents": 1}})
    for table, cls in ((s.scenario, Run), (s.domain, Domain), (s.field, FieldSpec),
                       (s.gp, GP), (s.hotspots, Hotspots), (s.sharing, Sharing),
                       (s.world, World), (s.vehicle, VehicleSpec)):
        assert dataclasses.is_dataclass(table) and isinstance(table, cls)
        assert cls.__dataclass_params__.frozen
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.gp.alpha = 3.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.gp = GP()
    # values have their table's types: an integer becomes a float, an array a tuple
    assert s.gp.alpha == 2.0 and isinstance(s.gp.alpha, float)
    assert s.domain.x == (0.0, 2.0) and s.world.homes == ((0.1, 0.2),)
    # beta_bounds is filled in: [0.01, 1] of the domain's shorter side
    assert s.gp.beta_bounds == (0.01, 1.0)
    assert s.area_spec is None and s.area is None


def test_an_area_gives_its_table_and_its_region():
    s = load(MISSIONS / "site.toml")
    assert isinstance(s.area_spec, AreaSpec) and s.area_spec.cell_m == 5.0
    assert s.area is not None and s.area_spec.file == "site.geojson"


@pytest.mark.parametrize("raw, message", [
    ({"gp": {"beta": -1}}, "gp.beta: must be > 0, got -1"),
    ({"gp": {"colour": 3}}, "gp.colour: unknown key"),
    ({"planets": {}}, "planets: unknown table (expected one of scenario, domain, field, gp, "
                      "hotspots, sharing, world, area, vehicle)"),
    ({"gp": 3}, "gp: expected a table"),
    ({"scenario": {"agents": True}}, "scenario.agents: expected an integer, got True"),
    ({"sharing": {"mode": "all"}},
     "sharing.mode: unknown value 'all' (expected one of none, average, data)"),
    ({"domain": {"x": [0.0]}}, "domain.x: expected a list of two numbers, got [0.0]"),
    ({"field": {"kind": "sources", "sources": [{"x": 0.5, "y": 0.5, "strength": 1.0}]}},
     "field.sources[0].width: missing"),
    ({"gp": {"beta": 2.0}}, "gp.beta_bounds: must include gp.beta (2), got [0.01, 1]"),
    ({"hotspots": {"r_min": 0.3}}, "hotspots.r_min: must be <= r_max (0.15), got 0.3"),
    ({"hotspots": {"sentinel": 1.5}}, "hotspots.sentinel: must be <= 1, got 1.5"),
    ({"hotspots": {"sentinel": 0}}, "hotspots.sentinel: must be > 0, got 0"),
    ({"area": {"cell_m": 5.0}},
     "area.file: required in [area] (a GeoJSON or QGroundControl .plan)"),
])
def test_a_bad_value_is_one_line_naming_the_key(raw, message):
    with pytest.raises(ScenarioError) as exc:
        validate(raw)
    assert str(exc.value) == message and "\n" not in message


def test_overrides_give_a_new_validated_scenario():
    s = load(MISSIONS / "paper.toml")
    learned = s.with_overrides(gp={"learn": "ml2"}, scenario={"seed": 3})
    assert (learned.gp.learn, learned.scenario.seed) == ("ml2", 3)
    assert (s.gp.learn, s.scenario.seed) == ("none", 0)  # the original is untouched
    assert learned.gp == dataclasses.replace(s.gp, learn="ml2")
    with pytest.raises(ScenarioError, match=r"^gp\.learn: unknown value"):
        s.with_overrides(gp={"learn": "ml3"})


def test_the_repr_keys_the_sweeps_saved_jobs():
    """Equal scenarios give the same job key, a changed value another; the survey area
    itself stays out of repr (its [area] table is in it)."""
    from planner.cli.sweep import job_key

    a, b = load(MISSIONS / "paper.toml"), load(MISSIONS / "paper.toml")
    assert a == b and job_key((a, 0, "gpht")) == job_key((b, 0, "gpht"))
    assert job_key((a, 0, "gpht")) != job_key((a.with_overrides(gp={"alpha": 2.0}), 0, "gpht"))
    for name, (attr, _) in TABLES.items():
        if getattr(a, attr) is not None:
            assert f"{attr}={getattr(a, attr)!r}" in repr(a), name
    site = load(MISSIONS / "site.toml")
    assert "area_spec=AreaSpec(" in repr(site) and "area=" not in repr(site)
    assert site == dataclasses.replace(site, area=None)  # not compared either
    assert [f.name for f in dataclasses.fields(Scenario) if not f.repr] == ["area"]


def test_agent_config_defaults_are_the_tables():
    """An AgentConfig made without a scenario has the schema's defaults (beta_bounds:
    the loader's for the unit square)."""
    from planner.core.agent import AgentConfig

    cfg = AgentConfig.from_scenario(validate({}), 1)
    bare = AgentConfig(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(AgentConfig)
                          if f.default is dataclasses.MISSING})
    keys = ("kappa", "learn", "refit_every", "restarts", "alpha_bounds", "beta_bounds",
            "noise_bounds")
    assert [getattr(bare, k) for k in keys] == [getattr(cfg, k) for k in keys]
    assert (bare.kappa, bare.learn, bare.refit_every) == (0.75, "none", 20)
