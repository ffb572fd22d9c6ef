"""Learned hyperparameters (`[gp] learn = "ml2"`, planner.core.learn): the likelihood and its
gradient against scikit-learn and finite differences, the fit against known values, the
rebuilt factor against a fresh GP, and the refits stored, restored, logged to Rerun,
replayed and flown; bad bounds and refit_every are one line and exit 2."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys

import numpy as np
import pytest

from planner.core.agent import AgentConfig, new_agent, step
from planner.core.gp import IncrementalGP, se_kernel
from planner.core.learn import fit, neg_log_marginal_likelihood
from planner.flight.restore import rebuild
from planner.flight.simulate import simulate
from planner.flight.store import Store
from planner.recording import replay
from planner.recording.rerun_log import RerunTarget
from planner.scenario import field_of, grid_points, homes, initial_plans, validate

pytestmark = pytest.mark.flight
# scikit-learn's GP (about 1 s of imports) is imported in the tests that use it: every
# xdist worker collects this file.
GPHT = [sys.executable, "-m", "planner.cli"]
BOUNDS = ((0.01, 100.0), (0.01, 1.0), (1e-6, 10.0))


def gp_sample(n: int, alpha: float, beta: float, noise: float, seed: int):
    rng = np.random.default_rng(seed)
    X = rng.random((n, 2))
    K = se_kernel(X, X, alpha, beta) + 1e-10 * np.eye(n)
    f = np.linalg.cholesky(K) @ rng.standard_normal(n)
    return X, f + np.sqrt(noise) * rng.standard_normal(n)


def sq_dist(X):
    return np.sum((X[:, None] - X[None]) ** 2, axis=-1)


def test_likelihood_and_gradient_match_sklearn_and_finite_differences():
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    X, y = gp_sample(60, 1.3, 0.2, 0.02, seed=1)
    theta = np.log([1.3, 0.2, 0.02])
    f, grad = neg_log_marginal_likelihood(theta, sq_dist(X), y)
    kernel = ConstantKernel(1.3**2) * RBF(0.2) + WhiteKernel(0.02)
    sk = GaussianProcessRegressor(kernel, alpha=0.0, optimizer=None).fit(X, y)
    assert f == pytest.approx(-sk.log_marginal_likelihood_value_, rel=1e-9)
    h = 1e-6
    numeric = [(neg_log_marginal_likelihood(theta + e, sq_dist(X), y)[0]
                - neg_log_marginal_likelihood(theta - e, sq_dist(X), y)[0]) / (2 * h)
               for e in np.eye(3) * h]
    np.testing.assert_allclose(grad, numeric, rtol=1e-5)


@pytest.mark.parametrize("alpha, beta, noise", [(1.5, 0.3, 0.01), (0.7, 0.08, 0.01)])
def test_fit_finds_the_values_the_data_came_from(alpha, beta, noise):
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    X, y = gp_sample(150, alpha, beta, noise, seed=2)
    a, b, v = fit(X, y, (1.0, 0.1, 1e-6), BOUNDS, restarts=3,
                  rng=np.random.default_rng(0))
    assert b == pytest.approx(beta, rel=0.25) and a == pytest.approx(alpha, rel=0.5)
    assert v == pytest.approx(noise, rel=0.6)
    # At least as likely as scikit-learn's own optimum within the same bounds.
    kernel = (ConstantKernel(1.0, (1e-4, 1e4)) * RBF(0.1, (0.01, 1.0))
              + WhiteKernel(1e-6, (1e-6, 10.0)))
    sk = GaussianProcessRegressor(kernel, alpha=0.0, n_restarts_optimizer=3,
                                  random_state=0).fit(X, y)
    ours = -neg_log_marginal_likelihood(np.log([a, b, v]), sq_dist(X), y)[0]
    assert ours >= sk.log_marginal_likelihood_value_ - 1e-3
    # Bounds hold.
    a, b, v = fit(X, y, (1.0, 0.1, 1e-6), ((0.5, 2.0), (0.1, 0.2), (1e-6, 1e-3)), 2,
                  np.random.default_rng(0))
    assert 0.5 <= a <= 2.0 and 0.1 <= b <= 0.2 and 1e-6 <= v <= 1e-3


@pytest.mark.parametrize("grid, prior", [(True, False), (False, False), (True, True)])
def test_refit_is_a_fresh_gp_with_the_new_values(grid, prior):
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel

    T = grid_points((0, 1), (0, 1), 15) if grid else np.random.default_rng(3).random((90, 2))
    X, y = gp_sample(40, 1.0, 0.2, 1e-4, seed=4)
    m = (lambda p: 0.3 + 0.5 * p[:, 0]) if prior else None
    gp = IncrementalGP(T, 1.0, 0.1, 1e-6)
    gp.refit(0.9, 0.2, 1e-5)  # with nothing yet: only the prior values change
    assert gp.n == 0 and np.all(gp.var == 0.81)
    gp.set_prior_mean(m)
    gp.add_many(X[:30], y[:30])
    gp.refit(1.4, 0.25, 1e-3)
    gp.add_many(X[30:], y[30:])  # incremental again after the refit
    fresh = IncrementalGP(T, 1.4, 0.25, 1e-3)
    fresh.set_prior_mean(m)
    fresh.add_many(X, y)
    if prior:
        y = y - m(X)
    np.testing.assert_allclose(gp.mean, fresh.mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(gp.var, fresh.var, rtol=0, atol=1e-9)
    kernel = ConstantKernel(1.4**2) * RBF(0.25)
    sk = GaussianProcessRegressor(kernel, alpha=1e-3, optimizer=None).fit(X, y)
    mean, sd = sk.predict(T, return_std=True)
    np.testing.assert_allclose(gp.mean, mean + (m(T) if prior else 0.0), atol=1e-8)
    np.testing.assert_allclose(gp.var, sd**2, atol=1e-8)


def learning(sensor_noise: float = 0.05, **gp):
    return validate({
        "scenario": {"name": "learn", "seed": 5, "agents": 2, "n_trn": 16, "method": "gpht"},
        "domain": {"grid": 20}, "sharing": {"mode": "data", "R_c": 0.6},
        "vehicle": {"sensor_noise": sensor_noise},
        "gp": {"learn": "ml2", "refit_every": 6, **gp}})


def test_agents_refit_every_refit_every_measurements_on_what_they_know():
    rec = simulate(learning(), keep_states=True)
    for a, st in zip(rec.agents, rec.states, strict=True):
        ns = [r.n for r in st.hypers]
        assert ns and all(n2 - n1 >= 6 for n1, n2 in zip(ns, ns[1:], strict=False))
        assert ns[-1] > 16  # fitted on peers' measurements too (data sharing)
        last = st.hypers[-1]
        assert (st.gp.alpha, st.gp.beta, st.gp.noise) == (last.alpha, last.beta, last.noise)
        assert (last.alpha, last.beta) != (1.0, 0.1)
        assert a.extra["refits"] == len(st.hypers) and a.extra["beta"] == last.beta
    fixed = simulate(learning(learn="none"), keep_states=True)
    assert all(not st.hypers for st in fixed.states)
    assert "beta" not in fixed.agents[0].extra


def test_refits_are_stored_and_a_restarted_agent_gets_the_same_ones(tmp_path):
    """The planner's order (planner.flight.fly.take_step): the reading is stored, the step
    taken, then its refits stored; a rebuild from the file must agree exactly."""
    s = learning()
    s = s.with_overrides(scenario={"agents": 1}, sharing={"mode": "none"})
    cfg = AgentConfig.from_scenario(s, 1)
    plan, home = initial_plans(s)[0], homes(s)[0]
    g = field_of(s)
    state = new_agent(cfg, plan, home)
    store = Store(tmp_path / "agent-1.sqlite")
    rng = np.random.default_rng(0)
    while len(state.plan):
        p = state.plan[0]
        value = float(g(p)) + 0.05 * rng.standard_normal()
        before = len(state.hypers)
        from planner.core.sharing import Measurement

        store.add_measurement(Measurement(1, state.step, float(p[0]), float(p[1]), value),
                              state.step)
        step(state, p, value)
        for refit in state.hypers[before:]:
            store.add_hyper(refit)
    assert len(state.hypers) == 2 and [k for k, _ in store.hypers()] == [6, 12]
    again = rebuild(cfg, store, plan, home)
    assert again.hypers == state.hypers
    np.testing.assert_array_equal(again.mean, state.mean)
    np.testing.assert_array_equal(again.var, state.var)
    store.close()


def test_refits_are_logged_to_rerun_and_replayed(tmp_path):
    # Noise-free: replay scores inside counts from the logged readings.
    rec = simulate(learning(sensor_noise=0.0),
                   rerun=RerunTarget(tmp_path, "learn-run", strict=True), keep_states=True)
    run = replay.load([tmp_path])
    hyper = {i: [tuple(row["hyper"]) for _, row in sorted(a.rows.items())]
             for i, a in run.agents.items()}
    for st in rec.states:
        seen = sorted(set(hyper[st.config.agent]) - {(1.0, 0.1, 1e-6)})
        assert seen == sorted((r.alpha, r.beta, r.noise) for r in st.hypers)
    r = replay.replay(run)
    assert r.mismatches == [] and r.record.team() == rec.team()
    for live, again in zip(rec.agents, r.record.agents, strict=True):
        np.testing.assert_array_equal(again.mean, live.mean)


@pytest.mark.parametrize("gp, key", [
    ("alpha_bounds = [2.0, 3.0]", "gp.alpha_bounds"),
    ("beta_bounds = [0.2, 0.5]", "gp.beta_bounds"),
    ("noise_bounds = [1e-3, 1.0]", "gp.noise_bounds"),
    ("refit_every = 0", "gp.refit_every"),
    ("learn = 'ml3'", "gp.learn"),
])
def test_bad_learning_input_is_one_line_exit_2(tmp_path, gp, key):
    p = tmp_path / "bad.toml"
    p.write_text(f"[scenario]\nagents = 1\nn_trn = 3\n[gp]\nlearn = 'ml2'\n{gp}\n"
                 .replace("learn = 'ml2'\nlearn", "learn"))
    r = subprocess.run([*GPHT, "sim", "--config", str(p)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and r.stdout == "" and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0]


@pytest.mark.timeout(120)
def test_a_flight_stores_its_refits(tmp_path):
    p = tmp_path / "fly.toml"
    p.write_text("[scenario]\nagents = 1\nn_trn = 8\nseed = 2\n[domain]\ngrid = 20\n"
                 "[sharing]\nmode = 'none'\n[gp]\nlearn = 'ml2'\nrefit_every = 3\n")
    out = tmp_path / "run"
    r = subprocess.run([*GPHT, "run", "--config", str(p), "--speedup", "100", "--out",
                        str(out), "--rerun", "off", "--figures", "off"], capture_output=True,
                       text=True, timeout=100)
    assert r.returncode == 0, r.stdout + r.stderr
    db = sqlite3.connect(out / "agent-1.sqlite")
    rows = db.execute("SELECT after_measurements, n, alpha, beta FROM hypers").fetchall()
    assert [(k, n) for k, n, _, _ in rows] == [(3, 3), (6, 6)]
    assert all((a, b) != (1.0, 0.1) for _, _, a, b in rows)
    assert [t for k, t in db.execute("SELECT kind, text FROM events") if k == "refit"]
    assert json.loads((out / "summary.json").read_text())["team"]["measurements"] == 8
