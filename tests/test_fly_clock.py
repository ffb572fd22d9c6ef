"""The planner process's timing logic on its own clock (`Planner.clock`), without sleeping:
a reached point waits `SETTLE_S` for its reading and is then flown again later."""

from __future__ import annotations

import numpy as np
import pytest

from planner.flight.fly import SETTLE_S, Planner, PlanOptions, Upload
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


def test_a_reached_point_without_a_reading_waits_then_is_flown_later(tmp_path):
    s = validate({"scenario": {"name": "clock", "agents": 1, "n_trn": 5, "seed": 4}})
    clock = Clock()
    planner = Planner(s, PlanOptions(agent=1, connect="none", out=tmp_path), clock=clock)
    # A real link on loopback (nothing listens) behind the vehicle the planner talks to;
    # this test never sends.
    (port,) = free_udp_ports(1)
    heartbeat = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
        mavlink.MAV_STATE_ACTIVE, 3)  # fmt: skip
    planner.vehicle = Vehicle(Link(f"udpout:127.0.0.1:{port}"), 1, heartbeat, "FIELD")
    try:
        plan = planner.state.plan.copy()
        planner.uploads.append(Upload(accepted=clock.t, points=plan, items=[]))
        first = 1  # ArduPilot: item 0 is home
        planner.on_reached(Reached(first, clock.t, None, None))
        assert len(planner.pending) == 1  # no reading yet: it waits
        clock.t += SETTLE_S / 2
        planner.resolve()
        assert len(planner.pending) == 1 and np.array_equal(planner.state.plan, plan)
        clock.t += SETTLE_S
        planner.resolve()
        assert planner.pending == []
        # No reading came: the point is flown again, at the end of the plan.
        np.testing.assert_array_equal(planner.state.plan, np.vstack([plan[1:], plan[:1]]))
        assert [k for _, k, _ in planner.store.events()][-1] == "no-reading"
        assert planner.state.step == 0
    finally:
        planner.vehicle.close()
        planner.store.close()
