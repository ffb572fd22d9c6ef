"""Families of random truth fields (planner.scenario.families) and `gpht compare --family`."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from planner.scenario import ScenarioError, field_of, grid_points, validate
from planner.scenario.families import FAMILIES, GRID_CELLS, generate
from planner.scenario.fields import GridField, Sources

pytestmark = pytest.mark.flight
GPHT = [sys.executable, "-m", "planner.cli"]


@pytest.mark.parametrize("family", FAMILIES)
def test_a_field_is_drawn_again_from_its_name_and_index(family):
    pts = grid_points((0, 2), (1, 3), 30)
    a = generate(family, 3, (0, 2), (1, 3), seed=1).field(pts)
    np.testing.assert_array_equal(a, generate(family, 3, (0, 2), (1, 3), seed=1).field(pts))
    assert not np.allclose(a, generate(family, 4, (0, 2), (1, 3), seed=1).field(pts))
    assert not np.allclose(a, generate(family, 3, (0, 2), (1, 3), seed=2).field(pts))
    assert np.all(np.isfinite(a)) and a.max() > 1.0 > a.min()  # the threshold of 1 cuts


def test_sources_have_1_to_8_sources_of_widths_within_a_fifth_of_the_side():
    counts = set()
    for k in range(60):
        f = generate("sources", k, (0.0, 50.0), (0.0, 50.0)).field
        assert isinstance(f, Sources)
        counts.add(len(f.widths))
        assert np.all((f.widths >= 0.02 * 50) & (f.widths <= 0.2 * 50))
        assert np.all((f.centers >= 0) & (f.centers <= 50)) and f.background >= 0
    assert counts == set(range(1, 9))


def test_grf_has_the_squared_exponential_correlation_of_its_length_scale():
    # At a lag of one length scale the SE correlation is exp(-1/2); checked on fields
    # whose scale is small against the domain, where the sample estimate is close.
    seen = 0
    for k in range(20):
        g = generate("grf", k)
        if g.length_scale > 0.1:
            continue
        assert isinstance(g.field, GridField) and 0.03 <= g.length_scale <= 0.3
        v = (g.field.values - g.field.values.mean()) / g.field.values.std()
        lag = int(round(g.length_scale * (GRID_CELLS - 1)))
        corr = 0.5 * (np.mean(v[:, :-lag] * v[:, lag:]) + np.mean(v[:-lag] * v[lag:]))
        assert corr == pytest.approx(np.exp(-0.5), abs=0.1)
        seen += 1
    assert seen >= 3


def test_mixed_takes_each_family_in_turn():
    assert [generate("mixed", k).family for k in range(5)] == [
        "sources", "grf", "ridges", "plumes", "sources"]


def test_a_scenario_names_a_family_field():
    s = validate({"field": {"kind": "family", "family": "plumes", "index": 2}})
    pts = s.test_points()
    np.testing.assert_array_equal(field_of(s)(pts), generate("plumes", 2).field(pts))
    with pytest.raises(ScenarioError, match="^field.family:"):
        validate({"field": {"kind": "family"}})
    with pytest.raises(ScenarioError, match="^field.family:"):
        validate({"field": {"kind": "family", "family": "lava"}})


def gpht(*args, timeout=120):
    return subprocess.run([*GPHT, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def test_compare_on_a_family_reports_spread_across_fields(small_config, tmp_path):
    out = tmp_path / "fam"
    r = gpht("compare", "--config", small_config, "--family", "mixed", "--fields", 3,
             "--seeds", 2, "--jobs", 2, "--methods", "gp,gpht", "--out", out)
    assert r.returncode == 0, r.stderr
    assert "median" in r.stdout and "gpht vs gp" in r.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["family"], summary["fields"], summary["seeds"]) == ("mixed", 3, 2)
    assert [p["family"] for p in summary["per_field"]] == ["sources", "grf", "ridges"]
    for m in ("gp", "gpht"):
        for k in ("rmse", "inside_count", "path_exposure", "distance"):
            v = summary["methods"][m][k]
            per = [p[m][k] for p in summary["per_field"]]
            assert v["median"] == pytest.approx(np.median(per))
            assert min(per) <= v["p10"] <= v["median"] <= v["p90"] <= max(per)
            assert min(per) <= v["ci_lo"] <= v["median"] <= v["ci_hi"] <= max(per)
    # The fields differ, so the figures do.
    assert len({p["gp"]["rmse"] for p in summary["per_field"]}) == 3
    assert len(list((out / "jobs").glob("*.pkl"))) == 3 * 2 * 2


def test_family_noise_is_a_share_of_each_fields_range(small_config, tmp_path):
    out = tmp_path / "noisy"
    r = gpht("compare", "--config", small_config, "--family", "sources", "--fields", 2,
             "--seeds", 1, "--jobs", 1, "--methods", "gp", "--noise-of-range", 0.05,
             "--out", out)
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    pts = grid_points((0, 1), (0, 1), 30)  # the small scenario's test grid
    for p in summary["per_field"]:
        span = np.ptp(generate("sources", p["index"]).field(pts))
        assert p["sensor_noise"] == pytest.approx(0.05 * span)


@pytest.mark.parametrize("args, key", [
    (("--family", "lava"), "--family"),
    (("--family", "grf", "--fields", 0), "--fields"),
    (("--family", "grf", "--noise-of-range", -0.1), "--noise-of-range"),
])
def test_bad_family_input_is_one_line_exit_2(small_config, tmp_path, args, key):
    r = gpht("compare", "--config", small_config, *args, "--out", tmp_path / "x")
    assert r.returncode == 2 and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in r.stderr
