"""MAVLink protocol details of the stub, checked with a plain pymavlink ground station."""

from __future__ import annotations

import json
import struct
import time

import pytest
from test_stub_clients import ask, expect, gcs, upload

from sim_stub.testing import StubProcess

# Timed waits on a stub at speed-ups of 20 and more: in the foreground lane, beside the
# parallel tiers at the normal priority, where a loaded machine neither starves them
# nor keeps a worker waiting at the suite's end.
pytestmark = [pytest.mark.stub, pytest.mark.foreground]

M = __import__("pymavlink.mavutil", fromlist=["mavlink"]).mavlink


class Item:
    def __init__(self, seq, command, lat, lon, z, frame=3, current=0, p1=0.0, p2=0.0):
        self.seq, self.command, self.x, self.y, self.z = seq, command, lat, lon, z
        self.frame, self.current, self.autocontinue = frame, current, 1
        self.param1, self.param2, self.param3, self.param4 = p1, p2, 0.0, 0.0


def start(*args, **kw) -> StubProcess:
    return StubProcess("--speedup", "20", *args, **kw)


@pytest.fixture
def px4():
    s = start("--personality", "px4")
    yield s
    status, out = s.stop()
    assert status == 0, out


def ids(c, n) -> list[int]:
    c.mav.mission_request_list_send(1, 1, 0)
    count = expect(c, "MISSION_COUNT").count
    out = []
    for seq in range(count):
        c.mav.mission_request_int_send(1, 1, seq, 0)
        out.append(expect(c, "MISSION_ITEM_INT", cond=lambda m, s=seq: m.seq == s).command)
    return out


@pytest.mark.timeout(60)
def test_error_ack_keeps_old_mission_and_geofence(px4):
    lat, lon, _ = px4.home()
    c = gcs(px4.port)
    good = [Item(0, 22, 0, 0, 10, current=1), Item(1, 16, lat + 1e-4, lon, 15),
            Item(2, 19, lat, lon + 1e-4, 15, p1=2)]
    assert upload(c, good) == M.MAV_MISSION_ACCEPTED
    assert ids(c, 3) == [22, 16, 19]
    cases = {
        M.MAV_MISSION_INVALID_PARAM5_X: Item(1, 16, lat + 0.01, lon, 15),  # ~1 km north
        M.MAV_MISSION_INVALID_PARAM6_Y: Item(1, 16, lat, lon - 0.01, 15),  # ~1 km west
        M.MAV_MISSION_INVALID_PARAM7: Item(1, 16, lat, lon, 500),  # above max_altitude_m
        M.MAV_MISSION_UNSUPPORTED: Item(1, 183, 0, 0, 0, frame=2),  # DO_SET_SERVO
        M.MAV_MISSION_UNSUPPORTED_FRAME: Item(1, 16, lat, lon, 15, frame=10),  # terrain
    }
    for result, bad in cases.items():
        assert upload(c, [good[0], bad, good[2]]) == result
        assert ids(c, 3) == [22, 16, 19]  # the previous mission is untouched
    # Too many items, and the rally mission type, are refused outright (fences are
    # served: tests/test_fence.py).
    c.mav.mission_count_send(1, 1, 10_000, 0)
    assert expect(c, "MISSION_ACK").type == M.MAV_MISSION_NO_SPACE
    c.mav.mission_count_send(1, 1, 3, M.MAV_MISSION_TYPE_RALLY)
    ack = expect(c, "MISSION_ACK")
    assert (ack.type, ack.mission_type) == (M.MAV_MISSION_UNSUPPORTED, M.MAV_MISSION_TYPE_RALLY)
    # count = 0 clears.
    c.mav.mission_clear_all_send(1, 1, 0)
    assert expect(c, "MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    assert ids(c, 0) == []


@pytest.mark.timeout(60)
def test_px4_ignores_items_out_of_order_and_rerequests(px4):
    lat, lon, _ = px4.home()
    c = gcs(px4.port)
    items = [Item(0, 16, lat, lon, 10, current=1), Item(1, 16, lat + 1e-4, lon, 10)]
    c.mav.mission_count_send(1, 1, 2, 0)
    # PX4 asks with MISSION_REQUEST until it hears MISSION_ITEM_INT.
    assert expect(c, "MISSION_REQUEST").seq == 0
    it = items[1]  # the wrong one: ignored, no ACK; the request comes again on its timer
    c.mav.mission_item_int_send(1, 1, 1, it.frame, it.command, 0, 1, 0, 0, 0, 0,
                                round(it.x * 1e7), round(it.y * 1e7), it.z, 0)
    m = expect(c, ["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"])
    assert m.get_type() != "MISSION_ACK" and m.seq == 0
    for it in items:
        c.mav.mission_item_int_send(1, 1, it.seq, it.frame, it.command, it.current, 1,
                                    0, 0, 0, 0, round(it.x * 1e7), round(it.y * 1e7), it.z, 0)
        m = expect(c, ["MISSION_REQUEST_INT", "MISSION_ACK"])
    assert m.get_type() == "MISSION_ACK" and m.type == M.MAV_MISSION_ACCEPTED
    # The last item again after the ACK: PX4 assumes its ACK was lost and repeats it.
    c.mav.mission_item_int_send(1, 1, 1, it.frame, it.command, 0, 1, 0, 0, 0, 0,
                                round(it.x * 1e7), round(it.y * 1e7), it.z, 0)
    assert expect(c, "MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    # Silence: re-requests on its own timer, then gives up with a text and no ACK.
    c.mav.mission_count_send(1, 1, 2, 0)
    first = expect(c, "MISSION_REQUEST_INT")
    again = expect(c, "MISSION_REQUEST_INT")
    assert first.seq == again.seq == 0
    text = expect(c, "STATUSTEXT", cond=lambda m: "timeout" in m.text)
    assert text.text == "Operation timeout\t"


@pytest.mark.timeout(60)
def test_commands_unknown_unsupported_and_ack_ids(px4):
    c = gcs(px4.port)
    c.mav.command_long_send(1, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0)  # MAV_CMD_USER_1
    ack = expect(c, "COMMAND_ACK")
    assert (ack.command, ack.result) == (31000, M.MAV_RESULT_UNSUPPORTED)
    assert (ack.target_system, ack.target_component) == (255, 190)
    assert ack.get_srcSystem() == 1 and ack.get_srcComponent() == 1
    c.mav.command_int_send(1, 1, 0, M.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert expect(c, "COMMAND_ACK").result == M.MAV_RESULT_ACCEPTED
    home = expect(c, "HOME_POSITION")
    lat, lon, _ = px4.home()
    assert home.latitude == round(lat * 1e7) and home.longitude == round(lon * 1e7)
    c.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    caps = expect(c, "AUTOPILOT_VERSION").capabilities
    for bit in (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT, M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                M.MAV_PROTOCOL_CAPABILITY_MAVLINK2):
        assert caps & bit
    hb = expect(c, "HEARTBEAT")
    assert (hb.type, hb.autopilot) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4)
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    # PX4 parameters: read, set, echoed.
    c.mav.param_set_send(1, 1, b"NAV_ACC_RAD", 3.5, M.MAV_PARAM_TYPE_REAL32)
    pv = expect(c, "PARAM_VALUE", cond=lambda m: m.param_id == "NAV_ACC_RAD")
    assert pv.param_value == pytest.approx(3.5)


@pytest.mark.timeout(60)
def test_arm_refused_before_gps_fix():
    s = start("--gps-delay", "1e9")
    try:
        c = gcs(s.port)
        ask(c, M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT)
        c.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)  # GUIDED
        assert expect(c, "COMMAND_ACK").result == M.MAV_RESULT_ACCEPTED
        st = expect(c, "SYS_STATUS")
        assert not st.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS
        assert not st.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
        assert expect(c, "GPS_RAW_INT").fix_type < M.GPS_FIX_TYPE_3D_FIX
        c.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        seen = {}
        while len(seen) < 2:
            m = expect(c, ["COMMAND_ACK", "STATUSTEXT"])
            seen[m.get_type()] = m
        assert seen["COMMAND_ACK"].result == M.MAV_RESULT_FAILED
        assert seen["STATUSTEXT"].text == "Arm: GPS 1: Bad fix"  # ArduCopter's words
        assert not expect(c, "HEARTBEAT").base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    finally:
        status, _ = s.stop()
    assert status == 0


@pytest.mark.timeout(60)
def test_garbage_is_counted_not_fatal():
    s = start()
    try:
        c = gcs(s.port)
        sock = c.port
        sock.sendto(b"\x00hello, not mavlink\xff" * 5, ("127.0.0.1", s.port))
        ping = M.MAVLink_param_request_read_message(1, 1, b"WPNAV_SPEED", -1).pack(c.mav)
        bad_crc = bytearray(ping)
        bad_crc[-1] ^= 0xFF
        sock.sendto(bytes(bad_crc), ("127.0.0.1", s.port))
        # A well-formed MAVLink 2 frame with a message id nobody defines.
        payload = b"\x01\x02\x03"
        header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 255, 190,
                             0xBEEF, 0x7F)
        sock.sendto(header + payload + b"\x00\x00", ("127.0.0.1", s.port))
        c.mav.param_request_read_send(1, 1, b"WPNAV_SPEED", -1)
        assert expect(c, "PARAM_VALUE").param_id == "WPNAV_SPEED"  # still serving
    finally:
        status, out = s.stop()
    assert status == 0, out
    link = next(ln for ln in out.splitlines() if ln.startswith("vehicle 1 link"))
    counts = dict(kv.split("=") for kv in link.split()[3:])
    assert int(counts["bad_bytes"]) > 0
    assert int(counts["crc_errors"]) >= 1
    assert int(counts["unknown_ids"]) >= 1


def replies(c, n: int) -> int:
    for _ in range(n):
        c.mav.param_request_read_send(1, 1, b"WPNAV_SPEED", -1)
    got = 0
    while c.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.5) is not None:
        got += 1
    return got


@pytest.mark.timeout(60)
def test_loss_and_latency_flags():
    s = start("--loss", "0.5", "--seed", "3")
    try:
        c = gcs(s.port)
        got = replies(c, 200)
    finally:
        status, out = s.stop()
    assert status == 0
    assert 10 < got < 110  # 0.5 each way: about a quarter come back
    assert "dropped_rx=0 " not in out and "dropped_tx=0 " not in out
    s = start("--latency", "150")
    try:
        c = gcs(s.port)
        while c.recv_match(blocking=False) is not None:
            pass
        t0 = time.monotonic()
        c.mav.param_request_read_send(1, 1, b"WPNAV_SPEED", -1)
        expect(c, "PARAM_VALUE")
        rtt = time.monotonic() - t0
    finally:
        status, _ = s.stop()
    assert status == 0
    assert rtt >= 0.3  # 150 ms each way is a lower bound, whatever the machine's speed


def echoes(c, n: int) -> list[int]:
    """Send n TIMESYNC requests numbered 1..n; the ts1 of each answer, in arrival order."""
    while c.recv_match(blocking=False) is not None:
        pass
    for i in range(1, n + 1):
        c.mav.timesync_send(0, i)
        time.sleep(0.002)
    got = []
    while (m := c.recv_match(type="TIMESYNC", blocking=True, timeout=1.0)) is not None:
        got.append(m.ts1)
    return got


def inversions(seq: list[int]) -> int:
    return sum(a > b for a, b in zip(seq, seq[1:], strict=False))


@pytest.mark.timeout(60)
def test_jitter_reorders_and_duplicate_repeats():
    clean = start()
    try:
        plain = echoes(gcs(clean.port), 150)
    finally:
        status, _ = clean.stop()
    assert status == 0
    assert plain == list(range(1, 151))  # the control: in order, once each
    s = start("--jitter", "80", "--duplicate", "0.2", "--seed", "5")
    try:
        got = echoes(gcs(s.port), 150)
    finally:
        status, out = s.stop()
    assert status == 0
    assert set(got) <= set(range(1, 151))
    assert inversions(got) > 10  # answers overtook each other
    twice = [i for i in set(got) if got.count(i) > 1]
    assert len(twice) > 5  # some requests or answers were delivered twice
    link = next(ln for ln in out.splitlines() if ln.startswith("vehicle 1 link"))
    counts = dict(kv.split("=") for kv in link.split()[3:])
    assert int(counts["duplicated_rx"]) > 0 and int(counts["duplicated_tx"]) > 0


def reading_times(c, n: int) -> list[int]:
    return [expect(c, "NAMED_VALUE_FLOAT").time_boot_ms for _ in range(n)]


@pytest.mark.timeout(60)
def test_sensor_rate_from_scenario(tmp_path):
    cfg = tmp_path / "sensor.toml"
    cfg.write_text("[vehicle]\nsensor_rate_hz = 5\n")
    s = StubProcess("--config", str(cfg), "--speedup", "1")
    try:
        times = reading_times(gcs(s.port), 12)
    finally:
        status, _ = s.stop()
    assert status == 0
    gaps = sorted(b - a for a, b in zip(times, times[1:], strict=False))
    assert 150 <= gaps[len(gaps) // 2] <= 260  # 5 Hz of vehicle time
    # --sensor-rate overrides the scenario; 0 leaves only the readings at waypoints.
    s = StubProcess("--config", str(cfg), "--speedup", "1", "--sensor-rate", "0")
    try:
        c = gcs(s.port)
        assert c.recv_match(type="HEARTBEAT", blocking=True, timeout=3) is not None
        assert c.recv_match(type="NAMED_VALUE_FLOAT", blocking=True, timeout=2) is None
    finally:
        status, _ = s.stop()
    assert status == 0


@pytest.mark.timeout(90)
def test_reading_before_reached_and_truth_log(tmp_path):
    log = tmp_path / "truth.jsonl"
    s = start("--truth-log", str(log))
    try:
        lat, lon, _ = s.home()
        c = gcs(s.port)
        ask(c, M.MAVLINK_MSG_ID_GPS_RAW_INT, M.MAVLINK_MSG_ID_MISSION_CURRENT)
        expect(c, "GPS_RAW_INT", cond=lambda m: m.fix_type >= 3)
        items = [Item(0, 16, lat, lon, 584, frame=0, current=1), Item(1, 22, 0, 0, 10),
                 Item(2, 16, lat + 2e-4, lon, 10), Item(3, 16, lat + 2e-4, lon + 2e-4, 10)]
        assert upload(c, items) == M.MAV_MISSION_ACCEPTED
        c.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert expect(c, "COMMAND_ACK").result == M.MAV_RESULT_ACCEPTED
        c.mav.command_long_send(1, 1, M.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0)
        assert expect(c, "COMMAND_ACK").result == M.MAV_RESULT_ACCEPTED
        order = []
        while not order or order[-1] != ("REACHED", 3):
            m = expect(c, ["NAMED_VALUE_FLOAT", "MISSION_ITEM_REACHED"])
            order.append(("REACHED", m.seq) if m.get_type() == "MISSION_ITEM_REACHED"
                         else ("FIELD", m.name))
        reached = [i for i, o in enumerate(order) if o[0] == "REACHED"]
        assert [order[i][1] for i in reached] == [1, 2, 3]
        assert all(order[i - 1] == ("FIELD", "FIELD") for i in reached)
        cur = expect(c, "MISSION_CURRENT", cond=lambda m: m.mission_state == 5)
        assert cur.total == 3  # ArduPilot does not count home
    finally:
        status, _ = s.stop()
    assert status == 0
    rows = [json.loads(ln) for ln in log.read_text().splitlines()]
    events = [r for r in rows if r.get("event") == "reached"]
    assert [e["seq"] for e in events] == [1, 2, 3]
    track = [r for r in rows if "event" not in r]
    assert len(track) > 10 and all(0 <= r["x"] <= 1.2 and 0 <= r["y"] <= 1.2 for r in track)
