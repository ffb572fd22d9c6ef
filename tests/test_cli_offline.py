"""`gpht sim` and `gpht compare` end to end, as a user runs them, and their bad-input paths."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.flight

GPHT = [sys.executable, "-m", "planner.cli"]


def run(*args, timeout=120):
    return subprocess.run([*GPHT, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def test_sim_prints_a_table(small_config):
    r = run("sim", "--config", small_config, "--method", "gpht", "--seed", 3)
    assert r.returncode == 0, r.stderr
    assert "gpht, seed 3" in r.stdout and "team" in r.stdout


def test_sim_out_writes_summary_figures_and_gis_files(small_config, tmp_path):
    import rasterio  # only this test reads a GeoTIFF

    out = tmp_path / "sim"
    r = run("sim", "--config", small_config, "--out", out)
    assert r.returncode == 0, r.stderr
    assert "estimate.tif" in r.stdout and "summary.json" in r.stdout
    assert (out / "summary.json").exists() and len(list(out.glob("fig*.png"))) == 5
    with rasterio.open(out / "estimate.tif") as src:
        assert src.count == 2 and src.crs is not None
    kinds = {f["properties"]["kind"] for name in ("hotspots.geojson", "flights.geojson")
             for f in json.loads((out / name).read_text())["features"]}
    assert {"path", "measurement"} <= kinds


def test_compare_writes_summary_and_figures(small_config, tmp_path):
    out = tmp_path / "cmp"
    r = run("compare", "--config", small_config, "--seeds", 2, "--out", out, "--jobs", 1)
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == {"gp", "gpht"}
    for m in summary.values():
        assert {"rmse", "l2_error", "inside_count", "inside_intensity", "seeds"} <= set(m)
        assert m["seeds"] == 2 and m["rmse"] > 0
    pngs = sorted(p.name for p in out.glob("fig*.png"))
    assert len(pngs) == 9 and pngs[0].startswith("fig1") and pngs[-1].startswith("fig9")
    for p in out.glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_compare_is_reproducible_and_figures_off_draws_none(small_config, tmp_path):
    outs = []
    for k, figures in enumerate(("on", "off")):
        r = run("compare", "--config", small_config, "--seeds", 2, "--out", tmp_path / str(k),
                "--jobs", 2, "--figures", figures)
        assert r.returncode == 0, r.stderr
        outs.append(json.loads((tmp_path / str(k) / "summary.json").read_text()))
    assert outs[0] == outs[1]
    assert len(list((tmp_path / "0").glob("*.png"))) == 9
    assert not list((tmp_path / "1").glob("*.png")) and "0 figures" in r.stdout


BASE = '[scenario]\nagents = 2\nn_trn = 5\n[domain]\ngrid = 20\n'


@pytest.mark.parametrize("extra, key", [
    ("[gp]\ncolour = 3\n", "gp.colour"),
    ("[hotspots]\nr_min = -0.1\n", "hotspots.r_min"),
    ("[hotspots]\nthreshold = nan\n", "hotspots.threshold"),
    ("[field]\nkind = 'lava'\n", "field.kind"),
])
def test_bad_scenario_one_line_exit_2(tmp_path, extra, key):
    p = tmp_path / "bad.toml"
    p.write_text(BASE + extra)
    r = run("sim", "--config", p)
    assert r.returncode == 2
    assert r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in r.stderr


def test_zero_agents_exit_2(small_config):
    small_config.write_text(small_config.read_text().replace("agents = 2", "agents = 0"))
    r = run("compare", "--config", small_config, "--seeds", 1)
    assert r.returncode == 2 and "scenario.agents" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_missing_file_and_non_toml_exit_2(tmp_path):
    r = run("sim", "--config", tmp_path / "nope.toml")
    assert r.returncode == 2 and "cannot read" in r.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("[[[")
    r = run("sim", "--config", bad)
    assert r.returncode == 2 and "not valid TOML" in r.stderr
    assert "Traceback" not in r.stderr


def test_unknown_method_in_compare(small_config, tmp_path):
    r = run("compare", "--config", small_config, "--methods", "gp,magic", "--out", tmp_path)
    assert r.returncode != 0 and "magic" in r.stderr and "Traceback" not in r.stderr


def test_repo_scenarios_are_valid():
    from planner.scenario import load

    paths = list(Path("missions").glob("*.toml"))
    assert paths
    for p in paths:
        load(p)
