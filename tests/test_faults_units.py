"""Faults that need no vehicle: peer authentication and replay, implausible readings,
and the operating-area guarantee on every waypoint the planner builds."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.core.agent import AgentConfig, new_agent, step
from planner.core.sharing import Measurement, PeerMessage
from planner.flight.peers import PeerLink
from planner.flight.readings import plausible
from planner.flight.uploading import bounded
from planner.scenario import validate
from vehicle_io.geodesy import GeoFrame

pytestmark = pytest.mark.unit

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))


def scenario(mode="data"):
    return validate({"scenario": {"agents": 3, "n_trn": 10}, "domain": {"grid": 20},
                     "sharing": {"mode": mode, "R_c": 2.0}, "field": {"bounds": [-2.0, 2.0]}})


def links(key_a, key_b):
    a = PeerLink(("127.0.0.1", 0), [], key_a)
    b = PeerLink(("127.0.0.1", 0), [], key_b)
    a.peers = [b.sock.getsockname()]
    return a, b


def receive_all(link: PeerLink, expect: int, timeout: float = 2.0) -> list[PeerMessage]:
    got: list[PeerMessage] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and len(got) < expect:
        got += link.receive()
        time.sleep(0.01)
    got += link.receive()
    return got


def msg(sender, step_, value=1.0):
    return PeerMessage(sender, step_, (0.5, 0.5), (Measurement(sender, step_, 0.4, 0.4, value),))


def test_authenticated_messages_arrive_and_forged_ones_are_dropped():
    a, b = links(KEY, KEY)
    forger, _ = links(OTHER, KEY)
    forger.peers = a.peers
    unsigned, _ = links(None, KEY)
    unsigned.peers = a.peers
    try:
        a.send(msg(2, 0))
        forger.send(msg(2, 1, value=99.0))
        unsigned.send(msg(2, 2, value=-99.0))
        got = receive_all(b, 1)
        assert [m.step for m in got] == [0]
        assert b.dropped == 2
        # A real agent fed what arrived never conditions on a forged value.
        agent = new_agent(AgentConfig.from_scenario(scenario(), 1), np.full((10, 2), 0.5),
                          np.array([0.5, 0.5]))
        step(agent, np.array([0.5, 0.5]), 0.0, got)
        assert {m.value for m in agent.known.values()} == {0.0, 1.0}
    finally:
        for link in (a, b, forger, unsigned):
            link.close()


def test_replayed_authentic_message_is_dropped():
    a, b = links(KEY, KEY)
    capture = PeerLink(("127.0.0.1", 0), [], None)  # sees the raw datagrams
    a.peers = [b.sock.getsockname(), capture.sock.getsockname()]
    try:
        a.send(msg(2, 5))
        time.sleep(0.1)
        old, _ = capture.sock.recvfrom(65535)
        a.send(msg(2, 6))
        assert [m.step for m in receive_all(b, 2)] == [5, 6]
        capture.sock.sendto(old, b.sock.getsockname())  # an attacker replays step 5
        time.sleep(0.1)
        assert b.receive() == [] and b.replayed == 1
    finally:
        for link in (a, b, capture):
            link.close()


def test_large_average_message_is_chunked_and_reassembled():
    a, b = links(KEY, KEY)
    try:
        mean = np.linspace(-2, 2, 10_000)
        a.send(PeerMessage(3, 4, (0.1, 0.2), mean=mean, var=np.zeros_like(mean)))
        got = receive_all(b, 1)
        assert len(got) == 1 and np.array_equal(got[0].mean, mean)
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_readings_and_positions_never_reach_the_gp(bad):
    s = scenario()
    agent = new_agent(AgentConfig.from_scenario(s, 1), np.random.default_rng(0).random((10, 2)),
                      np.array([0.5, 0.5]))
    step(agent, agent.plan[0], bad)
    peer = PeerMessage(2, 0, (0.5, 0.5), (Measurement(2, 0, bad, 0.3, 1.0),
                                          Measurement(2, 1, 0.3, 0.3, bad),
                                          Measurement(2, 2, 0.3, 0.3, 0.7)))
    step(agent, agent.plan[0], 0.2, [peer])
    assert agent.gp.n == 2  # the finite own reading and the finite peer one
    assert np.all(np.isfinite(agent.mean)) and len(agent.own) == 2


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(allow_nan=True, allow_infinity=True),
                          st.floats(allow_nan=True, allow_infinity=True)), min_size=1,
                max_size=20))
def test_no_waypoint_leaves_the_operating_area(points):
    """Whatever the plan holds (a GP gone wrong, a peer), the waypoints stay inside the
    domain and the fence the stub enforces, at or below the altitude limit."""
    s = validate({})
    frame = GeoFrame.from_scenario(s)
    lo, hi = np.zeros(2), np.ones(2)
    pts = bounded(np.array(points, dtype=float), lo, hi)
    assert pts.shape == (len(points), 2)
    assert np.all(np.isfinite(pts)) and np.all(pts >= lo) and np.all(pts <= hi)
    for lat, lon, alt in frame.waypoints(pts, min(20.0, s.world.max_altitude_m)):
        x, y = frame.from_geodetic(lat, lon)
        assert frame.contains(float(x), float(y), margin_m=0.01)
        assert alt <= s.world.max_altitude_m


def test_readings_far_outside_the_stated_bounds_are_implausible():
    assert plausible(1.9, (-2.0, 2.0)) and plausible(5.9, (-2.0, 2.0))
    assert not plausible(6.1, (-2.0, 2.0)) and not plausible(-1e9, (-2.0, 2.0))
    assert not plausible(math.nan, None) and not plausible(math.inf, (-2.0, 2.0))
    assert plausible(1e9, None)  # no stated bounds: only non-finite is rejected
