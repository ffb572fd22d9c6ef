"""`gpht compare --methods gp,gpht,safe` end to end on a tiny scenario, and `gpht sim`."""

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.flight

GPHT = [sys.executable, "-m", "planner.cli"]

TINY = """
[scenario]
name = "{name}"
seed = 1
agents = 2
n_trn = 12
[domain]
grid = 30
[hotspots]
kappa = 0.75
[sharing]
mode = "data"
R_c = 0.3
"""


def run(*args):
    return subprocess.run([*GPHT, *map(str, args)], capture_output=True, text=True,
                          timeout=120)


def test_compare_three_methods_on_two_scenarios(tmp_path):
    paths = []
    for name in ("tiny_a", "tiny_b"):
        p = tmp_path / f"{name}.toml"
        p.write_text(TINY.format(name=name))
        paths.append(p)
    out = tmp_path / "cmp"
    r = run("compare", "--config", paths[0], "--config", paths[1], "--methods",
            "gp,gpht,safe", "--seeds", 2, "--out", out, "--jobs", 1)
    assert r.returncode == 0, r.stderr
    assert "tiny_a: means over 2 seeds" in r.stdout and "tiny_b: means over 2" in r.stdout
    assert "safe vs gpht" in r.stdout and "path_exposure" in r.stdout
    for name in ("tiny_a", "tiny_b"):
        summary = json.loads((out / name / "summary.json").read_text())
        assert set(summary) == {"gp", "gpht", "safe"}
        for m in summary.values():
            assert {"rmse", "inside_count", "path_exposure", "time_above_s",
                    "distance"} <= set(m)
            assert m["seeds"] == 2 and m["distance"] > 0 and m["path_exposure"] >= 0
        # The same points in a shorter order: safe flies less than the paper's order.
        assert summary["safe"]["distance"] < summary["gp"]["distance"]
        assert (out / name / "fig9_paths.png").read_bytes()[:4] == b"\x89PNG"


def test_sim_with_method_safe(tmp_path):
    p = tmp_path / "tiny.toml"
    p.write_text(TINY.format(name="tiny"))
    r = run("sim", "--config", p, "--method", "safe")
    assert r.returncode == 0, r.stderr
    assert "safe, seed 1" in r.stdout and "team" in r.stdout
