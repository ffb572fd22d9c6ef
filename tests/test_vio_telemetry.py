"""Telemetry state from real (packed and parsed) MAVLink messages; link opening errors."""

from __future__ import annotations

import socket

import pytest

from vehicle_io.autopilot import ARDUPILOT, PX4
from vehicle_io.client import Vehicle
from vehicle_io.errors import VehicleIOError
from vehicle_io.mav import mavlink
from vehicle_io.telemetry import (
    ArmedChanged,
    ModeChanged,
    Reached,
    Rebooted,
    SensorReading,
    Telemetry,
)

pytestmark = pytest.mark.unit


class Wire:
    """Packs messages as system `sysid` would send them and parses them back."""

    def __init__(self, sysid: int = 1, compid: int = 1) -> None:
        self.tx = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.rx = mavlink.MAVLink(None)

    def __call__(self, msg):
        return self.rx.decode(bytearray(msg.pack(self.tx)))


def heartbeat(custom_mode: int, armed: bool):
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, custom_mode,
        mavlink.MAV_STATE_ACTIVE, 3,
    )  # fmt: skip


def nvf(t_ms: int, name: bytes, value: float):
    return mavlink.MAVLink_named_value_float_message(t_ms, name, value)


def test_heartbeat_gives_mode_and_armed_events():
    wire, t = Wire(), Telemetry(1, ARDUPILOT, "FIELD")
    ev = t.update(wire(heartbeat(4, armed=False)), now=1.0)
    assert ArmedChanged(False, 1.0) in ev and ModeChanged("GUIDED", 1.0) in ev
    assert t.update(wire(heartbeat(4, armed=False)), now=2.0) == []  # no change, no event
    ev = t.update(wire(heartbeat(3, armed=True)), now=3.0)
    assert t.armed and t.mode == "AUTO" and t.mode_role == "mission" and len(ev) == 2
    assert t.last_heartbeat == 3.0 and t.heartbeat_age(now=4.5) == pytest.approx(1.5)


def test_px4_mode_decoding():
    wire, t = Wire(), Telemetry(1, PX4, None)
    t.update(wire(heartbeat((4 << 16) | (4 << 24), armed=True)))
    assert t.mode == "MISSION" and t.mode_role == "mission"


def test_other_systems_and_other_sensors_are_ignored():
    t = Telemetry(1, ARDUPILOT, "FIELD")
    assert t.update(Wire(sysid=2)(heartbeat(3, True))) == []
    assert t.armed is None
    assert t.update(Wire()(nvf(10, b"OTHER", 1.0))) == []
    assert t.last_reading is None


def test_reached_is_paired_with_the_reading_before_it():
    wire, t = Wire(), Telemetry(1, ARDUPILOT, "FIELD")
    t.update(wire(mavlink.MAVLink_global_position_int_message(
        1000, -353632620, 1491652370, 604_000, 20_000, 0, 0, 0, 0)), now=1.0)  # fmt: skip
    (r1,) = t.update(wire(nvf(1100, b"FIELD", 0.5)), now=1.1)
    (reached,) = t.update(wire(mavlink.MAVLink_mission_item_reached_message(1)), now=1.2)
    assert isinstance(r1, SensorReading) and r1.value == 0.5 and r1.time_boot_ms == 1100
    assert isinstance(reached, Reached) and reached.seq == 1 and reached.reading == r1
    assert reached.position.lat == pytest.approx(-35.363262) and reached.position.rel_alt == 20.0
    assert t.pop_reached() == reached and t.pop_reached() is None
    assert t.reading_before(1.15) == r1 and t.reading_before(1.05) is None


def test_long_sensor_names_match_truncated():
    # NAMED_VALUE_FLOAT.name is char[10]
    wire, t = Wire(), Telemetry(1, ARDUPILOT, "RADIATION_CPM")
    assert t.update(wire(nvf(5, b"RADIATION_", 2.0)))


def test_reboot_is_detected_from_time_boot_ms():
    wire, t = Wire(), Telemetry(1, ARDUPILOT, "FIELD")
    t.update(wire(nvf(600_000, b"FIELD", 0.0)))
    ev = t.update(wire(nvf(1_000, b"FIELD", 0.0)))
    assert any(isinstance(e, Rebooted) for e in ev)
    assert not any(isinstance(e, Rebooted) for e in t.update(wire(nvf(900, b"FIELD", 0.0))))


def test_mission_current_and_landed_state():
    wire, t = Wire(), Telemetry(1, PX4, None)
    t.update(wire(mavlink.MAVLink_mission_current_message(2, 5, 3, 0)))
    assert (t.mission_seq, t.mission_total, t.mission_state) == (2, 5, 3)
    t.update(wire(mavlink.MAVLink_extended_sys_state_message(0, 2)))
    assert t.in_air


def test_unreachable_tcp_and_busy_udp_ports_are_one_line_errors():
    with pytest.raises(VehicleIOError, match=r"^cannot open tcp:127\.0\.0\.1:1: .*refused"):
        Vehicle.connect("tcp:127.0.0.1:1", 1, 1)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        with pytest.raises(VehicleIOError, match="in use"):
            Vehicle.connect(f"udpin:127.0.0.1:{port}", 1, 1)


def statustext(text: str, chunk_id: int = 0, seq: int = 0):
    return mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_CRITICAL, text.encode(),
                                              chunk_id, seq)


def test_prearm_texts_of_both_autopilots_are_kept_whole():
    """ArduPilot answers an arming command with one "Arm: ..." text per failing check;
    PX4 sends "Arming denied: ..." in two chunks of one id (as PX4 1.16 SITL does)."""
    wire, t = Wire(), Telemetry(1, PX4, "FIELD")
    assert t.update(wire(statustext("Arm: GPS 1: Bad fix")), now=1.0)[0].text == \
        "Arm: GPS 1: Bad fix"
    first = "Arming denied: Resolve system health failures firs"
    assert len(first) == 50  # a full chunk: more follow
    assert t.update(wire(statustext(first, chunk_id=7, seq=0)), now=2.0) == []
    assert t.last_prearm == "Arm: GPS 1: Bad fix"
    (ev,) = t.update(wire(statustext("t\t", chunk_id=7, seq=1)), now=2.1)
    assert ev.text == "Arming denied: Resolve system health failures first"
    assert t.last_prearm == ev.text
    # Other texts are events, not pre-arm reasons.
    t.update(wire(statustext("EKF3 IMU0 is using GPS")), now=3.0)
    assert t.last_prearm == ev.text
