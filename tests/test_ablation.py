"""Ablations (planner.scenario.METHODS): each adds or removes one part of a method, and
does only that."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from planner.core import routing, safe
from planner.core.agent import AgentConfig, new_agent, step
from planner.core.methods import method_of
from planner.flight.simulate import simulate
from planner.scenario import homes, initial_plans, load, validate

pytestmark = pytest.mark.flight
GPHT = [sys.executable, "-m", "planner.cli"]


def paper_like(seed: int = 1, n_trn: int = 40):
    return validate({"scenario": {"seed": seed, "agents": 2, "n_trn": n_trn},
                     "domain": {"grid": 40}, "sharing": {"mode": "none"},
                     "hotspots": {"kappa": 0.75}})


def test_gp_with_tour_measures_the_same_points_in_a_shorter_order():
    s = paper_like()
    gp, toured = simulate(s, "gp"), simulate(s, "gp+tour")
    plans, starts = initial_plans(s), homes(s)
    for a, b, plan, home in zip(gp.agents, toured.agents, plans, starts, strict=True):
        np.testing.assert_array_equal(a.executed, plan)
        np.testing.assert_array_equal(b.executed, plan[routing.order(home, plan)])
        assert b.extra["distance"] < 0.6 * a.extra["distance"]
    assert toured.team()["relocations"] == 0


def test_gpht_with_tour_relocates_as_gpht_and_flies_less():
    for seed in (1, 2):
        s = paper_like(seed)
        plain, toured = simulate(s, "gpht"), simulate(s, "gpht+tour")
        assert toured.team()["relocations"] > 0 and toured.team()["order_changes"] > 0
        assert toured.team()["distance"] < 0.6 * plain.team()["distance"]
        assert plain.team()["order_changes"] == 0


def test_safe_without_ucb_judges_by_the_mean_alone():
    s = paper_like(n_trn=25)
    rec = simulate(s, "safe-mean", keep_states=True)
    for st in rec.states:
        cfg = st.config
        assert not method_of(cfg.method).upper_bound and cfg.kappa == 0.75
        np.testing.assert_array_equal(st.unsafe, st.mean.reshape(cfg.grid_shape) > 1.0)
    full = simulate(s, "safe", keep_states=True)
    # With the bound the unsafe set holds the mean's, and more where sigma is large.
    for st in full.states:
        assert np.all(st.unsafe >= (st.mean.reshape(st.config.grid_shape) > 1.0))


def test_safe_without_routing_flies_straight_legs():
    s = load("missions/sources_plume.toml").with_overrides(
        scenario={"n_trn": 30, "agents": 2}, domain={"grid": 50})
    routed, straight = simulate(s, "safe"), simulate(s, "safe-noroute")
    assert routed.team()["detours"] > 0 and straight.team()["detours"] == 0
    for a in straight.agents:  # the path is home, then the measurement points alone
        np.testing.assert_array_equal(a.path[1:], a.executed)


def test_safe_seek_moves_points_where_the_gp_knows_least_near_the_nearest_safe_cell():
    s = paper_like(n_trn=30)
    assert method_of("safe-seek").seek and not method_of("safe").seek
    g = lambda p: 3.0 * np.exp(-np.sum((np.asarray(p) - 0.5) ** 2) / 0.02)  # noqa: E731
    plan = np.random.default_rng(0).random((30, 2))
    a = new_agent(AgentConfig.from_scenario(s, 1, "safe-seek"), plan, np.array([0.05, 0.05]))
    differ = 0
    for _ in range(29):
        step(a, a.plan[0], g(a.plan[0]))
        cfg = a.config
        var = a.var.reshape(cfg.grid_shape)
        moved = np.any(a.plan != a.intent, axis=1)
        rc = routing.cell_of(a.plan[moved], cfg.extent, cfg.grid_shape)
        assert not a.unsafe[rc[:, 0], rc[:, 1]].any()
        # Each moved point is on a safe cell at least as uncertain as the nearest one.
        nearest = safe.nearest_safe(a.intent[moved], a.unsafe, cfg.extent).points
        rn = routing.cell_of(nearest, cfg.extent, cfg.grid_shape)
        assert np.all(var[rc[:, 0], rc[:, 1]] >= var[rn[:, 0], rn[:, 1]])
        differ += int(np.any(nearest != a.plan[moved]))
    assert differ > 0
    near = simulate(s, "safe")
    seek = simulate(s, "safe-seek")
    assert seek.team()["relocations"] > 0
    assert [a.executed.tolist() for a in near.agents] != [a.executed.tolist()
                                                          for a in seek.agents]


def test_compare_runs_the_ablations(small_config, tmp_path):
    r = subprocess.run([*GPHT, "compare", "--config", str(small_config), "--seeds", "1",
                        "--jobs", "1", "--methods", "gp,gp+tour,gpht+tour,safe-mean,"
                        "safe-noroute,safe-seek", "--out", str(tmp_path / "cmp"),
                        "--figures", "off"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "gp+tour vs gp" in r.stdout and "safe-noroute vs gp+tour" in r.stdout
    assert "gp vs gp+tour" not in r.stdout
