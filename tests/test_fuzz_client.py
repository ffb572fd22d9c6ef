"""Fuzz the client side: `Telemetry.update` with absurd messages, and a real `Link` /
`Vehicle` fed random and corrupt datagrams on a UDP socket it listens on.

Properties: no exception escapes; no position or home outside ±90°/±180° is taken in
(such messages are counted in `telemetry.rejected`); with signing on, nothing unsigned
or wrongly signed gets through. Bounded example counts, no example database.
"""

from __future__ import annotations

import dataclasses
import math
import socket
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim_stub.testing import free_udp_base
from vehicle_io.autopilot import ARDUPILOT, PX4
from vehicle_io.client import Vehicle
from vehicle_io.link import Link
from vehicle_io.mav import mavlink
from vehicle_io.signing import enable_signing
from vehicle_io.telemetry import Reached, SensorReading, Telemetry

pytestmark = pytest.mark.stub

FUZZ = settings(max_examples=150, deadline=None, database=None,
                suppress_health_check=list(HealthCheck))  # fmt: skip
i32 = st.integers(-(2**31), 2**31 - 1)
u32 = st.integers(0, 2**32 - 1)
u16 = st.integers(0, 65535)
u8 = st.integers(0, 255)
floats = st.one_of(st.sampled_from([math.nan, math.inf, -math.inf, 3.4e38]), st.floats(width=32))
KEY = bytes(range(7, 39))
ENC = mavlink.MAVLink(None, 1, 1)  # packs as the vehicle (system 1, component 1)


def _roundtrip(msg):
    """Pack and parse, so fields are what a receiver would really decode."""
    rx = mavlink.MAVLink(None)
    rx.robust_parsing = True
    out = rx.parse_buffer(msg.pack(ENC)) or []
    assert len(out) == 1 and out[0].get_type() != "BAD_DATA"
    return out[0]


messages = st.one_of(
    st.builds(mavlink.MAVLink_heartbeat_message, u8, u8, u8, u32, u8, u8),
    st.builds(mavlink.MAVLink_global_position_int_message, u32, i32, i32, i32, i32,
              st.integers(-32768, 32767), st.integers(-32768, 32767),
              st.integers(-32768, 32767), u16),  # fmt: skip
    st.builds(mavlink.MAVLink_home_position_message, i32, i32, i32, floats, floats, floats,
              st.lists(floats, min_size=4, max_size=4), floats, floats, floats),  # fmt: skip
    st.builds(mavlink.MAVLink_mission_current_message, u16, u16, u8, u8),
    st.builds(mavlink.MAVLink_mission_item_reached_message, u16),
    st.builds(mavlink.MAVLink_named_value_float_message, u32,
              st.sampled_from([b"FIELD", b"", b"\xff\xfe", b"FIELD\x00x"]), floats),
    st.builds(mavlink.MAVLink_statustext_message, u8, st.binary(max_size=50)),
    st.builds(mavlink.MAVLink_gps_raw_int_message, st.integers(0, 2**63), u8, i32, i32, i32,
              u16, u16, u16, u16, u8),  # fmt: skip
    st.builds(mavlink.MAVLink_extended_sys_state_message, u8, u8),
)


@FUZZ
@given(msgs=st.lists(messages, min_size=1, max_size=20),
       ap=st.sampled_from([ARDUPILOT, PX4]))  # fmt: skip
def test_telemetry_update_takes_only_possible_values(msgs, ap):
    t = Telemetry(1, ap, "FIELD")
    for m in msgs:
        events = t.update(_roundtrip(m))
        for ev in events:
            if isinstance(ev, Reached) and ev.position is not None:
                assert abs(ev.position.lat) <= 90 and abs(ev.position.lon) <= 180
            if isinstance(ev, SensorReading):
                assert ev.name == "FIELD"  # the value may be NaN: the planner logs it
    if t.position is not None:
        assert abs(t.position.lat) <= 90 and abs(t.position.lon) <= 180
    if t.home is not None:
        assert abs(t.home[0]) <= 90 and abs(t.home[1]) <= 180
    assert isinstance(t.mode, str)


def test_impossible_position_is_counted_not_taken():
    t = Telemetry(1, ARDUPILOT, "FIELD")
    t.update(_roundtrip(mavlink.MAVLink_global_position_int_message(
        1, 2**31 - 1, 0, 0, 0, 0, 0, 0, 0)))  # fmt: skip
    assert t.position is None and t.rejected["GLOBAL_POSITION_INT"] == 1


class Feeder:
    """A socket that sends datagrams to a client's udpin port."""

    def __init__(self) -> None:
        self.port = free_udp_base(1)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, ("127.0.0.1", self.port))
        try:
            while True:
                self.sock.recvfrom(65535)  # the client's heartbeats come back to us
        except BlockingIOError:
            pass


def _datagrams():
    valid = [
        mavlink.MAVLink_heartbeat_message(2, 3, 129, 4, 4, 3).pack(ENC),
        mavlink.MAVLink_mission_item_reached_message(3).pack(ENC),
        mavlink.MAVLink_global_position_int_message(5, 2**31 - 1, -(2**31), 0, 0, 0, 0, 0,
                                                    0).pack(ENC),  # fmt: skip
    ]

    def corrupt(i: int, cut: int, flip: int) -> bytes:
        p = bytearray(valid[i % len(valid)])
        p[1 + flip % (len(p) - 1)] ^= 0x5A
        return bytes(p[: max(1, len(p) - cut)])

    return st.one_of(
        st.binary(max_size=300),
        st.binary(max_size=300).map(lambda b: b"\xfd" + b),
        st.builds(corrupt, st.integers(0, 5), st.integers(0, 20), st.integers(0, 100)),
        st.sampled_from(valid),
    )


@pytest.fixture(scope="module", params=[None, KEY], ids=["plain", "signed"])
def client(request):
    f = Feeder()
    link = Link(f"udpin:127.0.0.1:{f.port}", signing_key=request.param)
    hb = _roundtrip(mavlink.MAVLink_heartbeat_message(2, 3, 129, 4, 4, 3))
    v = Vehicle(link, 1, hb, "FIELD")
    yield f, v, request.param
    v.close()


@FUZZ
@given(batch=st.lists(_datagrams(), min_size=1, max_size=10))
def test_vehicle_poll_survives_garbage(client, batch):
    f, v, key = client
    for d in batch:
        f.send(d)
    deadline = time.monotonic() + 0.5
    while time.monotonic() < deadline:
        events = v.poll(0.01)
        if key is not None:
            assert events == []  # nothing unsigned gets past the signature check
        if not events and not _waiting(v):
            break
    t = v.telemetry
    if t.position is not None:
        assert abs(t.position.lat) <= 90


def _waiting(v: Vehicle) -> bool:
    try:
        v.link.conn.port.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT)
        return True
    except (BlockingIOError, OSError):
        return False


@pytest.mark.parametrize("client", [KEY], ids=["signed"], indirect=True)
def test_signed_client_takes_correctly_signed_messages(client):
    """Of an unsigned, a wrongly signed and a correctly signed reached event, only the
    last one gets through, and the other two are counted as refused."""
    f, v, key = client
    v.poll(0.05)
    before = dataclasses.replace(v.link.signature_stats)  # a copy: the stats count on
    unsigned = mavlink.MAVLink(None, 1, 1)
    wrong = mavlink.MAVLink(None, 1, 1)
    enable_signing(wrong, bytes(32), link_id=3)
    tx = mavlink.MAVLink(None, 1, 1)
    enable_signing(tx, key, link_id=3)
    f.send(mavlink.MAVLink_mission_item_reached_message(40).pack(unsigned))
    f.send(mavlink.MAVLink_mission_item_reached_message(41).pack(wrong))
    f.send(mavlink.MAVLink_mission_item_reached_message(42).pack(tx))
    got: list = []
    deadline = time.monotonic() + 2
    while not got and time.monotonic() < deadline:
        got = [e for e in v.poll(0.1) if isinstance(e, Reached)]
    assert [e.seq for e in got] == [42]
    after = v.link.signature_stats
    assert after.unsigned == before.unsigned + 1
    assert after.bad_signature == before.bad_signature + 1
