"""Every field kind end to end, as a user runs it: `gpht sim`, `gpht compare` and a short
`gpht run` against the real stub. Small on purpose: one or two agents, a few steps."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planner.scenario import field_of, load

pytestmark = pytest.mark.flight
GPHT = [sys.executable, "-m", "planner.cli"]

HEAD = """
[scenario]
name = "{kind}"
seed = 2
agents = {agents}
n_trn = {n_trn}
[domain]
grid = 25
[sharing]
mode = "none"
"""

FIELDS = {
    "paper": '[field]\nkind = "paper"\n',
    "sources": ('[field]\nkind = "sources"\nbackground = 0.3\nsources = [\n'
                '  { x = 0.3, y = 0.6, strength = 2.0, width = 0.15 },\n'
                '  { x = 0.7, y = 0.3, strength = 1.5, width = 0.1 },\n]\n'),
    "grid": '[field]\nkind = "grid"\npath = "field.npy"\n',
    "family": '[field]\nkind = "family"\nfamily = "ridges"\nindex = 1\n',
}


def write_scenario(folder: Path, kind: str, agents: int, n_trn: int) -> Path:
    if kind == "grid":
        # A smooth field well above zero, so that measurements must lower the error of
        # the zero prior; rows are y, as the grid kind reads them.
        ys, xs = np.mgrid[0:1:40j, 0:1:30j]
        np.save(folder / "field.npy", 1.2 + np.sin(3 * xs) * np.cos(2 * ys))
    p = folder / f"{kind}.toml"
    p.write_text(HEAD.format(kind=kind, agents=agents, n_trn=n_trn) + FIELDS[kind])
    return p


def gpht(*args, timeout=120):
    return subprocess.run([*GPHT, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def truth_rms(config: Path) -> float:
    s = load(config)
    return float(np.sqrt(np.mean(field_of(s)(s.test_points()) ** 2)))


@pytest.mark.parametrize("kind", sorted(FIELDS))
def test_sim_and_compare_on_every_field_kind(tmp_path, kind):
    config = write_scenario(tmp_path, kind, agents=2, n_trn=8)
    r = gpht("sim", "--config", config, "--out", tmp_path / "sim")
    assert r.returncode == 0, r.stderr
    team = json.loads((tmp_path / "sim" / "summary.json").read_text())
    assert team["measurements"] == 16
    # The estimate learnt from the field's readings beats the zero prior.
    assert 0 < team["rmse"] < truth_rms(config)

    r = gpht("compare", "--config", config, "--seeds", 1, "--jobs", 1, "--methods",
             "gp,gpht,safe", "--out", tmp_path / "cmp")
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "cmp" / "summary.json").read_text())
    assert set(summary) == {"gp", "gpht", "safe"}
    for m in summary.values():
        assert 0 < m["rmse"] < truth_rms(config) and m["distance"] > 0


@pytest.mark.timeout(120)
@pytest.mark.parametrize("kind", sorted(FIELDS))
def test_run_reads_every_field_kind(tmp_path, kind):
    config = write_scenario(tmp_path, kind, agents=1, n_trn=4)
    out = tmp_path / "run"
    r = gpht("run", "--config", config, "--speedup", 100, "--out", out, timeout=100)
    assert r.returncode == 0, r.stdout + r.stderr
    assert json.loads((out / "summary.json").read_text())["team"]["measurements"] == 4
    # The stub's sensor read the scenario's field where the vehicle was.
    s = load(config)
    g = field_of(s)
    rows = sqlite3.connect(out / "agent-1.sqlite").execute(
        "SELECT x, y, value FROM measurements").fetchall()
    assert len(rows) == 4
    span = float(np.ptp(g(s.test_points())))
    for x, y, value in rows:
        assert value == pytest.approx(float(g(np.array([x, y]))), abs=0.01 * span)
