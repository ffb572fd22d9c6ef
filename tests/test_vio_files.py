"""Mission files: .plan and .waypoints round trips, and interoperability with mavwp."""

from __future__ import annotations

import json
import math

import pytest
from pymavlink import mavwp

from vehicle_io.autopilot import ARDUPILOT, PX4
from vehicle_io.errors import MissionFileError
from vehicle_io.items import MissionItem, build_waypoint_mission
from vehicle_io.mav import mavlink
from vehicle_io.missionfiles import (
    read_plan,
    read_waypoints,
    write_plan,
    write_waypoints,
)

pytestmark = pytest.mark.unit

POINTS = [(-35.363262, 149.165237, 20.0), (-35.3633, 149.1653, 25.5), (-35.36341, 149.16544, 20)]
HOME = (-35.3632, 149.1652, 584.0)


def mission(autopilot):
    return build_waypoint_mission(POINTS, autopilot, acceptance_m=1.5, home=HOME)


@pytest.mark.parametrize("ap", [ARDUPILOT, PX4], ids=["ardupilot", "px4"])
def test_plan_round_trip(tmp_path, ap):
    items = mission(ap)
    path = write_plan(tmp_path / "m.plan", items, ap.mav_autopilot, home=HOME)
    back = read_plan(path)
    assert back.items == items
    assert back.autopilot == ap.mav_autopilot
    assert back.home == pytest.approx(HOME)


def test_plan_layout_is_what_mavsdk_and_qgc_expect(tmp_path):
    items = mission(ARDUPILOT)
    doc = json.loads(write_plan(tmp_path / "m.plan", items, 3).read_text())
    assert doc["fileType"] == "Plan" and doc["version"] == 1
    assert doc["geoFence"]["version"] == 2 and doc["rallyPoints"]["version"] == 2
    m = doc["mission"]
    assert m["version"] == 2 and m["firmwareType"] == 3
    assert m["plannedHomePosition"] == pytest.approx(list(HOME))
    # home is not an item in a .plan: QGC adds it back for ArduPilot
    assert len(m["items"]) == len(POINTS)
    first = m["items"][0]
    assert first["command"] == 16 and first["frame"] == 3 and first["type"] == "SimpleItem"
    assert first["params"][4:] == pytest.approx(list(POINTS[0]))  # degrees, not degE7
    assert first["params"][1] == 1.5  # acceptance radius


def test_plan_nan_is_null(tmp_path):
    item = MissionItem(0, 3, 16, param4=math.nan, lat=1.0, lon=2.0, alt=3.0)
    path = write_plan(tmp_path / "m.plan", [item], 12)
    assert json.loads(path.read_text())["mission"]["items"][0]["params"][3] is None
    back = read_plan(path).items
    assert math.isnan(back[0].param4) and back == [item]


@pytest.mark.parametrize("ap", [ARDUPILOT, PX4], ids=["ardupilot", "px4"])
def test_waypoints_round_trip(tmp_path, ap):
    items = mission(ap)
    path = write_waypoints(tmp_path / "m.waypoints", items, ap.mav_autopilot, home=HOME)
    lines = path.read_text().splitlines()
    assert lines[0] == "QGC WPL 110"
    assert len(lines) == 1 + len(POINTS) + 1  # header, home row, waypoints
    assert all(len(line.split("\t")) == 12 for line in lines[1:])
    back = read_waypoints(path, ap.mav_autopilot)
    assert back.items == items
    assert back.home == pytest.approx(HOME)


def test_mavwp_reads_ours_and_we_read_mavwp(tmp_path):
    items = mission(ARDUPILOT)
    ours = write_waypoints(tmp_path / "ours.waypoints", items, 3)
    loader = mavwp.MAVWPLoader()
    loader.load(str(ours))
    assert loader.count() == len(items)
    for it in items:
        w = loader.wp(it.seq)
        assert (w.seq, w.frame, w.command, bool(w.autocontinue)) == (
            it.seq, it.frame, it.command, it.autocontinue)  # fmt: skip
        assert (w.param1, w.param2, w.param3, w.param4) == pytest.approx(
            (it.param1, it.param2, it.param3, it.param4))  # fmt: skip
        assert (w.x, w.y, w.z) == pytest.approx((it.lat, it.lon, it.alt), abs=1e-8)
    theirs = tmp_path / "theirs.waypoints"
    loader.save(str(theirs))
    back = read_waypoints(theirs, 3).items
    # mavwp writes 6 decimals, so compare with what it wrote, not with our 1e-7 values
    expected = [MissionItem.from_msg(loader.wp(i)) for i in range(loader.count())]
    assert back == expected
    for a, b in zip(back, items, strict=True):
        assert (a.lat, a.lon, a.alt) == pytest.approx((b.lat, b.lon, b.alt), abs=1e-6)
    # and writing what we read back gives the same file mavwp reads identically
    again = write_waypoints(tmp_path / "again.waypoints", back, 3)
    assert read_waypoints(again, 3).items == back


def test_mission_planner_home_row_command_0(tmp_path):
    p = tmp_path / "mp.waypoints"
    p.write_text("QGC WPL 110\n0\t1\t0\t0\t0\t0\t0\t0\t-35.1\t149.1\t584\t1\n"
                 "1\t0\t3\t16\t0\t1\t0\t0\t-35.2\t149.2\t20\t1\n")  # fmt: skip
    f = read_waypoints(p, 3)
    assert f.items[0].command == mavlink.MAV_CMD_NAV_WAYPOINT
    assert [it.seq for it in f.items] == [0, 1]
    px4 = read_waypoints(p, 12)
    assert [it.seq for it in px4.items] == [0] and px4.items[0].lat == -35.2


@pytest.mark.parametrize(
    "text, message",
    [
        ("hello\n", "first line"),
        ("QGC WPL 110\n0\t1\t0\n", "12 columns"),
        ("QGC WPL 110\n", "no home row"),
    ],
)
def test_bad_waypoints(tmp_path, text, message):
    p = tmp_path / "bad.waypoints"
    p.write_text(text)
    with pytest.raises(MissionFileError, match=message):
        read_waypoints(p)


@pytest.mark.parametrize(
    "doc, message",
    [
        ({"fileType": "Other"}, "not a QGroundControl plan"),
        ({"fileType": "Plan", "version": 2}, "unsupported plan version"),
        ({"fileType": "Plan", "version": 1, "mission": {"version": 1}}, "version 2"),
        (
            {"fileType": "Plan", "version": 1,
             "mission": {"version": 2, "items": [{"type": "ComplexItem"}]}},
            "only SimpleItem",
        ),
    ],
)  # fmt: skip
def test_bad_plans(tmp_path, doc, message):
    p = tmp_path / "bad.plan"
    p.write_text(json.dumps(doc))
    with pytest.raises(MissionFileError, match=message):
        read_plan(p)
