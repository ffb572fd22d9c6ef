"""`safe-sense`: the readings a sensor streams on the way (`planner.core.agent.sense`)
judge the unsafe set and never the estimate, and a simulated leg heading into a hot
region turns before it; the planner process refuses the method until it feeds it.

`safe-probe`: `safe-sense` that measures each region its sentinels find once, `r_min`
past the first sentinel along the vehicle's heading (`planner.core.agent._probe`), in
place of the plan's nearest point; the other sentinels of that region turn the vehicle
away as `safe-sense`'s do."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planner.core import nofly
from planner.core.agent import AgentConfig, new_agent, sense, step
from planner.core.methods import method_of
from planner.flight.simulate import simulate
from planner.scenario import validate

SOURCE = {"kind": "sources", "sources": [{"x": 0.5, "y": 0.5, "strength": 3.0,
                                          "width": 0.08}]}


def one_source(n_trn: int = 30, seed: int = 2):
    return validate({"scenario": {"seed": seed, "agents": 1, "n_trn": n_trn},
                     "domain": {"grid": 50}, "sharing": {"mode": "none"}, "field": SOURCE})


def agent(method: str, plan: np.ndarray):
    s = one_source()
    return new_agent(AgentConfig.from_scenario(s, 1, method), plan, np.array([0.1, 0.5]))


@pytest.mark.unit
def test_a_reading_above_the_sentinel_moves_the_plan_and_leaves_the_estimate_alone():
    a = agent("safe-sense", np.array([[0.5, 0.5], [0.9, 0.9]]))
    assert method_of("safe-sense").senses and a.safety is not None
    assert a.config.sentinel == 0.8
    mean = a.mean.copy()
    # Below sentinel x threshold: nothing happens.
    assert not sense(a, np.array([0.40, 0.5]), 0.79)
    assert a.safety.n == 0 and a.sentinels == [] and np.array_equal(a.plan[0], [0.5, 0.5])
    # Above: the safety model has it, the estimate does not, and the point ahead (the
    # source's centre, safe while nothing was known) is moved off the unsafe set.
    assert sense(a, np.array([0.44, 0.5]), 0.9)
    assert (a.safety.n, a.gp.n) == (1, 0) and a.sentinels == [(0.44, 0.5, 0.9)]
    np.testing.assert_array_equal(a.mean, mean)
    np.testing.assert_array_equal(a.position, [0.44, 0.5])
    assert not np.array_equal(a.plan[0], [0.5, 0.5]) and a.relocations >= 1
    # Bad readings are ignored, as a step ignores them.
    assert not sense(a, np.array([0.45, 0.5]), float("nan"))
    assert a.safety.n == 1


@pytest.mark.unit
def test_a_method_that_does_not_sense_ignores_streamed_readings():
    a = agent("safe-seek", np.array([[0.5, 0.5], [0.9, 0.9]]))
    assert a.safety is None and not method_of("safe-seek").senses
    assert not sense(a, np.array([0.44, 0.5]), 2.9)
    np.testing.assert_array_equal(a.plan[0], [0.5, 0.5])


@pytest.mark.unit
def test_the_simulated_vehicle_turns_before_the_hot_region_it_would_have_entered():
    s = one_source()
    seek = simulate(s, "safe-seek")
    sensed = simulate(s, "safe-sense", keep_states=True)
    st = sensed.states[0]
    thr = st.config.threshold
    assert st.sentinels and all(v > st.config.sentinel * thr for _, _, v in st.sentinels)
    # The estimate is the measurements' alone; the safety model has the sentinels too.
    assert st.gp.n == len(st.known) == s.scenario.n_trn
    assert st.safety.n == st.gp.n + len(st.sentinels)
    # The flown path turns where the sentinels were read: each is one of its vertices.
    vertices = {tuple(p) for p in sensed.agents[0].path.tolist()}
    assert any((x, y) in vertices for x, y, _ in st.sentinels)
    a, b = seek.team(), sensed.team()
    assert a["inside_count"] > 0
    assert b["inside_count"] < a["inside_count"]
    assert b["path_exposure"] < a["path_exposure"]


@pytest.mark.unit
def test_the_first_sentinel_of_a_region_sends_the_vehicle_on_to_measure_it_once():
    # In the short order from home (0.1, 0.5): (0.9, 0.5) first, due east.
    plan = np.array([[0.9, 0.5], [0.95, 0.55]])
    a = agent("safe-probe", plan)
    assert method_of("safe-probe").senses and method_of("safe-probe").probes
    assert not method_of("safe-sense").probes
    start = a.plan.copy()
    np.testing.assert_array_equal(start[0], [0.9, 0.5])
    assert sense(a, np.array([0.40, 0.5]), 0.9)
    cfg = a.config
    # r_min past the sentinel, towards where the vehicle was heading (plan[0], east).
    np.testing.assert_allclose(a.plan[0], [0.40 + cfg.r_min, 0.5])
    assert a.probing and a.probes == [(0.40 + cfg.r_min, 0.5)]
    # It took the place of the planned point nearest to it: as many points as before.
    assert len(a.plan) == len(start)
    nearest = start[np.argmin(np.hypot(*(start - a.plan[0]).T))]
    assert not any(np.array_equal(p, nearest) for p in a.plan[1:])
    assert len(a.route) == 0
    # On the way in, sentinels join the safety model and change nothing.
    probe = a.plan.copy()
    assert not sense(a, np.array([0.42, 0.5]), 1.5)
    # (the estimate takes them too, as readings noisier than a measurement)
    assert a.safety.n == 2 and a.gp.n == 2
    np.testing.assert_array_equal(a.plan, probe)
    # The probe is measured like any point; then the next sentinel of the same region
    # (within r_max of the probe) turns the vehicle away instead.
    step(a, a.plan[0], 2.4)
    assert not a.probing and len(a.known) == 1 and a.gp.n == 3
    sense(a, np.array([0.40, 0.42]), 0.9)
    assert len(a.probes) == 1 and not a.probing


@pytest.mark.unit
def test_no_probe_where_a_measurement_is_known_to_be_hot():
    a = agent("safe-probe", np.array([[0.9, 0.5], [0.9, 0.9]]))
    step(a, np.array([0.5, 0.5]), 3.0)  # the region's centre, measured
    sense(a, np.array([0.40, 0.5]), 0.9)
    assert a.probes == [] and not a.probing


@pytest.mark.unit
def test_no_probe_across_a_survey_areas_no_fly_cells():
    s = one_source()
    g = np.linspace(0.0, 1.0, 50)
    X, _ = np.meshgrid(g, g)
    outside = (X > 0.42) & (X < 0.47)  # a strip between the sentinel and its probe
    cfg = dataclasses.replace(AgentConfig.from_scenario(s, 1, "safe-probe"),
                              forbidden=nofly.forbidden_cells(outside), scored=~outside.ravel())
    a = new_agent(cfg, np.array([[0.9, 0.5], [0.95, 0.55]]), np.array([0.1, 0.5]))
    sense(a, np.array([0.40, 0.5]), 0.9)
    assert a.probes == [] and not a.probing


@pytest.mark.unit
def test_probing_measures_inside_a_little_and_maps_the_region_better_than_turning_away():
    s = one_source()
    sensed = simulate(s, "safe-sense")
    probed = simulate(s, "safe-probe", keep_states=True)
    st = probed.states[0]
    assert st.probes and len(st.known) == s.scenario.n_trn
    assert st.gp.n == s.scenario.n_trn + len(st.sentinels)
    a, b = sensed.team(), probed.team()
    # Each probe is at most one more measurement inside; the one measurement that tells
    # the estimate how hot the region is.
    assert b["inside_count"] <= a["inside_count"] + len(st.probes)
    assert b["rmse"] < 0.9 * a["rmse"]
    assert b["path_exposure"] < 0.1 * simulate(s, "gp").team()["path_exposure"]
