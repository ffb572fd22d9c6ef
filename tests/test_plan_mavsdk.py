"""One agent flown end to end through MAVSDK-Python, and again through our own client.

The stub and `vehicle_io` were written together, so their agreeing proves little on its
own. Here a second, independent ground station (MAVSDK-Python 4.x, unmodified) drives the
same `planner.core.agent.step` against the stub: it takes off, uploads the plan with
`mission_raw` (ArduPilot's item 0 is home), follows MISSION_ITEM_REACHED, reads the field
from the vehicle's NAMED_VALUE_FLOAT "FIELD" (through the `mavlink_direct` plugin) and
re-uploads the remaining plan whenever the step changes it. The same agent is then flown
by `gpht run` (the stub fleet and our `gpht plan` process). Both flights must agree with
each other and with the offline simulator within what flight changes: the same number of
measurements, final RMSE within 10 %, measurements inside the hot-spots within 2.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.mavlink_direct import MavlinkMessage
from mavsdk.plugins.mission_raw import MissionItem
from test_stub_clients import ask_for_streams

from planner.core import metrics
from planner.core.agent import AgentConfig, AgentState, new_agent, step
from planner.flight.simulate import simulate
from planner.scenario import Scenario, field_of, homes, initial_plans, load
from sim_stub.testing import REPO, StubProcess
from vehicle_io.geodesy import GeoFrame

# Foreground: at speed-up 50 a late decision parts a flight from the sim, and among the
# workers at nice 19, beside the foreground lane, the PX4 case once missed its bounds.
pytestmark = [pytest.mark.flight, pytest.mark.foreground]

SPEEDUP = 50  # both flights; legs of ~100 m still take ~0.2 s of wall time
N_TRN = 20
# Seed 3 relocates the plan three times in 20 steps offline, so re-uploads are exercised.
SCENARIO = f"""
[scenario]
name = "mavsdk-parity"
seed = 3
agents = 1
n_trn = {N_TRN}
method = "gpht"

[field]
kind = "paper"
bounds = [-2.0, 2.0]

[sharing]
mode = "none"

[world]
side_m = 200.0
altitude_m = 20.0

[vehicle]
speed_m_s = 10.0
acceptance_m = 1.0
"""

WAYPOINT, FRAME_GLOBAL, FRAME_RELATIVE = 16, 0, 3
REQUEST_MESSAGE, HOME_POSITION = 512, 242
MISSION_ACCEPTED = 0


@pytest.fixture
def scenario(tmp_path: Path) -> Scenario:
    path = tmp_path / "parity.toml"
    path.write_text(SCENARIO)
    return load(path)


# --- the MAVSDK driver ------------------------------------------------------------------


@dataclass
class Flight:
    """What one flight produced: the agent, the true field at its measurement points."""

    state: AgentState
    uploads: int = 0
    readings: list[float] = field(default_factory=list)


def mission(frame: GeoFrame, plan: np.ndarray, alt: float, acceptance: float,
            home: tuple[float, float, float] | None) -> list[MissionItem]:  # fmt: skip
    """The plan as MAVSDK raw items; with `home` (ArduPilot) item 0 is home. MAVSDK wants
    exactly one item with current = 1: the first one."""
    items = []
    if home is not None:
        lat, lon, amsl = home
        items.append(MissionItem(0, FRAME_GLOBAL, WAYPOINT, 1, 1, 0, 0, 0, 0,
                                 round(lat * 1e7), round(lon * 1e7), amsl, 0))
    for lat, lon, rel in frame.waypoints(plan, alt):
        items.append(MissionItem(len(items), FRAME_RELATIVE, WAYPOINT, int(not items), 1,
                                 0, acceptance, 0, math.nan,
                                 round(lat * 1e7), round(lon * 1e7), rel, 0))
    return items


def request(message_id: int) -> MavlinkMessage:
    """MAV_CMD_REQUEST_MESSAGE for `message_id`, to the autopilot (1, 1)."""
    fields = {"target_system": 1, "target_component": 1, "command": REQUEST_MESSAGE,
              "confirmation": 0, "param1": message_id, "param2": 0, "param3": 0,
              "param4": 0, "param5": 0, "param6": 0, "param7": 0}
    return MavlinkMessage("COMMAND_LONG", 0, 0, 1, 1, json.dumps(fields))


async def wait_armable(tel: TelemetryAsync) -> None:
    async for h in tel.subscribe_health():
        if h.is_global_position_ok and h.is_home_position_ok and h.is_armable:
            return


async def take_off(system, personality: str, alt: float) -> None:
    tel, act = TelemetryAsync(system), ActionAsync(system)
    if personality == "px4":  # PX4 climbs to MIS_TAKEOFF_ALT
        await ParamAsync(system).set_param_float("MIS_TAKEOFF_ALT", alt)
    await wait_armable(tel)
    await act.arm()
    if personality == "ardupilot":  # ArduPilot: GUIDED, then NAV_TAKEOFF(param7 = alt)
        await act.set_takeoff_altitude(alt)
    await act.takeoff()
    async for p in tel.subscribe_position():
        if p.relative_altitude_m >= alt - 1.0:
            return


async def fly_mavsdk(s: Scenario, port: int, personality: str) -> Flight:
    """Fly agent 1 of `s` with MAVSDK against the stub on `port`, until its plan is done."""
    frame = GeoFrame.from_scenario(s)
    cfg = AgentConfig.from_scenario(s, 1)
    state = new_agent(cfg, initial_plans(s)[0], homes(s)[0])
    alt, acceptance = s.world.altitude_m, s.vehicle.acceptance_m
    first_seq = 1 if personality == "ardupilot" else 0
    flight = Flight(state)

    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await m.add_any_connection(f"udpout://127.0.0.1:{port}")
    system = await m.first_autopilot(timeout_s=10)
    assert system is not None
    async with m:
        mr = MissionRawAsync(system)
        direct = MavlinkDirectAsync(system)
        # One subscription to every message keeps the wire order: the stub sends the
        # position and the reading, then MISSION_ITEM_REACHED, and each upload's
        # MISSION_ACK tells which mission a later REACHED belongs to.
        inbox: asyncio.Queue = asyncio.Queue()
        home_seen: asyncio.Future = asyncio.get_running_loop().create_future()

        async def read() -> None:
            async for msg in direct.subscribe_message(""):
                if msg.message_name == "HOME_POSITION" and not home_seen.done():
                    home_seen.set_result(json.loads(msg.fields_json))
                await inbox.put(msg)

        reader = asyncio.create_task(read())
        try:
            home = None
            if personality == "ardupilot":
                # ArduPilot announces home once, when it is set, which may be before this
                # client listened (`subscribe_home` then waits forever): ask, as a ground
                # station does, until it answers.
                while not home_seen.done():
                    await direct.send_command(request(HOME_POSITION))
                    await asyncio.wait([home_seen], timeout=1.0)
                h = home_seen.result()
                home = (h["latitude"] / 1e7, h["longitude"] / 1e7, h["altitude"] / 1e3)
            await take_off(system, personality, alt)

            async def upload() -> None:
                plan = np.clip(state.plan, cfg.lo, cfg.hi)
                await mr.upload_mission(mission(frame, plan, alt, acceptance, home))
                sent.append((state.step, len(state.plan)))
                flight.uploads += 1

            sent: list[tuple[int, int]] = []  # (first measurement, count) per upload
            acks = 0  # ACCEPTED mission ACKs seen in the stream: the mission on board
            await upload()
            await mr.start_mission()
            position = reading = None
            while len(state.plan):
                msg = await inbox.get()
                data = json.loads(msg.fields_json)
                kind = msg.message_name
                if kind == "GLOBAL_POSITION_INT":
                    position = data
                elif kind == "NAMED_VALUE_FLOAT" and data["name"] == s.vehicle.sensor_name:
                    reading = data
                elif kind == "MISSION_ACK" and data["type"] == MISSION_ACCEPTED:
                    # Capped: a repeated ACK (MAVSDK re-sent the last item) is not a mission.
                    acks = min(acks + 1, len(sent))
                elif kind == "MISSION_ITEM_REACHED" and acks:
                    first, count = sent[acks - 1]
                    k = data["seq"] - first_seq
                    if not 0 <= k < count or first + k < state.step:
                        continue  # home, or a point already measured
                    assert reading is not None and position is not None
                    # The stub sends both at the moment it reaches the item.
                    assert abs(position["time_boot_ms"] - reading["time_boot_ms"]) <= 200
                    x, y = frame.from_geodetic(position["lat"] / 1e7, position["lon"] / 1e7)
                    flight.readings.append(reading["value"])
                    result = step(state, np.array([float(x), float(y)]), reading["value"], [])
                    if result.plan_changed and len(state.plan):
                        await upload()
                        await mr.set_current_mission_item(first_seq)
        finally:
            reader.cancel()
    return flight


# --- the comparison ---------------------------------------------------------------------


def run_ours(s: Scenario, out: Path, personality: str) -> dict:
    """`gpht run` on the same scenario; its summary for agent 1. Bounded by its own
    --timeout, and by SIGINT (which makes it stop every process it started) here. No
    Rerun recording: the flights are compared, and recording is 35-40% of a run's CPU."""
    argv = [sys.executable, "-m", "planner.cli", "run", "--config", str(s.path),
            "--speedup", str(SPEEDUP), "--out", str(out), "--personality", personality,
            "--timeout", "60", "--rerun", "off", "--figures", "off"]  # fmt: skip
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True, env=env)  # fmt: skip
    try:
        output, _ = p.communicate(timeout=90)
    except subprocess.TimeoutExpired:
        os.kill(p.pid, signal.SIGINT)
        try:
            output, _ = p.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            os.kill(p.pid, signal.SIGKILL)
            output, _ = p.communicate()
        pytest.fail(f"gpht run did not finish:\n{output}")
    assert p.returncode == 0, output
    return json.loads((out / "summary.json").read_text())["agents"][0]


@pytest.mark.long
@pytest.mark.timeout(150)
@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_mavsdk_and_own_client_agree(scenario: Scenario, tmp_path: Path, personality: str):
    g = field_of(scenario)
    truth = g(scenario.test_points())
    threshold = scenario.hotspots.threshold

    stub = StubProcess("--config", str(scenario.path), "--speedup", str(SPEEDUP),
                       "--personality", personality)  # fmt: skip
    if personality == "ardupilot":
        ask_for_streams(stub.port)  # as MAVProxy does for MAVSDK on SITL
    try:
        t0 = time.monotonic()
        flight = asyncio.run(asyncio.wait_for(fly_mavsdk(scenario, stub.port, personality),
                                              60))  # fmt: skip
        mavsdk_wall = time.monotonic() - t0
    finally:
        status, out = stub.stop()
    assert status == 0, out

    st = flight.state
    executed = np.array(st.executed).reshape(-1, 2)
    mavsdk = {
        "measurements": len(executed),
        "rmse": metrics.rmse(truth, st.mean),
        "inside_count": metrics.inside(g(executed), threshold)[0],
    }
    # The readings came from the vehicle's sensor message at the reached position (to
    # float32 and the 1 cm of a degE7 position, where the field changes by < 1e-3).
    assert np.allclose(flight.readings, g(executed), atol=2e-3)

    ours = run_ours(scenario, tmp_path / "run", personality)
    a = simulate(scenario).agents[0]
    offline = {"measurements": len(a.executed), "rmse": float(a.rmse[-1]),
               "inside_count": metrics.inside(a.values, threshold)[0]}  # fmt: skip

    report = f"mavsdk {mavsdk} ({flight.uploads} uploads, {mavsdk_wall:.1f} s), " \
             f"gpht run {ours}, offline {offline}"  # fmt: skip
    print(report)  # shown with pytest -s
    assert mavsdk["measurements"] == ours["measurements"] == offline["measurements"] == N_TRN, \
        report  # fmt: skip
    assert flight.uploads >= 2, report  # the plan changed in flight and was re-uploaded
    pairs = [(mavsdk, ours), (mavsdk, offline), (ours, offline)]
    for x, y in pairs:
        assert abs(x["rmse"] - y["rmse"]) <= 0.1 * min(x["rmse"], y["rmse"]), report
        assert abs(x["inside_count"] - y["inside_count"]) <= 2, report
