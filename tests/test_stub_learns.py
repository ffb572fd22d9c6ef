"""What the stub learnt from ArduCopter 4.7 and PX4 1.16 SITL (docs/sitl-behaviours.md),
each behaviour checked on a real stub process with a plain pymavlink ground station, so
that CI without SITL covers it.
"""

from __future__ import annotations

import time

import pytest
from test_stub_clients import ask, expect, gcs, mavutil

from sim_stub.testing import StubProcess

# Timed waits on a stub at speed-ups of 20 and more: in the foreground lane, beside the
# parallel tiers at the normal priority, where a loaded machine neither starves them
# nor keeps a worker waiting at the suite's end.
pytestmark = [pytest.mark.stub, pytest.mark.foreground]

M = mavutil.mavlink
GPI = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
TELEMETRY = {"SYS_STATUS", "GPS_RAW_INT", "GLOBAL_POSITION_INT", "ATTITUDE",
             "EXTENDED_SYS_STATE", "BATTERY_STATUS", "MISSION_CURRENT", "SYSTEM_TIME"}
GUIDED, AUTO = 4, 3  # ArduCopter custom modes


def stub(personality: str = "ardupilot", *args: str, speedup: float = 20) -> StubProcess:
    return StubProcess("--speedup", str(speedup), "--personality", personality, *args)


def stopped(s: StubProcess) -> None:
    status, out = s.stop()
    assert status == 0, out


def collect(c, seconds: float) -> list:
    """Every message received during `seconds` of wall time."""
    out, end = [], time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        m = c.recv_match(blocking=True, timeout=left)
        if m is not None and m.get_type() != "BAD_DATA":
            out.append(m)
    return out


def kinds(msgs) -> set[str]:
    return {m.get_type() for m in msgs}


def drain(c) -> None:
    while c.recv_match(blocking=False) is not None:
        pass


def command(c, cmd: int, *params: float) -> int:
    """COMMAND_LONG to system 1; the result of its COMMAND_ACK."""
    p = [*params, *[0.0] * (7 - len(params))]
    c.mav.command_long_send(1, 1, cmd, 0, *p)
    return expect(c, "COMMAND_ACK", cond=lambda m: m.command == cmd).result


def texts_until_ack(c, cmd: int, *params: float) -> tuple[int, list[str]]:
    """Send a command; its result and the STATUSTEXTs that came with it."""
    drain(c)
    p = [*params, *[0.0] * (7 - len(params))]
    c.mav.command_long_send(1, 1, cmd, 0, *p)
    texts = []
    while True:
        m = expect(c, ["COMMAND_ACK", "STATUSTEXT"])
        if m.get_type() == "STATUSTEXT":
            texts.append(m.text)
        elif m.command == cmd:
            break
    texts += [m.text for m in collect(c, 0.2) if m.get_type() == "STATUSTEXT"]
    return m.result, texts


def guided(c) -> None:
    assert command(c, M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == M.MAV_RESULT_ACCEPTED


def item(seq: int, lat: float, lon: float, z: float = 10.0, cmd: int = 16, frame: int = 3):
    return (seq, frame, cmd, lat, lon, z)


def send_item(c, it, current: int = 0) -> None:
    seq, frame, cmd, lat, lon, z = it
    c.mav.mission_item_int_send(1, 1, seq, frame, cmd, current, 1, 0, 0, 0, 0,
                                round(lat * 1e7), round(lon * 1e7), z, 0)


def serve(c, items, current: int = -1) -> int:
    """Answer each item request until the MISSION_ACK; its type."""
    by_seq = {it[0]: it for it in items}
    while True:
        m = expect(c, ["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"])
        if m.get_type() == "MISSION_ACK":
            return m.type
        send_item(c, by_seq[m.seq], current=int(m.seq == current))


def send_upload(c, items, start: tuple[int, int] | None = None, current: int = -1) -> int:
    """MISSION_COUNT (or WRITE_PARTIAL_LIST over `start`), then each requested item;
    the MISSION_ACK's type."""
    if start is None:
        c.mav.mission_count_send(1, 1, len(items), 0)
    else:
        c.mav.mission_write_partial_list_send(1, 1, *start, 0)
    return serve(c, items, current)


def download(c) -> list[tuple[int, int, int]]:
    """(seq, command, lat degE7) of each stored item."""
    c.mav.mission_request_list_send(1, 1, 0)
    n = expect(c, "MISSION_COUNT").count
    out = []
    for seq in range(n):
        c.mav.mission_request_int_send(1, 1, seq, 0)
        m = expect(c, "MISSION_ITEM_INT", cond=lambda m, s=seq: m.seq == s)
        out.append((m.seq, m.command, m.x))
    c.mav.mission_ack_send(1, 1, 0, 0)
    return out


def square(s: StubProcess, n: int = 3, d: float = 2e-4):
    """Home (ArduPilot's item 0), then n waypoints about 20 m apart."""
    lat, lon, _ = s.home()
    corners = [(d, 0), (d, d), (0, d), (0, 0)]
    return [item(0, lat, lon, 0, frame=0),
            *(item(i + 1, lat + corners[i % 4][0], lon + corners[i % 4][1]) for i in range(n))]


def arm(c) -> None:
    for _ in range(100):  # through the pre-arm checks of the first simulated seconds
        if command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED:
            return
        time.sleep(0.1)
    raise AssertionError("never armable")


def fly(c, s: StubProcess) -> None:
    """GUIDED, arm, take off to 10 m; as the planner does on ArduPilot."""
    guided(c)
    arm(c)
    assert command(c, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_ACCEPTED
    expect(c, "GLOBAL_POSITION_INT", timeout=20, cond=lambda m: m.relative_alt > 9500)


# ---- streams ------------------------------------------------------------------------


@pytest.mark.timeout(60)
def test_ardupilot_sends_only_what_a_link_asked_for():
    s = stub()
    try:
        c = gcs(s.port)
        unasked = kinds(collect(c, 1.5))  # 30 s of vehicle time
        assert "HEARTBEAT" in unasked and not unasked & TELEMETRY
        assert unasked <= {"HEARTBEAT", "STATUSTEXT", "HOME_POSITION", "NAMED_VALUE_FLOAT"}
        # One message: on with SET_MESSAGE_INTERVAL, off with -1.
        ask(c, GPI)
        assert kinds(collect(c, 1.5)) & TELEMETRY == {"GLOBAL_POSITION_INT"}
        assert command(c, M.MAV_CMD_SET_MESSAGE_INTERVAL, GPI, -1) == M.MAV_RESULT_ACCEPTED
        drain(c)
        assert not kinds(collect(c, 1.5)) & TELEMETRY
        # A group (ArduPilot's SRn_ streams): REQUEST_DATA_STREAM, also as MAVProxy sends it.
        c.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTENDED_STATUS, 4, 1)
        assert kinds(collect(c, 1.5)) & TELEMETRY == {"SYS_STATUS", "GPS_RAW_INT",
                                                      "MISSION_CURRENT"}
        # Interval 0 is the message's default: its group's rate, here 4 Hz, else off.
        ask(c, M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, hz=1)
        assert command(c, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SYS_STATUS, 0) == 0
        assert command(c, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
                       0) == M.MAV_RESULT_ACCEPTED
        drain(c)
        assert kinds(collect(c, 1.5)) & TELEMETRY == {"SYS_STATUS", "GPS_RAW_INT",
                                                      "MISSION_CURRENT"}
        # Stopping a group overrides its messages' intervals, and only theirs.
        ask(c, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLINK_MSG_ID_SYS_STATUS)
        c.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 0, 0)
        time.sleep(0.2)
        drain(c)
        assert kinds(collect(c, 1.5)) & TELEMETRY == {"EXTENDED_SYS_STATE"}
        # The field sensor is a script's, not a stream of the autopilot's.
        result, texts = texts_until_ack(c, M.MAV_CMD_SET_MESSAGE_INTERVAL, 251, 1e5)
        assert result == M.MAV_RESULT_DENIED
        assert "No ap_message for mavlink id (251)" in texts
        assert command(c, M.MAV_CMD_REQUEST_MESSAGE, 251) == M.MAV_RESULT_FAILED
        # A reboot forgets every request.
        assert command(c, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == M.MAV_RESULT_ACCEPTED
        time.sleep(0.2)
        drain(c)
        assert not kinds(collect(c, 1.5)) & TELEMETRY
    finally:
        stopped(s)


@pytest.mark.timeout(60)
def test_px4_streams_unasked():
    s = stub("px4")
    try:
        got = collect(gcs(s.port), 4.0)
        assert kinds(got) >= TELEMETRY
        homes = [m for m in got if m.get_type() == "HOME_POSITION"]
        assert len(homes) >= 2  # streamed, not sent once
    finally:
        stopped(s)


# ---- pre-arm checks -----------------------------------------------------------------


@pytest.mark.timeout(60)
def test_ardupilot_arms_only_after_fix_home_and_position():
    """GUIDED needs a position: refused (FAILED) with ArduCopter's own texts, stage by
    stage, until the checks pass, which the SYS_STATUS PREARM_CHECK bit shows too."""
    s = stub("ardupilot", "--gps-delay", "8", "--home-delay", "8", "--prearm-delay", "8",
             speedup=4)
    try:
        c = gcs(s.port)
        ask(c, M.MAVLINK_MSG_ID_SYS_STATUS, hz=10)
        guided(c)
        stages = ["Arm: GPS 1: Bad fix", "Arm: AHRS: waiting for home",
                  "Arm: Need Position Estimate"]
        seen, prearm_bits = [], []
        for _ in range(200):
            result, texts = texts_until_ack(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            st = c.recv_match(type="SYS_STATUS", blocking=True, timeout=1)
            if result == M.MAV_RESULT_ACCEPTED:
                assert "Arming motors" in texts
                break
            assert result == M.MAV_RESULT_FAILED and len(texts) == 1 and texts[0] in stages
            if not seen or seen[-1] != texts[0]:
                seen.append(texts[0])
            prearm_bits.append(st.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK)
        assert seen == sorted(seen, key=stages.index)  # never back to an earlier stage
        assert seen[-1] == stages[-1] and len(seen) >= 2
        assert not any(prearm_bits[:-1])  # the last may be from after the checks passed
        st = expect(c, "SYS_STATUS")
        assert st.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
        assert st.onboard_control_sensors_present & M.MAV_SYS_STATUS_PREARM_CHECK
    finally:
        stopped(s)


@pytest.mark.timeout(60)
def test_ardupilot_prearm_texts_every_30_s_and_stabilize_needs_no_gps():
    s = stub("ardupilot", "--prearm-delay", "1e9", speedup=50)
    try:
        c = gcs(s.port)
        guided(c)
        first = expect(c, "STATUSTEXT", cond=lambda m: m.text.startswith("PreArm:"))
        assert first.text == "PreArm: Need Position Estimate"
        assert first.severity == M.MAV_SEVERITY_CRITICAL
        expect(c, "STATUSTEXT", cond=lambda m: m.text.startswith("PreArm:"))  # 30 s later
        # STABILIZE checks no position: it arms at once.
        assert command(c, M.MAV_CMD_DO_SET_MODE, 1, 0) == M.MAV_RESULT_ACCEPTED
        assert command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    finally:
        stopped(s)


@pytest.mark.timeout(60)
def test_px4_refuses_to_arm_until_healthy():
    s = stub("px4", "--prearm-delay", "1e9", speedup=20)
    try:
        c = gcs(s.port)
        assert expect(c, "HEARTBEAT").system_status == M.MAV_STATE_UNINIT
        st = expect(c, "SYS_STATUS")
        assert not st.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
        drain(c)
        c.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        chunks = [expect(c, "STATUSTEXT"), expect(c, "STATUSTEXT")]
        assert expect(c, "COMMAND_ACK").result == M.MAV_RESULT_TEMPORARILY_REJECTED
        # 52 bytes: two chunks of one text, as PX4 sends it (tab included).
        assert chunks[0].id == chunks[1].id != 0
        assert [m.chunk_seq for m in chunks] == [0, 1]
        assert "".join(m.text for m in chunks) == \
            "Arming denied: Resolve system health failures first\t"
    finally:
        stopped(s)
    s = stub("px4", speedup=20)
    try:
        c = gcs(s.port)
        expect(c, "HEARTBEAT", cond=lambda m: m.system_status == M.MAV_STATE_STANDBY)
        st = expect(c, "SYS_STATUS")
        assert st.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
        assert not st.onboard_control_sensors_present & M.MAV_SYS_STATUS_PREARM_CHECK
        result, texts = texts_until_ack(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert result == M.MAV_RESULT_ACCEPTED and texts[0] == "Armed by external command\t"
    finally:
        stopped(s)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("personality, text", [
    ("ardupilot", "Disarming motors"), ("px4", "Disarmed by auto preflight disarming\t")])
def test_disarms_when_armed_without_taking_off(personality, text):
    s = stub(personality, speedup=10)
    try:
        c = gcs(s.port)
        arm(c)
        assert expect(c, "STATUSTEXT", cond=lambda m: "isarm" in m.text).text == text
        assert not expect(c, "HEARTBEAT").base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        # One that takes off stays armed.
        ask(c, GPI)
        if personality == "ardupilot":
            fly(c, s)
        else:
            arm(c)
            assert command(c, M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_ACCEPTED
        drain(c)
        assert not [m for m in collect(c, 2.0) if m.get_type() == "STATUSTEXT"
                    and "isarm" in m.text]  # 20 s of vehicle time
        assert expect(c, "HEARTBEAT").base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    finally:
        stopped(s)


# ---- home -----------------------------------------------------------------------------


@pytest.mark.timeout(60)
def test_ardupilot_home_once_when_set_then_on_request():
    s = stub("ardupilot", "--home-delay", "30", speedup=10)
    try:
        c = gcs(s.port)
        # Before home: a request is accepted and answered with nothing; GET_HOME fails.
        assert command(c, M.MAV_CMD_REQUEST_MESSAGE, 242) == M.MAV_RESULT_ACCEPTED
        assert command(c, M.MAV_CMD_GET_HOME_POSITION) == M.MAV_RESULT_FAILED
        got = collect(c, 6.0)  # home is set 32 s of vehicle time after the start
        homes = [m for m in got if m.get_type() == "HOME_POSITION"]
        assert len(homes) == 1
        lat, lon, _ = s.home()
        assert (homes[0].latitude, homes[0].longitude) == (round(lat * 1e7), round(lon * 1e7))
        for cmd, p1 in ((M.MAV_CMD_REQUEST_MESSAGE, 242), (M.MAV_CMD_GET_HOME_POSITION, 0)):
            drain(c)
            assert command(c, cmd, p1) == M.MAV_RESULT_ACCEPTED
            expect(c, "HOME_POSITION", timeout=2)
        # Arming sets home again where the vehicle stands, and says so.
        guided(c)
        drain(c)
        arm(c)
        expect(c, "HOME_POSITION", timeout=2)
    finally:
        stopped(s)


# ---- reboot ---------------------------------------------------------------------------


@pytest.mark.timeout(60)
def test_reboot_while_armed():
    """ArduPilot reboots armed only with param6 = 20190226; PX4 never while armed."""
    s = stub("ardupilot", speedup=2)
    try:
        c = gcs(s.port)
        ask(c, GPI)
        arm(c)  # STABILIZE: no position needed
        assert command(c, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == M.MAV_RESULT_FAILED
        before = expect(c, "GLOBAL_POSITION_INT").time_boot_ms
        result, texts = texts_until_ack(c, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
                                        1, 0, 0, 0, 0, 20190226)
        assert result == M.MAV_RESULT_ACCEPTED and "Rebooting" in texts
        ask(c, GPI)  # asked again: the reboot forgot it
        assert expect(c, "GLOBAL_POSITION_INT").time_boot_ms < before  # a new boot clock
    finally:
        stopped(s)
    s = stub("px4", speedup=2)
    try:
        c = gcs(s.port)
        arm(c)
        assert command(c, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1, 0, 0, 0, 0,
                       20190226) == M.MAV_RESULT_DENIED
    finally:
        stopped(s)


# ---- missions -------------------------------------------------------------------------


@pytest.mark.timeout(90)
def test_ardupilot_mission_current_and_set_current():
    s = stub("ardupilot", speedup=10)
    try:
        c = gcs(s.port)
        ask(c, M.MAVLINK_MSG_ID_MISSION_CURRENT, GPI)
        m = expect(c, "MISSION_CURRENT")
        assert (m.seq, m.total, m.mission_state) == (0, 0, M.MISSION_STATE_NO_MISSION)
        items = square(s)
        assert send_upload(c, items) == M.MAV_MISSION_ACCEPTED
        drain(c)
        m = expect(c, "MISSION_CURRENT")  # home is not counted; nothing loaded yet
        assert (m.seq, m.total, m.mission_state) == (0, 3, M.MISSION_STATE_NOT_STARTED)
        assert command(c, M.MAV_CMD_DO_SET_MISSION_CURRENT, 9) == M.MAV_RESULT_DENIED
        assert command(c, M.MAV_CMD_DO_SET_MISSION_CURRENT, 2) == M.MAV_RESULT_ACCEPTED
        assert expect(c, "MISSION_CURRENT").seq == 2  # volunteered with the ACK
        fly(c, s)
        assert command(c, M.MAV_CMD_DO_SET_MODE, 129, AUTO) == M.MAV_RESULT_ACCEPTED
        first = expect(c, "MISSION_ITEM_REACHED", timeout=20)
        assert first.seq == 2  # the mission resumed where it was set
        assert expect(c, "STATUSTEXT").text == "Reached command #2"
        m = expect(c, "MISSION_CURRENT", timeout=20, cond=lambda m: m.mission_state == 5)
        assert (m.seq, m.mission_mode) == (3, 1)
        # A completed mission stays complete through an upload; a new current item
        # waits, stopped, for MISSION_START.
        assert send_upload(c, items) == M.MAV_MISSION_ACCEPTED
        drain(c)
        assert expect(c, "MISSION_CURRENT").mission_state == M.MISSION_STATE_COMPLETE
        assert command(c, M.MAV_CMD_DO_SET_MISSION_CURRENT, 1) == M.MAV_RESULT_ACCEPTED
        drain(c)
        assert expect(c, "MISSION_CURRENT").mission_state == M.MISSION_STATE_NOT_STARTED
        assert "MISSION_ITEM_REACHED" not in kinds(collect(c, 1.5))
        assert command(c, M.MAV_CMD_MISSION_START) == M.MAV_RESULT_ACCEPTED
        assert expect(c, "MISSION_ITEM_REACHED", timeout=20).seq == 1
        # Another mode stops the mission (NOT_STARTED: ArduPilot never says PAUSED).
        guided(c)
        drain(c)
        assert expect(c, "MISSION_CURRENT").mission_state == M.MISSION_STATE_NOT_STARTED
        # DO_SET_MISSION_CURRENT with param2 = 1 resets and runs a completed mission.
        assert command(c, M.MAV_CMD_DO_SET_MODE, 129, AUTO) == M.MAV_RESULT_ACCEPTED
        expect(c, "MISSION_CURRENT", timeout=20, cond=lambda m: m.mission_state == 5)
        assert command(c, M.MAV_CMD_DO_SET_MISSION_CURRENT, 2, 1) == M.MAV_RESULT_ACCEPTED
        assert expect(c, "MISSION_ITEM_REACHED", timeout=20).seq == 2
    finally:
        stopped(s)


@pytest.mark.timeout(60)
def test_ardupilot_stores_items_as_they_arrive():
    s = stub("ardupilot", speedup=10)
    try:
        c = gcs(s.port)
        old = square(s, 4)
        assert send_upload(c, old) == M.MAV_MISSION_ACCEPTED
        lat, lon, _ = s.home()
        new = [old[0], item(1, lat + 1e-4, lon), item(2, lat + 1e-4, lon, cmd=183),  # servo
               item(3, lat, lon), item(4, lat, lon)]
        assert send_upload(c, new) == M.MAV_MISSION_UNSUPPORTED
        # Item 1 is the new one, items 2 on the old ones: nothing was rolled back.
        assert [x for _, _, x in download(c)][1:] == [round(it[3] * 1e7)
                                                      for it in (new[1], *old[2:])]
        # MISSION_COUNT truncates at once, before any item arrives.
        c.mav.mission_count_send(1, 1, 3, 0)
        assert expect(c, "MISSION_REQUEST").seq == 0
        send_item(c, old[2])  # out of sequence: refused, the upload goes on
        assert expect(c, "MISSION_ACK").type == M.MAV_MISSION_INVALID_SEQUENCE
        c.mav.mission_request_list_send(1, 1, 0)  # no reading while writing
        assert expect(c, "MISSION_ACK").type == M.MAV_MISSION_DENIED
        send_item(c, old[0])
        assert serve(c, old[:3]) == M.MAV_MISSION_ACCEPTED
        assert len(download(c)) == 3
        send_item(c, old[2])  # no upload running: an error, not a repeated ACK
        assert expect(c, "MISSION_ACK").type == M.MAV_MISSION_ERROR
    finally:
        stopped(s)


@pytest.mark.timeout(60)
def test_ardupilot_partial_writes():
    """MISSION_WRITE_PARTIAL_LIST as MissionItemProtocol.cpp handles it: start <= end <=
    item count, items replaced in place or appended after the last; PX4 ignores it."""
    s = stub("ardupilot", speedup=10)
    try:
        c = gcs(s.port)
        items = square(s, 3)
        assert send_upload(c, items) == M.MAV_MISSION_ACCEPTED
        for bad in ((5, 5), (3, 2)):
            drain(c)
            c.mav.mission_write_partial_list_send(1, 1, *bad, 0)
            expect(c, "STATUSTEXT", cond=lambda m: m.text == "Flight plan update rejected")
            assert expect(c, "MISSION_ACK").type == M.MAV_MISSION_ERROR
        lat, lon, _ = s.home()
        moved = item(2, lat + 3e-4, lon)
        assert send_upload(c, [moved], start=(2, 2)) == M.MAV_MISSION_ACCEPTED
        appended = item(4, lat, lon)
        assert send_upload(c, [appended], start=(4, 4)) == M.MAV_MISSION_ACCEPTED
        down = download(c)
        assert [x for _, _, x in down][2:] == [round((lat + 3e-4) * 1e7), round(items[3][3] * 1e7),
                                               round(lat * 1e7)]
    finally:
        stopped(s)
    s = stub("px4", speedup=10)
    try:
        c = gcs(s.port)
        c.mav.mission_write_partial_list_send(1, 1, 0, 0, 0)
        assert not kinds(collect(c, 1.0)) & {"MISSION_ACK", "MISSION_REQUEST",
                                             "MISSION_REQUEST_INT"}
    finally:
        stopped(s)


@pytest.mark.timeout(90)
def test_ardupilot_restarts_the_current_item_when_it_changes():
    # Speedup 2: a leg then lasts 2 s of wall time, so the partial write of the item
    # being flown lands before the vehicle gets there even on a loaded machine (at 5 it
    # lasted 0.9 s, and the full suite's load made the test miss the restart).
    s = stub("ardupilot", speedup=2)
    try:
        c = gcs(s.port)
        ask(c, GPI, M.MAVLINK_MSG_ID_MISSION_CURRENT)
        lat, lon, _ = s.home()
        items = square(s, 3, d=4e-4)
        assert send_upload(c, items) == M.MAV_MISSION_ACCEPTED
        fly(c, s)
        assert command(c, M.MAV_CMD_DO_SET_MODE, 129, AUTO) == M.MAV_RESULT_ACCEPTED
        expect(c, "MISSION_CURRENT", timeout=20, cond=lambda m: m.seq == 2)
        # Item 2, being flown, moves: the vehicle goes to the new place.
        target = (lat + 4e-4, lon - 2e-4)
        assert send_upload(c, [item(2, *target)], start=(2, 2)) == M.MAV_MISSION_ACCEPTED
        expect(c, "STATUSTEXT", cond=lambda m: m.text == "Auto mission changed, restarted command")
        pos = None
        while True:
            m = expect(c, ["GLOBAL_POSITION_INT", "MISSION_ITEM_REACHED"], timeout=20)
            if m.get_type() == "MISSION_ITEM_REACHED":
                break
            pos = m
        assert m.seq == 2
        assert abs(pos.lat - round(target[0] * 1e7)) < 200
        assert abs(pos.lon - round(target[1] * 1e7)) < 200
        # The running mission cannot be cleared.
        c.mav.mission_clear_all_send(1, 1, 0)
        assert expect(c, "MISSION_ACK").type == M.MAV_MISSION_ERROR
        # A mission cut short of the current item: it is flown to its end, then the
        # mission is complete.
        expect(c, "MISSION_CURRENT", cond=lambda m: m.seq == 3)
        assert send_upload(c, items[:2]) == M.MAV_MISSION_ACCEPTED
        expect(c, "STATUSTEXT", cond=lambda m: m.text.startswith("Auto mission changed but"))
        assert expect(c, "MISSION_ITEM_REACHED", timeout=20).seq == 3
        m = expect(c, "MISSION_CURRENT", cond=lambda m: m.mission_state == 5)
        assert m.total == 1
        c.mav.mission_clear_all_send(1, 1, 0)  # complete, so no longer running
        assert expect(c, "MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    finally:
        stopped(s)


@pytest.mark.timeout(90)
def test_px4_mission_numbering_current_flag_and_repeated_reached():
    s = stub("px4", speedup=2)
    try:
        c = gcs(s.port)
        m = expect(c, "MISSION_CURRENT")
        assert (m.total, m.mission_state) == (0xFFFF, 0)  # no mission; no state (1.16)
        assert command(c, M.MAV_CMD_DO_SET_MISSION_CURRENT, 0) == M.MAV_RESULT_UNSUPPORTED
        items = square(s, 4, d=4e-4)[1:]  # PX4: no home item
        items = [(i, *it[1:]) for i, it in enumerate(items)]
        assert send_upload(c, items) == M.MAV_MISSION_ACCEPTED
        arm(c)
        assert command(c, M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_ACCEPTED
        assert command(c, M.MAV_CMD_DO_SET_MODE, 129, 4, 4) == M.MAV_RESULT_ACCEPTED
        reached = [expect(c, "MISSION_ITEM_REACHED", timeout=30).seq]
        while reached[-1] == 0:
            reached.append(expect(c, "MISSION_ITEM_REACHED", timeout=10).seq)
        # The same item again at 1 Hz with MISSION_CURRENT, as PX4 does (10 more times).
        assert reached[:2] == [0, 0]
        # A changed mission uploaded in flight starts at the item flagged current (an
        # unchanged one, by PX4's checksum, changes nothing).
        changed = [*items[:3], (3, *items[3][1:3], items[3][3] + 1e-5, *items[3][4:])]
        assert send_upload(c, changed, current=3) == M.MAV_MISSION_ACCEPTED
        assert expect(c, "MISSION_CURRENT").seq == 3
        assert expect(c, "MISSION_ITEM_REACHED", timeout=30).seq == 3
        assert expect(c, "STATUSTEXT", timeout=10).text == "Mission finished, loitering\t"
    finally:
        stopped(s)
