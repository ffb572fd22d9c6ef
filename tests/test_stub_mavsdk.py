"""The stub against MAVSDK-Python 4.x (its asyncio API), unmodified, over loopback."""

from __future__ import annotations

import asyncio
import json
import math

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.mission_raw import MissionItem
from test_stub_clients import ask_for_streams

from sim_stub.testing import StubProcess

# Timed waits on a stub at speed-ups of 20 and more: in the foreground lane, beside the
# parallel tiers at the normal priority, where a loaded machine neither starves them
# nor keeps a worker waiting at the suite's end.
pytestmark = [pytest.mark.stub, pytest.mark.foreground]

ALT = 15.0


@pytest.fixture(params=["ardupilot", "px4"])
def stub(request):
    s = StubProcess("--speedup", "10", "--personality", request.param)
    s.personality = request.param
    if request.param == "ardupilot":
        ask_for_streams(s.port)
    yield s
    status, out = s.stop()
    assert status == 0, out



async def connect(port: int):
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await m.add_any_connection(f"udpout://127.0.0.1:{port}")
    system = await m.first_autopilot(timeout_s=10)
    assert system is not None
    return m, system


async def wait_armable(tel: TelemetryAsync) -> None:
    async for h in tel.subscribe_health():
        if h.is_global_position_ok and h.is_home_position_ok and h.is_armable:
            return


def square(lat0: float, lon0: float, with_home: bool) -> list[MissionItem]:
    items = []
    if with_home:  # ArduPilot's item 0 is home
        items.append(MissionItem(0, 0, 16, 1, 1, 0, 0, 0, 0,
                                 round(lat0 * 1e7), round(lon0 * 1e7), 584.0, 0))
    for dlat, dlon in ((3e-4, 0), (3e-4, 3e-4), (0, 3e-4)):
        items.append(MissionItem(
            len(items), 6, 16, int(not items), 1, 0, 0, 0, math.nan,
            round((lat0 + dlat) * 1e7), round((lon0 + dlon) * 1e7), ALT, 0,
        ))
    return items


async def take_off(system, personality: str, tel: TelemetryAsync) -> None:
    act = ActionAsync(system)
    await wait_armable(tel)
    await act.arm()
    if personality == "ardupilot":
        await act.set_takeoff_altitude(8.0)
    await act.takeoff()
    async for p in tel.subscribe_position():
        if p.relative_altitude_m > 5.0:
            return


async def fly_to_end(mr: MissionRawAsync) -> list[int]:
    seen = []
    async for pr in mr.subscribe_mission_progress():
        seen.append(pr.current)
        if pr.total > 0 and pr.current == pr.total:
            return seen
    return seen


@pytest.mark.timeout(90)
def test_fly_mission_raw(stub):
    lat0, lon0, _ = stub.home()

    async def scenario():
        m, system = await connect(stub.port)
        async with m:
            tel, mr = TelemetryAsync(system), MissionRawAsync(system)
            async for pos in tel.subscribe_position():
                assert abs(pos.latitude_deg - lat0) < 1e-6
                assert abs(pos.longitude_deg - lon0) < 1e-6
                break
            if stub.personality == "px4":
                # PX4 takes off to MIS_TAKEOFF_ALT, read and set through the param protocol.
                params = ParamAsync(system)
                await params.set_param_float("MIS_TAKEOFF_ALT", 7.0)
                assert await params.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(7.0)
            await take_off(system, stub.personality, tel)
            items = square(lat0, lon0, with_home=stub.personality == "ardupilot")
            await mr.upload_mission(items)
            await mr.start_mission()
            progress = await fly_to_end(mr)
            assert progress[-1] == len(items)
            down = await mr.download_mission()
            assert len(down) == len(items)
            first = 1 if stub.personality == "ardupilot" else 0
            for a, b in zip(items[first:], down[first:], strict=True):
                key = ("seq", "frame", "command", "x", "y")
                assert [getattr(a, k) for k in key] == [getattr(b, k) for k in key]
                assert b.z == pytest.approx(a.z)
            async for pos in tel.subscribe_position():
                assert pos.relative_altitude_m == pytest.approx(ALT, abs=1.0)
                break

    asyncio.run(scenario())


def qgc_plan(lat0: float, lon0: float, firmware: int) -> dict:
    items = [{
        "type": "SimpleItem", "command": 22, "frame": 3, "autoContinue": True,
        "doJumpId": 1, "params": [0, 0, 0, None, lat0, lon0, 10],
        "AMSLAltAboveTerrain": None, "Altitude": 10, "AltitudeMode": 1,
    }]
    for i, (dlat, dlon) in enumerate(((2e-4, 2e-4), (-1e-4, 3e-4)), start=2):
        items.append({
            "type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": True,
            "doJumpId": i, "params": [0, 0, 0, None, lat0 + dlat, lon0 + dlon, 12],
            "AMSLAltAboveTerrain": None, "Altitude": 12, "AltitudeMode": 1,
        })
    return {
        "fileType": "Plan", "groundStation": "QGroundControl", "version": 1,
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "mission": {
            "version": 2, "firmwareType": firmware, "vehicleType": 2,
            "cruiseSpeed": 15, "hoverSpeed": 5,
            "plannedHomePosition": [lat0, lon0, 584.0], "items": items,
        },
    }


@pytest.mark.timeout(90)
def test_import_qgc_plan_and_fly(stub, tmp_path):
    lat0, lon0, _ = stub.home()
    firmware = 3 if stub.personality == "ardupilot" else 12
    plan = tmp_path / "square.plan"
    plan.write_text(json.dumps(qgc_plan(lat0, lon0, firmware)))

    async def scenario():
        m, system = await connect(stub.port)
        async with m:
            tel, mr = TelemetryAsync(system), MissionRawAsync(system)
            data = await mr.import_qgroundcontrol_mission(str(plan))
            items = data.mission_items
            assert [it.command for it in items][-3:] == [22, 16, 16]
            await mr.upload_mission(items)
            await take_off(system, stub.personality, tel)
            await mr.start_mission()
            progress = await fly_to_end(mr)
            assert progress[-1] == len(items)
            down = await mr.download_mission()
            assert [it.command for it in down] == [it.command for it in items]

    asyncio.run(scenario())
