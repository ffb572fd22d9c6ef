"""Geofence items in-process: a `Fence` to FENCE mission items and back, through the
MAVLink wire encoding; integer parameters both ways; the stub's own judgement of an
uploaded fence and its breach geometry."""

from __future__ import annotations

import pytest

from sim_stub import personality as pm
from sim_stub.geofence import Geofence, validate
from sim_stub.vehicle import MissionItem as StubItem
from vehicle_io.commands import decode_param, encode_param
from vehicle_io.errors import MissionError
from vehicle_io.fence import (
    CIRCLE_EXCLUSION,
    EXCLUSION,
    FENCE,
    INCLUSION,
    Fence,
    fence_from_items,
    fence_items,
)
from vehicle_io.geodesy import GeoFrame
from vehicle_io.items import MissionItem
from vehicle_io.mav import mavlink

pytestmark = pytest.mark.unit

AREA = ((-35.3620, 149.1640), (-35.3620, 149.1670), (-35.3645, 149.1670),
        (-35.3645, 149.1640))  # fmt: skip
NO_FLY = ((-35.3630, 149.1650), (-35.3630, 149.1655), (-35.3635, 149.16525))
FENCE_ABC = Fence(inclusions=(AREA,), exclusions=(NO_FLY,),
                  circles=((-35.36333333, 149.1661234, 12.5),))  # fmt: skip


def wire(items: list[MissionItem]) -> list[MissionItem]:
    """Each item encoded as MISSION_ITEM_INT bytes and decoded again, as a vehicle
    would return it."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for it in items:
        buf = it.to_msg(255, 190).pack(mav)
        out.append(MissionItem.from_msg(mav.decode(bytearray(buf))))
    return out


def test_fence_items_layout():
    items = fence_items(FENCE_ABC)
    assert [it.seq for it in items] == list(range(8))
    assert [it.command for it in items] == [INCLUSION] * 4 + [EXCLUSION] * 3 + [CIRCLE_EXCLUSION]
    assert [it.param1 for it in items] == [4.0] * 4 + [3.0] * 3 + [12.5]
    assert all(it.mission_type == FENCE and it.frame == mavlink.MAV_FRAME_GLOBAL
               and it.alt == 0.0 for it in items)  # fmt: skip
    assert (items[7].x_int, items[7].y_int) == (-353633333, 1491661234)


def test_fence_round_trip_through_the_wire():
    back = fence_from_items(wire(fence_items(FENCE_ABC)))
    assert back == FENCE_ABC
    assert fence_from_items([]) == Fence() and Fence().empty


def test_fence_rounds_to_what_the_wire_carries():
    f = Fence(inclusions=[[(1.000000049, 2.0), (1.0, 2.00000006), (1.1, 2.1)]],
              circles=[(1.0, 2.0, 10.1)])  # fmt: skip
    assert f.inclusions[0][0] == (1.0, 2.0) and f.inclusions[0][1] == (1.0, 2.0000001)
    assert f == fence_from_items(wire(fence_items(f)))


def test_inconsistent_items_are_named():
    items = fence_items(FENCE_ABC)
    with pytest.raises(MissionError, match="fence item 4: a polygon of 3 vertices"):
        fence_from_items(items[:6])  # the exclusion polygon lacks a vertex
    odd = [*items[:7], MissionItem(7, 0, mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT,
                                   lat=-35.36, lon=149.16, mission_type=FENCE)]
    with pytest.raises(MissionError, match="fence item 7: command 5000"):
        fence_from_items(odd)


@pytest.mark.parametrize("bytewise", [False, True])
def test_integer_params_both_encodings(bytewise):
    value, ptype = encode_param(3, integer=True, bytewise=bytewise)
    assert ptype == mavlink.MAV_PARAM_TYPE_INT32
    assert (value == 3.0) is not bytewise  # PX4 sends the int's bytes, a tiny float
    echo = mavlink.MAVLink_param_value_message(b"GF_ACTION", value, ptype, 1, 0)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    echo = mav.decode(bytearray(echo.pack(mav)))
    assert decode_param(echo, bytewise) == 3.0
    assert encode_param(2.5, integer=False, bytewise=bytewise) == (
        2.5, mavlink.MAV_PARAM_TYPE_REAL32)


def stub_items(fence: Fence) -> list[StubItem]:
    return [StubItem(it.seq, it.frame, it.command, 0, 1, it.param1, 0, 0, 0, it.x_int,
                     it.y_int, 0.0, FENCE) for it in fence_items(fence)]  # fmt: skip


def test_stub_judges_a_fence_as_ardupilot_does():
    assert validate(stub_items(FENCE_ABC)) == []
    two = Fence(inclusions=(AREA,), exclusions=(NO_FLY[:2],))
    assert validate(stub_items(two)) == ["Invalid vertex count (2)"]
    flat = Fence(circles=((-35.363, 149.165, 0.0),))
    assert validate(stub_items(flat)) == ["Non-positive circle radius"]
    assert validate(stub_items(FENCE_ABC)[:6]) == ["Incorrect item count"]
    mixed = stub_items(FENCE_ABC)
    mixed[1].command = EXCLUSION
    assert validate(mixed)[0].startswith("Received incorrect vertex type")


def test_stub_breach_geometry():
    geo = GeoFrame(-35.363262, 149.165237, 584.0, (0.0, 1.0), (0.0, 1.0), 200.0)
    f = Geofence(pm.ARDUPILOT, geo)
    assert not f.active  # nothing uploaded, FENCE_ENABLE 0
    f.store(stub_items(FENCE_ABC))
    assert not f.active
    assert f.set_param("FENCE_ENABLE", 1) and f.active
    assert not f.set_param("FENCE_ACTION", 9) and f.action() == pm.RTL  # 9 refused
    # The shapes first, without Copter's default circle round home (FENCE_TYPE 7 & ~2,
    # as `Vehicle.enable_fence` leaves it); the circle below.
    assert f.set_param("FENCE_TYPE", 5)

    def enu(lat, lon):
        x, y = geo.from_geodetic(lat, lon)
        e, n = geo.to_enu(x, y)
        return float(e), float(n)

    assert f.breach(*enu(-35.3625, 149.1645)) is None  # in the area, clear of the zones
    b = f.breach(*enu(-35.36325, 149.16525))  # inside the no-fly triangle
    assert b is not None and b.shape == "exclusion"
    b = f.breach(*enu(-35.36333333, 149.1661234))  # the circle's centre
    assert b is not None and b.shape == "circle" and b.distance_m == pytest.approx(12.5, abs=0.05)
    b = f.breach(*enu(-35.3700, 149.1655))  # south of the area
    assert b is not None and b.shape == "inclusion" and b.distance_m > 500
    home = enu(-35.3630, 149.1650)
    assert f.set_param("FENCE_TYPE", 7)  # the circle round home too: FENCE_RADIUS 150 m
    b = f.breach(*enu(-35.3700, 149.1655), home)
    assert b is not None and b.shape == "home circle" and b.distance_m > 500
    f.set_param("FENCE_TYPE", 3)  # no polygon bit: the uploaded shapes are not checked
    assert f.active  # the circle is
    assert f.breach(*enu(-35.36325, 149.16525), home) is None  # in the no-fly triangle
    assert f.set_param("FENCE_RADIUS", 30)  # the triangle is 36 m from home
    assert f.breach(*enu(-35.36325, 149.16525), home).shape == "home circle"
    f.set_param("FENCE_TYPE", 1)  # the ceiling alone
    assert not f.active
    px4 = Geofence(pm.PX4, geo)
    px4.store(stub_items(FENCE_ABC))
    assert px4.active and px4.action() == pm.LOITER  # GF_ACTION 2, Hold, by default
    assert px4.set_param("GF_ACTION", 0) and not px4.active
    assert not px4.set_param("GF_ACTION", 4)  # flight termination is not simulated
