"""Mission items: wire rounding, per-autopilot numbering, messages, modes."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from vehicle_io.autopilot import ARDUPILOT, PX4, Autopilot
from vehicle_io.errors import MissionError
from vehicle_io.items import (
    FRAME_GLOBAL,
    FRAME_GLOBAL_RELATIVE_ALT,
    MissionItem,
    as_stored,
    build_waypoint_mission,
    waypoint,
    waypoint_seq,
)
from vehicle_io.mav import mavlink, mavutil
from vehicle_io.mission import check_items

pytestmark = pytest.mark.unit

PTS = [(-35.0, 149.0, 20.0), (-35.001, 149.001, 20.0)]


def test_ardupilot_mission_has_home_item0():
    items = build_waypoint_mission(PTS, ARDUPILOT, 2.0, home=(-35.1, 149.1, 584.0))
    assert [it.seq for it in items] == [0, 1, 2]
    home = items[0]
    assert (home.frame, home.command, home.lat, home.lon, home.alt) == (
        FRAME_GLOBAL, 16, -35.1, 149.1, 584.0)  # fmt: skip
    for it, (lat, lon, alt) in zip(items[1:], PTS, strict=True):
        assert (it.frame, it.command, it.lat, it.lon, it.alt, it.param2) == (
            FRAME_GLOBAL_RELATIVE_ALT, 16, lat, lon, alt, 2.0)  # fmt: skip
    assert waypoint_seq(ARDUPILOT, 0) == 1


def test_ardupilot_home_defaults_to_first_point():
    items = build_waypoint_mission(PTS, ARDUPILOT, 1.0)
    assert (items[0].lat, items[0].lon, items[0].alt) == (PTS[0][0], PTS[0][1], 0.0)


def test_px4_mission_starts_with_first_waypoint():
    items = build_waypoint_mission(PTS, PX4, 1.0, home=(-35.1, 149.1, 584.0))
    assert [it.seq for it in items] == [0, 1]
    assert items[0].lat == PTS[0][0] and waypoint_seq(PX4, 0) == 0


@pytest.mark.parametrize("bad", [[(1.0, 2.0)], [(math.nan, 1.0, 2.0)]])
def test_bad_points(bad):
    with pytest.raises(ValueError):
        build_waypoint_mission(bad, PX4, 1.0)


def test_bad_acceptance():
    with pytest.raises(ValueError):
        build_waypoint_mission(PTS, PX4, 0.0)


@given(
    lat=st.floats(-90, 90), lon=st.floats(-180, 180), alt=st.floats(-500, 10_000),
    p=st.floats(-1e6, 1e6) | st.just(math.nan),
)  # fmt: skip
def test_item_survives_the_wire(lat, lon, alt, p):
    item = MissionItem(3, FRAME_GLOBAL_RELATIVE_ALT, 16, p, 1.0, 0.0, p, lat, lon, alt)
    msg = item.to_msg(1, 1)
    # pack and parse as a real MISSION_ITEM_INT
    mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=191)
    buf = msg.pack(mav)
    parsed = mavlink.MAVLink(None).decode(bytearray(buf))
    assert MissionItem.from_msg(parsed) == item


def test_check_items():
    items = build_waypoint_mission(PTS, PX4, 1.0)
    check_items(items)
    with pytest.raises(MissionError, match="seq"):
        check_items(items[1:])


def test_autopilot_from_heartbeat_and_modes():
    assert Autopilot.from_heartbeat(3) is ARDUPILOT
    assert Autopilot.from_heartbeat(12) is PX4
    assert Autopilot.from_heartbeat(0) is PX4  # MAVSDK treats unknown as PX4
    # ArduCopter: DO_SET_MODE param2 is the mode number (AUTO 3, GUIDED 4, RTL 6, LAND 9)
    assert ARDUPILOT.set_mode_params("mission", armed=True) == (129.0, 3.0, 0.0)
    assert [ARDUPILOT.set_mode_params(r, False)[1] for r in ("guided", "rtl", "land")] == [
        4.0, 6.0, 9.0]  # fmt: skip
    # PX4: param2 main mode, param3 sub mode; AUTO.MISSION = 4/4 = custom_mode 0x04040000
    assert PX4.set_mode_params("mission", armed=False) == (1.0, 4.0, 4.0)
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert PX4.decode_mode(flags, 0x04040000) == "MISSION"
    assert PX4.decode_mode(flags, (4 << 16) | (5 << 24)) == "RTL"
    assert ARDUPILOT.decode_mode(flags, 3) == "AUTO"
    assert ARDUPILOT.decode_mode(0, 3) == "UNKNOWN"  # custom mode not enabled
    assert ARDUPILOT.role_of("AUTO") == "mission" and PX4.role_of("MISSION") == "mission"
    assert mavutil.mavlink20()


def test_geoframe_waypoints_round_trip():
    from planner.scenario import validate
    from vehicle_io.geodesy import GeoFrame

    geo = GeoFrame.from_scenario(validate({}))
    pts = geo.waypoints([(0.0, 0.0), (0.5, 0.25)], 20.0)
    assert pts[0] == pytest.approx((geo.lat0, geo.lon0, 20.0))
    x, y = geo.from_geodetic(pts[1][0], pts[1][1])
    assert (float(x), float(y)) == pytest.approx((0.5, 0.25), abs=1e-9)


def test_an_item_in_a_deprecated_int_frame_equals_the_same_item_in_its_frame():
    """PX4 reports a waypoint sent in MAV_FRAME_GLOBAL_RELATIVE_ALT (3) as
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (6), the same frame by the MAVLink spec: a mission
    read back from PX4 must equal the one sent (before, it never did, and checking what
    the vehicle holds after a lost ACK always failed there)."""
    sent = waypoint(1, -35.3632, 149.1652, 20.0, acceptance_m=1.0)
    assert sent.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
    back = MissionItem(**{**sent.__dict__, "frame": mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
    assert back == sent and sent == back
    amsl = MissionItem(**{**sent.__dict__, "frame": mavlink.MAV_FRAME_GLOBAL_INT})
    assert amsl != sent  # altitude above sea level, not above home


def test_arducopter_keeps_a_waypoints_delay_alone():
    """AP_Mission (Copter) stores param1 of a NAV_WAYPOINT as whole seconds and drops
    param2..4, so a mission read back from ArduCopter has them at 0; PX4 keeps them."""
    sent = waypoint(1, -35.3632, 149.1652, 20.0, acceptance_m=1.0)
    sent = MissionItem(**{**sent.__dict__, "param1": 2.7, "param4": 90.0})
    kept = as_stored(sent, ARDUPILOT)
    assert (kept.param1, kept.param2, kept.param3, kept.param4) == (2.0, 0.0, 0.0, 0.0)
    assert (kept.lat, kept.lon, kept.alt, kept.frame) == (sent.lat, sent.lon, sent.alt, sent.frame)
    assert as_stored(sent, PX4) == sent
