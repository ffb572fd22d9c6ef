"""Scenario validation and the truth fields."""

import math

import numpy as np
import pytest

from planner.scenario import FieldSpec, ScenarioError, Source, homes, initial_plans, load, validate
from planner.scenario.fields import GridField, Sources, make_field, paper

pytestmark = pytest.mark.unit


def test_paper_scenario_loads_with_the_papers_values():
    s = load("missions/paper.toml")
    assert s.scenario.agents == 4 and s.scenario.n_trn == 100
    assert s.domain.grid == 100 and s.test_points().shape == (10_000, 2)
    assert (s.gp.alpha, s.gp.beta, s.hotspots.threshold) == (1.0, 0.1, 1.0)
    assert (s.hotspots.r_min, s.hotspots.r_max, s.hotspots.sensitivity) == (
        0.05, 0.15, 1.0)


@pytest.mark.parametrize("raw, key", [
    ({"gp": {"alpha": 1, "colour": 3}}, "gp.colour"),
    ({"hotspots": {"r_min": -0.1}}, "hotspots.r_min"),
    ({"hotspots": {"threshold": math.nan}}, "hotspots.threshold"),
    ({"scenario": {"agents": 0}}, "scenario.agents"),
    ({"field": {"kind": "lava"}}, "field.kind"),
    ({"gp": {"beta": "wide"}}, "gp.beta"),
    ({"domain": {"x": [1.0, 1.0]}}, "domain.x"),
    ({"world": {"homes": [[0.1, 0.1]]}, "scenario": {"agents": 2}}, "world.homes"),
    ({"planets": {}}, "planets"),
    ({"field": {"kind": "sources"}}, "field.sources"),
])
def test_bad_values_name_the_key(raw, key):
    with pytest.raises(ScenarioError) as exc:
        validate(raw)
    assert str(exc.value).startswith(key + ":") or str(exc.value).startswith(key + "[")


def test_not_toml_is_a_scenario_error(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("this is = = not toml")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load(p)


def test_homes_and_plans_are_seeded_and_inside_the_domain():
    s = validate({"scenario": {"agents": 3, "n_trn": 7, "seed": 5}})
    h, p = homes(s), initial_plans(s)
    assert h.shape == (3, 2) and p.shape == (3, 7, 2)
    assert np.all((p >= 0) & (p <= 1)) and np.all((h >= 0) & (h <= 1))
    np.testing.assert_array_equal(p, initial_plans(s))
    assert not np.array_equal(p, initial_plans(s.with_overrides(scenario={"seed": 6})))


def test_paper_field_values():
    pts = np.array([[0.25, 0.0], [0.75, 0.25], [0.0, 0.5]])
    np.testing.assert_allclose(paper(pts), [2.0, -2.0, 1.0], atol=1e-12)
    assert paper(np.zeros((4, 5, 2))).shape == (4, 5)


def test_sources_field_is_a_sum_of_gaussians():
    f = make_field(FieldSpec(kind="sources", background=0.1,
                             sources=(Source(x=0.2, y=0.2, strength=2.0, width=0.1),
                                      Source(x=0.8, y=0.5, strength=1.0, width=0.05))))
    assert isinstance(f, Sources)
    assert f(np.array([0.2, 0.2])) == pytest.approx(2.1 + np.exp(-(0.36 + 0.09) / 0.005))
    assert f(np.array([[0.8, 0.5], [5.0, 5.0]])) == pytest.approx([1.1, 0.1], abs=1e-6)


def test_grid_field_is_bilinear(tmp_path):
    values = np.array([[0.0, 1.0], [2.0, 3.0]])  # rows are y
    np.save(tmp_path / "g.npy", values)
    s = validate({"field": {"kind": "grid", "path": str(tmp_path / "g.npy")}})
    f = make_field(s.field)
    assert isinstance(f, GridField)
    np.testing.assert_allclose(f(np.array([[0, 0], [1, 0], [0, 1], [0.5, 0.5]])),
                               [0, 1, 2, 1.5])
    # One point gives one value of shape (), as every field kind does (a sensor reading).
    assert f(np.array([0.5, 0.5])).shape == () and f(np.zeros((3, 4, 2))).shape == (3, 4)


def test_agent_config_defaults_are_the_schema_defaults(tmp_path):
    """The one default of `hotspots.kappa` is the schema's: an AgentConfig made without a
    scenario gets the same kappa as one made from a scenario that leaves it out."""
    from planner.core.agent import AgentConfig
    from planner.scenario import default, load

    path = tmp_path / "s.toml"
    path.write_text('[scenario]\nname = "k"\n')
    cfg = AgentConfig.from_scenario(load(path), 1)
    bare = AgentConfig(**{k: getattr(cfg, k) for k in AgentConfig.__dataclass_fields__
                          if k != "kappa"})
    assert bare.kappa == cfg.kappa == default("hotspots", "kappa") == 0.75


def test_one_grid_on_a_non_square_domain():
    """The grid's geometry comes from one place (planner.scenario.grid); `side_m` is the
    longer side of the domain."""
    from vehicle_io.geodesy import GeoFrame

    s = validate({"scenario": {"name": "tall", "agents": 1, "n_trn": 6, "seed": 2},
                  "domain": {"x": [0.0, 1.0], "y": [0.0, 2.0], "grid": 21},
                  "world": {"side_m": 400.0}})
    g = s.grid
    assert g.shape == (21, 21) and g.extent == (0.0, 1.0, 0.0, 2.0)
    pts = g.points()
    assert pts[0].tolist() == [0.0, 0.0] and pts[-1].tolist() == [1.0, 2.0]
    assert pts[1, 1] == 0.0 and pts[21, 1] == 0.1  # x fastest, y down the rows
    np.testing.assert_array_equal(pts, s.test_points())
    assert GeoFrame.from_scenario(s).metres_per_unit == 200.0
