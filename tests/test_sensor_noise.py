"""A noisy sensor (`vehicle.sensor_noise`): the simulator's and the stub's readings carry
Gaussian noise of that sd, and every figure is scored against the true field."""

from __future__ import annotations

import sqlite3
import subprocess
import sys

import numpy as np
import pytest

from planner.core import metrics
from planner.flight.simulate import simulate
from planner.scenario import field_of, load, validate

pytestmark = pytest.mark.flight
GPHT = [sys.executable, "-m", "planner.cli"]

RAW = {"scenario": {"agents": 2, "n_trn": 40, "seed": 3, "method": "gp"},
       "domain": {"grid": 25}, "sharing": {"mode": "none"}}


def noisy(sd: float):
    return validate({**RAW, "vehicle": {"sensor_noise": sd}})


def readings_and_truth(rec):
    got = np.concatenate([[m.value for m in a.own] for a in rec.states])
    true = np.concatenate([a.values for a in rec.agents])
    return got, true


def test_sim_readings_have_the_set_noise_and_scores_use_the_truth():
    s = noisy(0.3)
    rec = simulate(s, keep_states=True)
    got, true = readings_and_truth(rec)
    g = field_of(s)
    executed = np.concatenate([a.executed for a in rec.agents])
    np.testing.assert_allclose(true, g(executed))  # the record keeps the true values
    assert np.std(got - true) == pytest.approx(0.3, rel=0.25)
    assert abs(np.mean(got - true)) < 0.15
    for a, st in zip(rec.agents, rec.states, strict=True):
        assert a.rmse[-1] == pytest.approx(metrics.rmse(rec.truth, st.mean))
    # Seeded: the same run gives the same readings; without noise they are the truth.
    np.testing.assert_array_equal(got, readings_and_truth(simulate(s, keep_states=True))[0])
    got0, true0 = readings_and_truth(simulate(noisy(0.0), keep_states=True))
    np.testing.assert_array_equal(got0, true0)


def test_sim_methods_see_the_same_noise():
    # Paired comparisons: the k-th reading of each method carries the same noise draw,
    # wherever each method took it.
    s = noisy(0.2)
    a, b = simulate(s, "gp", keep_states=True), simulate(s, "gpht", keep_states=True)
    na = [m.value - v for m, v in zip(a.states[0].own, a.agents[0].values, strict=True)]
    nb = [m.value - v for m, v in zip(b.states[0].own, b.agents[0].values, strict=True)]
    assert na[0] == pytest.approx(nb[0]) and na[:1] != [0.0]
    np.testing.assert_allclose(na, nb)


def test_negative_noise_is_one_line_exit_2(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[scenario]\nagents = 1\nn_trn = 3\n[vehicle]\nsensor_noise = -0.1\n")
    for cmd in ("sim", "run"):
        r = subprocess.run([*GPHT, cmd, "--config", str(p), "--out", str(tmp_path / cmd)],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and "Traceback" not in r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "vehicle.sensor_noise" in lines[0]


@pytest.mark.timeout(120)
def test_stub_readings_have_the_set_noise(tmp_path):
    p = tmp_path / "noisy.toml"
    p.write_text("[scenario]\nagents = 1\nn_trn = 12\nseed = 1\n[domain]\ngrid = 20\n"
                 "[sharing]\nmode = 'none'\n[vehicle]\nsensor_noise = 0.25\n")
    out = tmp_path / "run"
    r = subprocess.run([*GPHT, "run", "--config", str(p), "--speedup", "100", "--out",
                        str(out), "--rerun", "off", "--figures", "off"], capture_output=True,
                       text=True, timeout=100)
    assert r.returncode == 0, r.stdout + r.stderr
    g = field_of(load(p))
    rows = sqlite3.connect(out / "agent-1.sqlite").execute(
        "SELECT x, y, value FROM measurements").fetchall()
    assert len(rows) == 12
    err = np.array([v - float(g(np.array([x, y]))) for x, y, v in rows])
    assert 0.12 < np.std(err) < 0.45 and abs(np.mean(err)) < 0.25
