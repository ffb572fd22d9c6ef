"""`safe-sense`: the readings a sensor streams on the way (`planner.core.agent.sense`)
judge the unsafe set and never the estimate, and a simulated leg heading into a hot
region turns before it; the planner process refuses the method until it feeds it."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from planner.core.agent import AgentConfig, new_agent, sense
from planner.core.methods import method_of
from planner.flight.simulate import simulate
from planner.scenario import validate
from vehicle_io.ports import free_udp_ports

GPHT = [sys.executable, "-m", "planner.cli"]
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


@pytest.mark.flight
@pytest.mark.parametrize("command", ["run", "plan"])
def test_the_planner_process_refuses_a_method_that_senses(tmp_path, command):
    cfg = tmp_path / "sense.toml"
    cfg.write_text('[scenario]\nagents = 1\nn_trn = 5\nmethod = "safe-sense"\n')
    args = ["--out", str(tmp_path / "out")]
    if command == "plan":
        args += ["--agent", "1", "--connect", f"udpout:127.0.0.1:{free_udp_ports(1)[0]}"]
    r = subprocess.run([*GPHT, command, "--config", str(cfg), *args], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().count("\n") == 0 and "reads the sensor on the way" in r.stderr
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
