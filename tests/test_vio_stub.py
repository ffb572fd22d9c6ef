"""vehicle_io against the real stub fleet (`python -m sim_stub` subprocesses on loopback).

One stub process per personality serves the whole module: vehicle 1 for connection
tests, vehicle 2 for a full flight, vehicle 3 for a rejected mission (a stub vehicle
answers whoever spoke last, so each test talks to its own vehicle). Every process is
stopped by its pid in the fixture's finalizer.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from planner.scenario import load
from sim_stub.testing import Relay, free_udp_base, leave_upload_open
from vehicle_io.autopilot import ARDUPILOT, PX4
from vehicle_io.client import Vehicle
from vehicle_io.errors import (
    CommandError,
    MissionError,
    MissionRejectedError,
    NoHeartbeatError,
    WrongSystemIdError,
)
from vehicle_io.geodesy import GeoFrame
from vehicle_io.items import waypoint_seq
from vehicle_io.mav import mavlink
from vehicle_io.telemetry import Reached

pytestmark = pytest.mark.stub

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "missions" / "paper.toml"
VEHICLES = 3
SPEEDUP = 20.0
ALT = 20.0


class Stub:
    """A `gpht stub` subprocess; waits for its "stub ready" line."""

    lines: list[str]

    def __init__(self, personality: str, *extra: str) -> None:
        self.port = free_udp_base(VEHICLES)
        # `python -m sim_stub` is `gpht stub` without the rest of the CLI
        cmd = [sys.executable, "-m", "sim_stub", "--vehicles", str(VEHICLES),
               "--port", str(self.port), "--speedup", str(SPEEDUP), "--config", str(CONFIG),
               "--personality", personality, *extra]  # fmt: skip
        self.proc = subprocess.Popen(
            cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
        self.lines: list[str] = []
        ready = threading.Event()

        def read() -> None:
            assert self.proc.stdout is not None
            for line in self.proc.stdout:
                self.lines.append(line.rstrip())
                if line.startswith("stub ready"):
                    ready.set()
            ready.set()  # EOF: the process ended

        self._reader = threading.Thread(target=read, daemon=True)
        self._reader.start()
        ready.wait(30)
        if not any(line.startswith("stub ready") for line in self.lines):
            self.stop()
            raise RuntimeError("stub did not start:\n" + "\n".join(self.lines))

    def url(self, sysid: int) -> str:
        return f"udpout:127.0.0.1:{self.port + sysid - 1}"

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                os.kill(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        self._reader.join(5)  # the stub prints its link counters as it stops


@pytest.fixture(scope="module", params=["ardupilot", "px4"])
def stub(request):
    s = Stub(request.param)
    request.addfinalizer(s.stop)
    s.personality = request.param
    return s


@pytest.fixture(scope="module")
def geo() -> GeoFrame:
    return GeoFrame.from_scenario(load(CONFIG))


def _points(geo: GeoFrame, xy) -> list[tuple[float, float, float]]:
    return geo.waypoints(xy, ALT)


@pytest.fixture
def vehicle_factory():
    opened: list[Vehicle] = []

    def connect(url: str, sysid: int, **kw) -> Vehicle:
        v = Vehicle.connect(url, target_system=sysid, timeout=10, sensor_name="FIELD", **kw)
        opened.append(v)
        return v

    yield connect
    for v in opened:
        v.close()


@pytest.mark.timeout(60)
def test_connect_detects_autopilot(stub, vehicle_factory):
    v = vehicle_factory(stub.url(1), 1)
    expected = ARDUPILOT if stub.personality == "ardupilot" else PX4
    assert v.autopilot is expected
    assert v.telemetry.last_heartbeat is not None
    assert v.rate_errors == []
    assert v.telemetry.armed is False
    assert v.telemetry.mode == ("STABILIZE" if expected is ARDUPILOT else "LOITER")
    v.wait_ready(30)
    pos = v.telemetry.position
    assert pos is not None and pos.rel_alt == pytest.approx(0.0, abs=0.5)
    assert v.telemetry.home is not None


@pytest.mark.timeout(60)
def test_refused_command_names_the_result(stub, vehicle_factory):
    v = vehicle_factory(stub.url(1), 1)
    # above the scenario's max_altitude_m (120): the stub denies the take-off
    with pytest.raises(CommandError) as e:
        v.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 500)
    assert e.value.result == mavlink.MAV_RESULT_DENIED
    assert str(e.value) == "MAV_CMD_NAV_TAKEOFF refused by system 1: MAV_RESULT_DENIED"
    # the same ACK matching works for COMMAND_INT
    ack = v.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100_000, use_int=True)  # fmt: skip
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED


@pytest.mark.timeout(60)
def test_wrong_system_id_is_named(stub):
    url = stub.url(1)
    with pytest.raises(WrongSystemIdError) as e:
        Vehicle.connect(url, target_system=3, timeout=2.5)
    msg = str(e.value)
    assert msg.startswith("wrong system id: no heartbeat from system 3 on " + url)
    assert "heard system 1" in msg and "\n" not in msg
    assert isinstance(e.value, NoHeartbeatError)  # callers may catch both as one


@pytest.mark.timeout(120)
def test_flight(stub, geo, vehicle_factory):
    """Take off, upload, download equals upload, fly, reached events in order with their
    readings, set current (skip a waypoint), RTL and land."""
    v = vehicle_factory(stub.url(2), 2)
    ap = v.autopilot
    v.takeoff(ALT)
    assert v.telemetry.armed and v.telemetry.position.rel_alt >= ALT - 1.0

    pts = _points(geo, [(0.3, 0.3), (0.35, 0.4), (0.6, 0.6), (0.9, 0.9)])
    items = v.waypoint_mission(pts, acceptance_m=1.0)
    assert v.upload_mission(items) == len(items)

    down = v.download_mission()
    if ap.home_is_item0:
        # ArduPilot reports its own home as item 0, whatever was uploaded there
        assert down[1:] == items[1:]
        assert down[0].command == mavlink.MAV_CMD_NAV_WAYPOINT
    else:
        assert down == items

    v.start_mission()
    assert v.telemetry.mode_role == "mission"

    reached: list[Reached] = []  # first events only: PX4 repeats the last one at 1 Hz

    def wait_reached(n: int) -> None:
        while len(reached) < n:
            for e in v.poll(1.0):
                if isinstance(e, Reached) and (not reached or e.seq != reached[-1].seq):
                    reached.append(e)

    wait_reached(1)
    # skip waypoint 2 (index 2): go from waypoint 1 straight to waypoint 3
    wait_reached(2)
    v.set_current(waypoint_seq(ap, 3))
    wait_reached(3)

    assert [r.seq for r in reached] == [waypoint_seq(ap, i) for i in (0, 1, 3)]
    for r in reached:
        assert r.reading is not None and r.reading.name == "FIELD"
        assert r.reading.received <= r.received
    # each reached event carries a fresh reading, not the previous waypoint's
    assert len({r.reading.received for r in reached}) == len(reached)
    assert v.telemetry.pop_reached() is not None  # the queue holds them too

    v.rtl()
    assert v.telemetry.mode_role == "rtl"
    v.wait_landed(120)
    assert v.telemetry.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


@pytest.mark.timeout(60)
def test_mission_outside_fence_is_rejected(stub, geo, vehicle_factory):
    v = vehicle_factory(stub.url(3), 3)
    good = v.waypoint_mission(_points(geo, [(0.5, 0.5)]), acceptance_m=1.0)
    v.upload_mission(good)
    # 2 domain sides east of the field: far outside the fence margin
    bad = v.waypoint_mission(_points(geo, [(0.5, 0.5), (3.0, 0.5)]), acceptance_m=1.0)
    with pytest.raises(MissionRejectedError) as e:
        v.upload_mission(bad)
    assert e.value.result_name == "MAV_MISSION_INVALID_PARAM6_Y"
    assert str(e.value) == "mission rejected by system 3: MAV_MISSION_INVALID_PARAM6_Y"
    # the vehicle kept the old mission
    kept = v.download_mission()
    n = 1 if v.autopilot.home_is_item0 else 0
    assert kept[n:] == good[n:]


@pytest.fixture(scope="module")
def lossy_stub(request):
    s = Stub("px4", "--loss", "0.1", "--seed", "7")
    request.addfinalizer(s.stop)
    return s


@pytest.mark.timeout(120)
def test_transfers_survive_packet_loss(lossy_stub, geo, vehicle_factory):
    """10% loss each way: retries and re-sends (count, requests, last item, commands)
    still give an accepted upload, a download equal to it and acknowledged commands."""
    v = vehicle_factory(lossy_stub.url(1), 1, rates_hz={})
    xy = [(0.1 + 0.1 * i, 0.2 + 0.08 * i) for i in range(8)]
    items = v.waypoint_mission(_points(geo, xy), acceptance_m=1.0)
    # short per-step timeouts (loopback), more of them: each loss costs a timeout
    fast = {"timeout": 0.25, "retries": 12}
    assert v.upload_mission(items, **fast) == len(items)
    assert v.download_mission(**fast) == items
    v.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
              mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100_000, timeout=0.25,
              retries=12)  # fmt: skip
    v.clear_mission(**fast)
    assert v.download_mission(**fast) == []
    v.close()
    lossy_stub.stop()
    counters = next(line for line in lossy_stub.lines if line.startswith("vehicle 1 link"))
    fields = dict(kv.split("=") for kv in counters.split()[3:])
    assert int(fields["dropped_rx"]) + int(fields["dropped_tx"]) > 0  # loss did happen


@pytest.mark.timeout(60)
def test_an_upload_a_killed_planner_left_open_gives_way_to_the_next(stub, geo, vehicle_factory):
    """A planner killed mid-upload and started again (same ids) finds its vehicle still
    receiving the old transfer. ArduPilot starts the upload again at the new count. PX4
    refuses it ("Busy"), and each refused count restarts PX4's 5 s timeout, so retries
    alone fail until the planner gives up (as it once did on PX4 SITL): the refusal
    cancels the old transfer (MISSION_ACK OPERATION_CANCELLED), and the next try goes
    through at once. Before the fix that next try was refused too."""
    v = vehicle_factory(stub.url(1), 1)
    items = v.waypoint_mission(_points(geo, [(0.2, 0.2), (0.4, 0.3), (0.6, 0.5)]),
                               acceptance_m=1.0)
    leave_upload_open(v, items, received=1)
    if stub.personality == "px4":
        with pytest.raises(MissionRejectedError) as refused:
            v.upload_mission(items)
        assert refused.value.result == mavlink.MAV_MISSION_ERROR
    assert v.upload_mission(items) == len(items)
    assert v.holds_mission(items)


class AckDropper(Relay):
    """A relay that drops the vehicle's first MISSION_ACK(ACCEPTED)."""

    def __init__(self, vehicle_port: int) -> None:
        self.dropped = 0
        self.parser = mavlink.MAVLink(None)
        super().__init__(vehicle_port)

    def drop(self, data: bytes) -> bool:
        if self.dropped:
            return False
        msgs = self.parser.parse_buffer(data) or []
        if any(m.get_type() == "MISSION_ACK" and m.type == mavlink.MAV_MISSION_ACCEPTED
               for m in msgs):
            self.dropped += 1
            return True
        return False


@pytest.mark.timeout(60)
def test_a_lost_accept_is_unconfirmed_not_a_refusal(stub, geo, vehicle_factory):
    """The vehicle's MISSION_ACK(ACCEPTED) of an upload is lost, so the client re-sends the
    last item after its timeout. PX4 acknowledges it again. ArduPilot, its transfer over,
    answers MAV_MISSION_ERROR: the client says the upload is unconfirmed (`MissionError`,
    not a `MissionRejectedError`), and a download finds the mission on board, which is how
    the planner takes it ("verified"). Taken for a refusal, it had ended a flight on a
    lossy link after five tries, each "rejected" for its lost ACK."""
    relay = AckDropper(stub.port)
    try:
        v = vehicle_factory(f"udpout:127.0.0.1:{relay.port}", 1)
        items = v.waypoint_mission(_points(geo, [(0.3, 0.2), (0.5, 0.4), (0.7, 0.3)]),
                                   acceptance_m=1.0)
        if stub.personality == "ardupilot":
            with pytest.raises(MissionError) as unconfirmed:
                v.upload_mission(items, timeout=0.5)
            assert not isinstance(unconfirmed.value, MissionRejectedError)
            assert "unconfirmed" in str(unconfirmed.value)
        else:
            assert v.upload_mission(items, timeout=0.5) == len(items)
        assert relay.dropped == 1
        assert v.holds_mission(items)
    finally:
        relay.close()
