"""A restarted planner's agent (`restore.rebuild` from the SQLite store) is the agent that
stopped: its estimate, its plan, and also its counters and the `safe` method's
bookkeeping (deferred points, intended points), which the measurements alone do not give."""

from __future__ import annotations

import numpy as np
import pytest

from planner.core.agent import AgentConfig, new_agent, sense, snapshot, step
from planner.core.sharing import Measurement
from planner.flight.fly import Planner, PlanOptions
from planner.flight.restore import rebuild
from planner.flight.store import Store
from planner.scenario import field_of, homes, initial_plans, validate

pytestmark = pytest.mark.unit

SCENARIO = {
    "scenario": {"name": "restore", "seed": 3, "agents": 1, "n_trn": 40, "method": "safe"},
    "domain": {"grid": 40},
    "field": {"kind": "sources", "background": 0.1,
              "sources": [{"x": 0.5, "y": 0.5, "strength": 2.0, "width": 0.15},
                          {"x": 0.2, "y": 0.8, "strength": 1.6, "width": 0.08}]},
}


def fresh(s, tmp_path):
    """(config, truth, initial plan, home, new agent, store holding its initial plan)."""
    cfg = AgentConfig.from_scenario(s, 1)
    plan0, home0 = initial_plans(s)[0], homes(s)[0]
    state = new_agent(cfg, plan0, home0)
    store = Store(tmp_path / "agent-1.sqlite")
    store.add_plan(0, "initial", state.plan)
    return cfg, field_of(s), plan0, home0, state, store


def test_rebuild_restores_counters_and_method_bookkeeping(tmp_path):
    cfg, truth, plan0, home0, state, store = fresh(validate(SCENARIO), tmp_path)
    # What the planner process stores per step (planner.flight.fly.Planner.take_step).
    for _ in range(25):
        point = state.plan[0]
        value = float(truth(point[None, :])[0])
        result = step(state, point, value)
        store.add_measurement(result.measurement, result.step)
        if result.plan_changed:
            store.add_plan(state.step, "relocated", state.plan)
        store.set_snapshot(snapshot(state))
    assert state.relocations + state.deferred + state.order_changes > 1  # something to keep
    back = rebuild(cfg, store, plan0, home0)
    store.close()
    assert back.step == state.step
    np.testing.assert_array_equal(back.mean, state.mean)
    np.testing.assert_array_equal(back.plan, state.plan)
    np.testing.assert_array_equal(back.intent, state.intent)
    for key in ("relocations", "relocation_failures", "peers_met", "order_changes",
                "detours", "deferred", "deferred_once", "seen_messages"):
        assert getattr(back, key) == getattr(state, key), key


@pytest.mark.parametrize("learn", ["none", "ml2"])
def test_rebuild_replays_the_sentinels_of_a_method_that_senses(tmp_path, learn):
    """`safe-probe` learns from the readings streamed on the way too: its safety model and
    its estimate hold the sentinels, and its probes say which regions it measured. A
    restarted planner gets them back from the store's `sentinels`, in their place among
    the measurements (before a later refit, with `ml2`)."""
    s = validate({**SCENARIO, "scenario": {**SCENARIO["scenario"], "method": "safe-probe"},
                  "gp": {"learn": learn, "refit_every": 8}})
    cfg, truth, plan0, home0, state, store = fresh(s, tmp_path)
    # What the planner process stores (planner.flight.sensing and .stepping): each leg
    # read every 0.02 on the way, each sentinel taken stored, then the step.
    for _ in range(25):
        a = state.position
        for u in np.linspace(0, 1, 40)[1:-1]:
            p = a + u * (state.plan[0] - a)
            taken = len(state.sentinels)
            changed = sense(state, p, float(truth(p[None, :])[0]))
            if len(state.sentinels) > taken:
                store.add_sentinel(state.step, *map(float, p), state.sentinels[-1][2])
            if changed:
                store.add_plan(state.step, "sentinel", state.plan)
                store.set_snapshot(snapshot(state))
                break
        point = state.plan[0]
        result = step(state, point, float(truth(point[None, :])[0]))
        store.add_measurement(result.measurement, result.step)
        store.add_plan(state.step, "step", state.plan)
        for refit in state.hypers[len(store.hypers()):]:
            store.add_hyper(refit)
        store.set_snapshot(snapshot(state))
    assert len(state.sentinels) > 3 and state.probes  # something to replay
    assert learn == "none" or state.hypers
    back = rebuild(cfg, store, plan0, home0)
    store.close()
    assert back.sentinels == state.sentinels
    assert back.probes == state.probes and back.probing == state.probing
    np.testing.assert_allclose(back.safety.mean, state.safety.mean, atol=1e-9)
    np.testing.assert_allclose(back.mean, state.mean, atol=1e-9)
    np.testing.assert_array_equal(back.plan, state.plan)


def test_a_restarted_planner_process_gets_its_snapshot_back(tmp_path):
    """The planner process's own restart (`planner.flight.fly.Planner` on the store a
    killed one left): the counters and `safe`'s bookkeeping come back, not only the
    measurements. (The process once wrote its agent number over the snapshot as it
    started, so a restarted planner lost them, and `safe-probe` then crashed on a plan
    and intended points of different lengths.)"""
    s = validate({**SCENARIO, "world": {"homes": [[0.95, 0.95]]}})
    truth = field_of(s)
    options = PlanOptions(agent=1, connect="udpout:127.0.0.1:9", out=tmp_path)
    first = Planner(s, options)
    first.peer_link = None  # no team: `take_step` sends nothing
    # What `Stepping.measure` does with each reading: store it, then step.
    for _ in range(25):
        point = first.state.plan[0]
        m = Measurement(1, first.state.step, *map(float, point), float(truth(point[None])[0]))
        first.store.add_measurement(m, first.state.step)
        first.take_step(m, 0.0, 0.0)
    st = first.state
    assert st.relocations + st.deferred + st.order_changes > 1  # something to keep
    first.store.close()
    back = Planner(s, options).state
    assert back.step == st.step
    np.testing.assert_array_equal(back.plan, st.plan)
    np.testing.assert_array_equal(back.intent, st.intent)
    for key in ("relocations", "relocation_failures", "order_changes", "detours",
                "deferred", "deferred_once"):
        assert getattr(back, key) == getattr(st, key), key
