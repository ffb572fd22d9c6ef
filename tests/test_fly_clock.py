"""The planner process's timing logic on its own clock (`Planner.clock`), without sleeping:
a reached point waits for its reading (at least `SETTLE_S`; then until the position
stream has moved on past it, at most `SETTLE_MAX_S`) and is then flown again later."""

from __future__ import annotations

import numpy as np
import pytest

from planner.flight.fly import Planner, PlanOptions
from planner.flight.matching import SETTLE_MAX_S, SETTLE_S
from planner.flight.readings import SETTLED_MS
from planner.flight.uploading import Upload
from planner.scenario import validate
from vehicle_io.client import Vehicle
from vehicle_io.link import Link
from vehicle_io.mav import mavlink
from vehicle_io.ports import free_udp_ports
from vehicle_io.telemetry import Reached

pytestmark = pytest.mark.stub


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def planner_on(tmp_path, clock: Clock) -> Planner:
    s = validate({"scenario": {"name": "clock", "agents": 1, "n_trn": 5, "seed": 4}})
    planner = Planner(s, PlanOptions(agent=1, connect="none", out=tmp_path), clock=clock)
    # A real link on loopback (nothing listens) behind the vehicle the planner talks to;
    # this test never sends.
    (port,) = free_udp_ports(1)
    heartbeat = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
        mavlink.MAV_STATE_ACTIVE, 3)  # fmt: skip
    planner.vehicle = Vehicle(Link(f"udpout:127.0.0.1:{port}"), 1, heartbeat, "FIELD")
    planner.uploads.append(Upload(accepted=clock.t, points=planner.state.plan.copy(), items=[]))
    return planner


def position(planner: Planner, time_boot_ms: int) -> None:
    """A GLOBAL_POSITION_INT far from every planned point, as the vehicle would send it."""
    assert planner.vehicle is not None
    lat, lon, _ = planner.frame.to_geodetic(5.0, 5.0)
    autopilot = mavlink.MAVLink(None, 1, 1)  # the message as system 1 would send it
    msg = mavlink.MAVLink_global_position_int_message(
        time_boot_ms, int(lat * 1e7), int(lon * 1e7), 600_000, 20_000, 0, 0, 0, 0)
    planner.vehicle.telemetry.update(autopilot.decode(bytearray(msg.pack(autopilot))))


def flown_later(planner: Planner, plan: np.ndarray) -> None:
    assert planner.pending == []
    # No reading came: the point is flown again, at the end of the plan.
    np.testing.assert_array_equal(planner.state.plan, np.vstack([plan[1:], plan[:1]]))
    assert [k for _, k, _ in planner.store.events()][-1] == "no-reading"
    assert planner.state.step == 0


FIRST = 1  # ArduPilot: item 0 is home


def test_a_reached_point_waits_at_most_settle_max_while_no_position_comes(tmp_path):
    clock = Clock()
    planner = planner_on(tmp_path, clock)
    try:
        plan = planner.state.plan.copy()
        planner.on_reached(Reached(FIRST, clock.t, None, None))
        assert len(planner.pending) == 1  # no reading yet: it waits
        clock.t += SETTLE_S * 2
        planner.resolve()
        # Nothing tells that its reading will not come: it still waits.
        assert len(planner.pending) == 1 and np.array_equal(planner.state.plan, plan)
        clock.t += SETTLE_MAX_S
        planner.resolve()
        flown_later(planner, plan)
    finally:
        planner.vehicle.close()
        planner.store.close()


def test_a_reached_point_gives_up_once_the_stream_moved_on(tmp_path):
    """The positions (the virtual sensor's samples: no reading without one) have moved on
    past the reached moment, and none was near the point: no need to wait longer."""
    clock = Clock()
    planner = planner_on(tmp_path, clock)
    planner.tagger.virtual_field = lambda xy: np.zeros(len(np.atleast_2d(xy)))
    try:
        plan = planner.state.plan.copy()
        position(planner, 10_000)
        assert planner.vehicle is not None
        planner.on_reached(Reached(FIRST, clock.t, None, planner.vehicle.telemetry.position))
        clock.t += SETTLE_S / 2
        position(planner, 10_000 + SETTLED_MS + 100)
        planner.resolve()
        assert len(planner.pending) == 1  # SETTLE_S not over: a late reading may come
        clock.t += SETTLE_S
        planner.resolve()
        flown_later(planner, plan)
    finally:
        planner.vehicle.close()
        planner.store.close()
