"""Fuzz a running stub (`python -m sim_stub`, one process for the module) over UDP.

Random bytes, truncated frames, bad CRCs, unknown message ids, and well-formed messages
with absurd fields (NaN/inf/huge parameters, positions at the int32 limits, a mission
count of 65535, sequence numbers out of range) while the vehicle flies a mission. After
each batch the stub must still answer a HEARTBEAT request and a mission download from a
normal client; at the end its counters must show the rejections and no handler error.
Bounded: a fixed number of examples per strategy, no shrinking database.
"""

from __future__ import annotations

import math
import socket
import struct
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.scenario import load
from sim_stub.testing import REPO, StubProcess
from vehicle_io.client import Vehicle
from vehicle_io.errors import MissionRejectedError
from vehicle_io.geodesy import GeoFrame
from vehicle_io.mav import mavlink

# Its last test reads the counters the fuzz tests before it left on one stub: one worker.
pytestmark = [pytest.mark.stub, pytest.mark.xdist_group("fuzz_stub")]

CONFIG = REPO / "missions" / "paper.toml"
# The stub gives up an upload left open after this many wall seconds (ArduPilot's 8 s
# would be waited out twice per run, in the file's liveness checks).
UPLOAD_TIMEOUT_S = 4.0
EXAMPLES = 120
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None,
                suppress_health_check=list(HealthCheck))  # fmt: skip

floats = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -1.0, 1e38, -1e38, 3.4e38, 1e-38,
                     65535.0, 4e9, 21196.0, 1.0, 4.0, 3.0]),
    st.floats(width=32),
)  # fmt: skip
i32 = st.integers(-(2**31), 2**31 - 1)
u16 = st.integers(0, 65535)
u8 = st.integers(0, 255)
COMMANDS = [400, 176, 22, 300, 224, 20, 21, 192, 512, 520, 410, 511, 178, 16, 0, 65535]
PARAMS = ["WPNAV_SPEED", "WPNAV_ACCEL", "WPNAV_SPEED_UP", "WPNAV_RADIUS", "PILOT_TKOFF_ALT",
          "RTL_ALT", "MIS_TAKEOFF_ALT", "MPC_XY_CRUISE", "NOPE"]  # fmt: skip


class Sender:
    """Packs messages as a second ground station (251/191, not gpht's 250) and sends
    them to the stub, so that its answers are not taken for the checking client's."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(None, 251, 191)

    def raw(self, data: bytes) -> None:
        self.sock.sendto(data, ("127.0.0.1", self.port))
        try:  # keep our receive buffer empty: the stub answers us
            while True:
                self.sock.recvfrom(65535)
        except BlockingIOError:
            pass

    def send(self, msg) -> None:
        self.raw(msg.pack(self.mav))


@pytest.fixture(scope="module")
def stub():
    s = StubProcess("--config", str(CONFIG), "--speedup", "5",
                    "--upload-timeout", str(UPLOAD_TIMEOUT_S))
    geo = GeoFrame.from_scenario(load(CONFIG))
    v = Vehicle.connect(f"udpout:127.0.0.1:{s.port}", 1, 10, "FIELD")
    v.takeoff(20.0)
    xy = [(0.1, 0.1), (0.9, 0.1), (0.9, 0.9), (0.1, 0.9)] * 3
    v.upload_mission(v.waypoint_mission(geo.waypoints(xy, 20.0), 1.0))
    v.start_mission()
    v.close()
    s.sender = Sender(s.port)
    s.result = None
    yield s
    s.result = s.stop()


@pytest.fixture(autouse=True)
def after_each_test(stub):
    """Once per test function (not per example): the stub must still serve a client."""
    yield
    if stub.proc.poll() is None or stub.result is None:
        _alive(stub)


def _counters(output: str, sysid: int = 1) -> dict[str, int]:
    line = next(ln for ln in output.splitlines() if ln.startswith(f"vehicle {sysid} link"))
    return {k: int(v) for k, v in (kv.split("=") for kv in line.split()[3:])}


def _alive(s: StubProcess) -> None:
    """A normal client can still connect (HEARTBEAT request) and download the mission.

    A fuzzed MISSION_COUNT may have left an upload open for the fuzzing peer. Like
    ArduPilot, the stub then refuses other clients (MAV_MISSION_DENIED) until that
    upload times out, so the client waits that long, and no longer. A fuzzed
    SET_MESSAGE_INTERVAL may have turned the HEARTBEAT stream off, as that command may:
    the client sets it back to its default first, so that the stream is what is checked."""
    assert s.proc.poll() is None, "".join(s.lines)
    v = Vehicle.connect(f"udpout:127.0.0.1:{s.port}", 1, 5, rates_hz={})
    deadline = time.monotonic() + UPLOAD_TIMEOUT_S + 2.0
    try:
        v.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HEARTBEAT, 0)
        while True:
            try:
                v.download_mission(timeout=1.0)
                break
            except MissionRejectedError as e:
                if e.result != mavlink.MAV_MISSION_DENIED or time.monotonic() > deadline:
                    raise
                v.wait_until(lambda _t: False, 0.5, "", quiet=True)  # reading, not sleeping
        assert v.telemetry.heartbeat_age() < 2.0
    finally:
        v.close()


def _valid_packets(sender: Sender) -> list[bytes]:
    m = mavlink
    return [
        m.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(sender.mav),
        m.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(sender.mav),
        m.MAVLink_mission_item_int_message(1, 1, 0, 6, 16, 0, 1, 0, 1, 0, 0, 10, 20, 30,
                                           0).pack(sender.mav),  # fmt: skip
        m.MAVLink_mission_request_list_message(1, 1, 0).pack(sender.mav),
    ]


@FUZZ
@given(data=st.binary(max_size=300), magic=st.sampled_from([b"", b"\xfd", b"\xfe"]))
def test_random_bytes(stub, data, magic):
    stub.sender.raw(magic + data)


@FUZZ
@given(which=st.integers(0, 3), cut=st.integers(1, 60), flip=st.integers(1, 60),
       bits=st.integers(1, 255), mode=st.sampled_from(["truncate", "crc", "both"]))  # fmt: skip
def test_truncated_and_corrupted_frames(stub, which, cut, flip, bits, mode):
    p = bytearray(_valid_packets(stub.sender)[which])
    if mode in ("crc", "both"):
        i = 1 + flip % (len(p) - 1)  # never the magic byte: that is a "bad prefix"
        p[i] ^= bits
    if mode in ("truncate", "both"):
        p = p[: max(1, len(p) - cut % len(p))]
    stub.sender.raw(bytes(p))


@FUZZ
@given(msgid=st.integers(0, 2**24 - 1), payload=st.binary(max_size=255), seq=u8)
def test_unknown_message_ids(stub, msgid, payload, seq):
    if msgid in mavlink.mavlink_map:
        msgid = 0xFFFFF0  # unused by every dialect
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, 251, 191,
                         msgid & 0xFFFF, msgid >> 16)  # fmt: skip
    stub.sender.raw(header + payload + b"\x00\x00")


@FUZZ
@given(cmd=st.sampled_from(COMMANDS), p=st.lists(floats, min_size=7, max_size=7),
       target=st.sampled_from([1, 0, 2]), as_int=st.booleans(), x=i32, y=i32,
       frame=st.sampled_from([0, 3, 5, 6, 255]))  # fmt: skip
def test_commands_with_absurd_parameters(stub, cmd, p, target, as_int, x, y, frame):
    if as_int:
        msg = mavlink.MAVLink_command_int_message(target, 1, frame, cmd, 0, 0, *p[:4], x, y,
                                                  p[6])  # fmt: skip
    else:
        msg = mavlink.MAVLink_command_long_message(target, 1, cmd, 0, *p)
    stub.sender.send(msg)


@FUZZ
@given(kind=st.sampled_from(["count", "item", "request", "set_current", "clear", "list"]),
       n=u16, p=st.lists(floats, min_size=5, max_size=5), x=i32, y=i32,
       command=st.sampled_from([16, 17, 19, 20, 21, 22, 178, 0, 65535]),
       frame=st.sampled_from([0, 3, 5, 6, 2, 255]),
       mtype=st.sampled_from([0, 0, 1, 255]))  # fmt: skip
def test_mission_messages_with_absurd_fields(stub, kind, n, p, x, y, command, frame, mtype):
    m = mavlink
    s = stub.sender
    if kind == "count":
        s.send(m.MAVLink_mission_count_message(1, 1, n, mtype))
    elif kind == "item":
        # a short upload whose items carry the fuzzed fields
        s.send(m.MAVLink_mission_count_message(1, 1, 3, 0))
        for seq in range(3):
            item = m.MAVLink_mission_item_int_message(
                1, 1, seq, frame, command, 0, 1, p[0], p[1], p[2], p[3], x, y, p[4], mtype)
            s.send(item)
    elif kind == "request":
        s.send(m.MAVLink_mission_request_int_message(1, 1, n, mtype))
        s.send(m.MAVLink_mission_request_message(1, 1, n, mtype))
    elif kind == "set_current":
        s.send(m.MAVLink_mission_set_current_message(1, 1, n))
    elif kind == "clear":
        s.send(m.MAVLink_mission_clear_all_message(1, 1, mtype))
    else:
        s.send(m.MAVLink_mission_request_list_message(1, 1, mtype))


@FUZZ
@given(name=st.sampled_from(PARAMS), value=floats, index=st.integers(-32768, 32767),
       lat=i32, lon=i32, alt=floats, mode=st.integers(0, 2**32 - 1), mask=u16)  # fmt: skip
def test_params_modes_and_position_targets(stub, name, value, index, lat, lon, alt, mode, mask):
    m = mavlink
    s = stub.sender
    s.send(m.MAVLink_param_set_message(1, 1, name.encode(), value, 9))
    s.send(m.MAVLink_param_request_read_message(1, 1, name.encode(), index))
    s.send(m.MAVLink_set_mode_message(1, 1, mode))
    s.send(m.MAVLink_set_position_target_global_int_message(
        0, 1, 1, 6, mask, lat, lon, alt, alt, alt, alt, alt, alt, alt, alt, alt))  # fmt: skip
    s.send(m.MAVLink_timesync_message(0, index))


def test_a_cut_frame_does_not_swallow_the_next_datagram(stub):
    """A header announcing 255 bytes, then a genuine request in its own datagram: the
    request is answered (the stub does not wait for the announced bytes)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    enc = mavlink.MAVLink(None, 250, 191)
    request = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
        0, 0, 0, 0, 0, 0).pack(enc)  # fmt: skip
    rx = mavlink.MAVLink(None)
    rx.robust_parsing = True
    got = set()
    try:
        sock.sendto(b"\xfd\xff\x00\x00", ("127.0.0.1", stub.port))
        sock.sendto(request, ("127.0.0.1", stub.port))
        deadline = time.monotonic() + 2
        while "AUTOPILOT_VERSION" not in got and time.monotonic() < deadline:
            try:
                data = sock.recv(65535)
            except TimeoutError:
                continue
            got |= {m.get_type() for m in rx.parse_buffer(data) or []}
    finally:
        sock.close()
    assert "AUTOPILOT_VERSION" in got


def test_an_upload_another_peer_left_open_is_given_up(stub):
    """A MISSION_COUNT and no items: other clients are refused while that upload is
    open (ArduPilot's one uploader at a time), and served once it has timed out."""
    stub.sender.send(mavlink.MAVLink_mission_count_message(1, 1, 3, 0))
    time.sleep(0.2)
    v = Vehicle.connect(f"udpout:127.0.0.1:{stub.port}", 1, 5, rates_hz={})
    try:
        with pytest.raises(MissionRejectedError) as refused:
            v.download_mission(timeout=1.0)
        assert refused.value.result == mavlink.MAV_MISSION_DENIED
    finally:
        v.close()
    started = time.monotonic()
    _alive(stub)
    assert time.monotonic() - started > 0.5 * UPLOAD_TIMEOUT_S


def test_still_answers_after_the_fuzz(stub):
    """Runs after the fuzz tests above (file order): liveness, then the counters."""
    time.sleep(0.5)
    _alive(stub)
    code, out = stub.result = stub.stop()
    assert code == 0, out
    assert "Traceback" not in out
    c = _counters(out)
    assert c["bad_bytes"] > 0 and c["crc_errors"] > 0 and c["unknown_ids"] > 0
    assert c["truncated"] > 0
    assert c["rejected_commands"] > 0 and c["rejected_mission"] > 0
    assert c["handler_errors"] == 0, out  # every absurd field was refused by a check
