"""The agent step and the three sharing modes."""

import numpy as np
import pytest

from planner.core.agent import AgentConfig, new_agent, step
from planner.core.metrics import inside, l2_error, rmse, rmse_hot
from planner.core.sharing import Measurement, PeerMessage, in_range
from planner.scenario import validate

pytestmark = pytest.mark.unit


def scenario(mode="data", R_c=0.3, method="gpht"):
    return validate({
        "scenario": {"agents": 2, "n_trn": 10, "method": method, "seed": 4},
        "domain": {"grid": 25},
        "sharing": {"mode": mode, "R_c": R_c},
    })


def agent(s, i, plan=None, home=(0.5, 0.5)):
    plan = np.random.default_rng(i).random((10, 2)) if plan is None else plan
    return new_agent(AgentConfig.from_scenario(s, i), plan, np.array(home))


def test_step_consumes_the_head_of_the_plan_and_conditions_the_gp():
    s = scenario()
    a = agent(s, 1)
    head, rest = a.plan[0].copy(), a.plan[1:].copy()
    r = step(a, head, 0.7)
    assert a.gp.n == 1 and a.step == 1 and len(a.plan) == 9
    assert r.measurement == Measurement(1, 0, head[0], head[1], 0.7)
    assert a.executed == [(head[0], head[1])]
    if not r.plan_changed:
        np.testing.assert_array_equal(a.plan, rest)


def test_step_is_deterministic():
    s = scenario()
    runs = []
    for _ in range(2):
        a = agent(s, 1)
        for k in range(8):
            step(a, a.plan[0], 1.8 if k % 2 else -0.3)
        runs.append((a.plan.copy(), a.mean.copy()))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


def test_gpht_moves_points_out_of_a_learned_hot_spot_and_gp_does_not():
    s_ht, s_gp = scenario(method="gpht"), scenario(method="gp")
    # Readings of 2.0 around (0.5, 0.5) make a hot spot; the rest of the plan sits in it.
    hot = [np.array([0.5 + dx, 0.5 + dy]) for dx in (-0.03, 0, 0.03) for dy in (-0.03, 0.03)]
    plan = np.array(hot + [[0.5, 0.5]] * 4)
    for s in (s_ht, s_gp):
        a = agent(s, 1, plan=plan)
        for p in hot:
            step(a, p, 2.0)
        if s is s_ht:
            assert len(a.circles) > 0 and a.relocations > 0
            assert not np.any(np.all(a.plan == [0.5, 0.5], axis=1))
        else:
            assert a.relocations == 0
            np.testing.assert_array_equal(a.plan, [[0.5, 0.5]] * 4)


def test_data_sharing_conditions_on_the_union_once():
    s = scenario("data")
    a, b = agent(s, 1), agent(s, 2)
    rb = step(b, np.array([0.55, 0.5]), 1.0)
    step(a, np.array([0.5, 0.5]), 0.2, [rb.outbox, rb.outbox])  # a duplicate, too
    assert a.gp.n == 2
    assert (2, 0) in a.known
    # The same measurement arriving again in a later message is not applied again.
    rb2 = step(b, np.array([0.56, 0.5]), 1.1)
    step(a, np.array([0.51, 0.5]), 0.3, [rb2.outbox])
    assert a.gp.n == 4  # own two + b's two, each once


def test_range_gate_is_applied_by_the_receiver():
    s = scenario("data", R_c=0.1)
    a, b = agent(s, 1), agent(s, 2)
    far = step(b, np.array([0.95, 0.95]), 1.0)
    r = step(a, np.array([0.1, 0.1]), 0.0, [far.outbox])
    assert r.peers == () and a.gp.n == 1
    assert in_range((0, 0), (0.1, 0), 0.1) and not in_range((0, 0), (0.1001, 0), 0.1)


def test_average_sharing_keeps_the_neighbours_estimate_as_prior():
    s = scenario("average")
    a, b = agent(s, 1), agent(s, 2)
    for p, v in [((0.2, 0.2), 1.5), ((0.25, 0.2), 1.5)]:
        rb = step(b, np.array(p), v)
    before = a.gp.predict(np.array([[0.22, 0.2]]))[0][0]
    step(a, np.array([0.3, 0.25]), 0.0, [rb.outbox])
    # a never measured near (0.22, 0.2) but now predicts about half of b's reading there.
    after = a.gp.predict(np.array([[0.22, 0.2]]))[0][0]
    assert before == 0.0 and 0.4 < after < 1.0
    # ...and it survives a's next own update far away.
    step(a, np.array([0.8, 0.8]), 0.0)
    assert abs(a.gp.predict(np.array([[0.22, 0.2]]))[0][0] - after) < 1e-3


def test_none_sharing_ignores_peers():
    s = scenario("none")
    a, b = agent(s, 1), agent(s, 2)
    rb = step(b, np.array([0.5, 0.5]), 1.0)
    assert rb.outbox.measurements == () and rb.outbox.mean is None
    step(a, np.array([0.5, 0.5]), 0.0, [rb.outbox])
    assert a.gp.n == 1


def test_peer_message_from_self_is_ignored():
    s = scenario("data")
    a = agent(s, 1)
    msg = PeerMessage(1, 0, (0.5, 0.5), (Measurement(1, 99, 0.1, 0.1, 5.0),))
    step(a, np.array([0.5, 0.5]), 0.0, [msg])
    assert a.gp.n == 1


def test_metrics_on_hand_made_cases():
    assert rmse(np.array([1.0, 1.0]), np.array([0.0, 2.0])) == 1.0
    assert l2_error(np.array([3.0, 0.0]), np.array([0.0, 4.0])) == 5.0
    assert inside(np.array([0.5, 1.0, 1.5, 2.0]), 1.0) == (2, 3.5)
    assert inside(np.array([]), 1.0) == (0, 0.0)
    # Over the nodes whose truth exceeds the threshold only (and the scored ones).
    truth, estimate = np.array([0.5, 1.5, 2.0, 3.0]), np.array([0.0, 1.5, 1.0, 3.0])
    assert rmse_hot(truth, estimate, 1.0) == pytest.approx(np.sqrt(1 / 3))
    assert rmse_hot(truth, estimate, 1.0, np.array([1, 0, 1, 0], bool)) == 1.0
    assert np.isnan(rmse_hot(truth, estimate, 5.0))


@pytest.mark.parametrize("shape, extent", [((7, 9), (0.0, 1.0, 0.0, 2.0)),
                                           ((100, 100), (0.0, 1.0, 0.0, 1.0)),
                                           ((5, 5), (-3.0, 3.0, 1.0, 2.0))])
def test_grid_interpolator_is_scipys_bilinear_and_exact_on_nodes(shape, extent):
    from scipy.interpolate import RegularGridInterpolator

    from planner.core.sharing import grid_interpolator

    rng = np.random.default_rng(len(shape) + shape[0])
    values = rng.normal(size=shape)
    f = grid_interpolator(values, shape, extent)
    xs = np.linspace(extent[0], extent[1], shape[1])
    ys = np.linspace(extent[2], extent[3], shape[0])
    ref = RegularGridInterpolator((ys, xs), values, bounds_error=False, fill_value=None)
    pts = np.column_stack([rng.uniform(extent[0] - 0.5, extent[1] + 0.5, 500),
                           rng.uniform(extent[2] - 0.5, extent[3] + 0.5, 500)])
    np.testing.assert_allclose(f(pts), ref(pts[:, ::-1]), rtol=0, atol=1e-10)
    nodes = np.column_stack([np.tile(xs, shape[0]), np.repeat(ys, shape[1])])
    np.testing.assert_array_equal(f(nodes), values.ravel())
    # One point at a time (as the GP asks) gives the very values of the whole batch.
    one_by_one = np.concatenate([f(p) for p in np.vstack([pts, nodes])[:, None, :]])
    np.testing.assert_array_equal(one_by_one, np.concatenate([f(pts), f(nodes)]))


def test_every_method_the_schema_accepts_is_registered():
    """One registry of methods (planner.core.methods) behind the schema's names."""
    from planner.core.methods import METHODS
    from planner.scenario import METHODS as NAMES

    assert tuple(METHODS) == NAMES
    assert [m.circles for m in METHODS.values()] == [False, True, True, False, True, True, True,
                                                     True, True, True]
    assert [name for name, m in METHODS.items() if m.senses] == ["safe-sense", "safe-probe"]
    assert [name for name, m in METHODS.items() if m.probes] == ["safe-probe"]


def test_every_figure_a_run_reports_is_registered_once():
    """The figures of `gpht sim` (and so of compare's summaries) are the registry's:
    planner.core.metrics.FIGURES names each once, with how a team's figure is made."""
    from planner.core.metrics import FIGURES, SUMMED, keys
    from planner.flight.simulate import simulate

    s = validate({"scenario": {"name": "figs", "agents": 2, "n_trn": 8, "seed": 1,
                               "method": "safe"}, "domain": {"grid": 20}})
    rec = simulate(s)
    team = rec.team()
    assert set(team) <= set(FIGURES), set(team) - set(FIGURES)
    per = [a.figures(rec.threshold) for a in rec.agents]
    for k in team:
        expect = sum(p[k] for p in per) if k in SUMMED else np.mean([p[k] for p in per])
        assert team[k] == pytest.approx(expect, nan_ok=True), k
    assert keys("headline") == ("rmse", "l2_error", "inside_count", "inside_intensity")
